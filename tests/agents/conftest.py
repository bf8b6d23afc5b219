"""Shared tiny runs of ``exo-gym train`` (a few seconds each once the kernels are compiled)."""

from __future__ import annotations

import pickle

import pytest

pytest.importorskip("stable_baselines3")

#: short episodes and small rollouts
TINY = ["env_kwargs.duration=0.3", "n_steps=16", "batch_size=32", "n_epochs=2", "eval_episodes=2",
        "normalize=dict(norm_obs=True, norm_reward=True)"]


@pytest.fixture(scope="session")
def norm_run(tmp_path_factory):
    """An episodic run on `realistic` that normalises observations (so its statistics matter)."""
    from agents.train import train

    out = tmp_path_factory.mktemp("runs") / "norm"
    return train("episodic", "smc_irc", "realistic", timesteps=128, n_envs=4, seed=3, overrides=TINY,
                 out=out, progress=False).run_dir


class Payload:
    """Unpickling this with pickle would create the marker file (what an attacker's file does)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def payload_bytes(marker) -> bytes:
    return pickle.dumps(Payload(marker))
