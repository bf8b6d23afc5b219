"""The env section's kernel-only baseline (:mod:`benchmarks.env_speed`)."""

from __future__ import annotations

import gymnasium as gym

import exo_gym  # noqa: F401  (registers ExoLeg-v0)
from benchmarks.env_speed import _single_env_vs_kernel, _vector_vs_kernel
from exo_gym.sim.scenario import Scenario


def test_bench_replays_the_env_kernel_calls_exactly():
    """The bench's kernel baseline repeats the env's own calls (per-row stops included)."""
    tight = Scenario(name="tight", error_bound_deg=0.6)
    venv = gym.make_vec("exo_gym:ExoLeg-v0", num_envs=4, mode="schedule", duration=0.4, scenario=tight)
    r = _vector_vs_kernel(venv, 30, repeats=1)
    assert r["exact"] and 0 < r["rows_share"] < 1        # out of step: both kernel entry points ran
    env = gym.make("exo_gym:ExoLeg-v0", mode="schedule", duration=0.4, scenario=tight)
    s = _single_env_vs_kernel(env, 60, repeats=1)
    assert s["single_kernel_replay_exact"] and s["single_env_resets"] > 0
