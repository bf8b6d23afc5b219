"""The training fast paths give the numbers of the slow paths they replace, bit for bit.

* :func:`agents.episodes.make_predict`'s direct actor against ``model.predict`` row by row;
* ``NativeVecEnv(infos="ended")`` against ``infos="all"`` (same transitions, the ended rows'
  infos, empty dicts elsewhere);
* :class:`agents.callbacks.ExoMetricsCallback`'s once-per-rollout gain map against a
  per-step map;
* ``rollout(mean_gains=False)`` against ``rollout()``;
* a short ``train`` twice with the same seed: the same model bytes.
"""

from __future__ import annotations

import zipfile
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.callbacks import ExoMetricsCallback  # noqa: E402
from agents.episodes import _row_actor, make_predict, open_env, rollout  # noqa: E402
from agents.vec import NativeVecEnv  # noqa: E402

from .conftest import TINY  # noqa: E402

KW = {"mode": "schedule", "controller": "smc_irc", "scenario": "realistic", "duration": 0.1,
      "params": "lam,K,phi,wn,zeta"}


@pytest.fixture(scope="module")
def model():
    """An untrained schedule PPO with large random weights (log_std_init as the shipped config)."""
    import torch
    from stable_baselines3 import PPO

    venv = NativeVecEnv(KW, 2, seed=0)
    m = PPO("MlpPolicy", venv, n_steps=8, batch_size=16, seed=0, device="cpu",
            policy_kwargs={"log_std_init": -2.0})
    with torch.no_grad():          # push some actions past [-1, 1], so the clip is exercised
        m.policy.action_net.weight.mul_(40.0)
        m.policy.action_net.bias.copy_(torch.tensor([1.2, -1.2, 0.0, 0.0, 0.0]))
    yield m
    venv.close()


def test_direct_actor_gives_predict_bits(model):
    n_obs = model.observation_space.shape[0]
    obs = np.random.default_rng(0).normal(0.0, 3.0, (300, n_obs)).astype(np.float32)
    act = _row_actor(model)
    assert act is not None
    want = np.stack([model.predict(o[None], deterministic=True)[0][0] for o in obs])
    got = np.stack([act(o) for o in obs])
    assert got.dtype == want.dtype and got.shape == want.shape
    np.testing.assert_array_equal(got, want)
    assert np.any(np.abs(want) == 1.0) and np.any(np.abs(want) < 1.0)   # clipped and free actions
    # make_predict (dedupe of identical rows, the batch as rows) gives the same
    np.testing.assert_array_equal(make_predict(model)(np.concatenate([obs, obs[:5]])),
                                  np.concatenate([want, want[:5]]))


def test_direct_actor_falls_back_for_other_policies():
    class NoPolicy:
        def predict(self, obs, deterministic=True):
            return np.tanh(obs[:, :2]), None

    assert _row_actor(NoPolicy()) is None
    obs = np.linspace(-2, 2, 12).reshape(3, 4)
    np.testing.assert_array_equal(make_predict(NoPolicy())(obs), np.tanh(obs[:, :2]))


def test_ended_infos_keep_the_transitions_and_the_ended_rows_infos():
    a, b = NativeVecEnv(KW, 3, seed=4, infos="all"), NativeVecEnv(KW, 3, seed=4, infos="ended")
    np.testing.assert_array_equal(a.reset(), b.reset())
    assert all(d == {} for d in b.reset_infos) and all("rmse_deg" in d for d in a.reset_infos)
    acts = np.random.default_rng(1).uniform(-1, 1, (12, 3, 5)).astype(np.float32)
    ended = 0
    for act in acts:     # 5 decisions per episode: two resets per env
        oa, ra, da, ia = a.step(act)
        ob, rb, db, ib = b.step(act)
        np.testing.assert_array_equal(oa, ob)
        np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(da, db)
        for x, y, d in zip(ia, ib, da, strict=True):
            if not d:
                assert y == {} and "rmse_deg" in x
                continue
            ended += 1
            assert set(x) == set(y)
            for k in x:
                if k == "gains":
                    assert all(np.array_equal(x[k][n], y[k][n]) for n in x[k])
                else:
                    np.testing.assert_array_equal(x[k], y[k])
    assert ended == 6
    with pytest.raises(ValueError, match="infos must be"):
        NativeVecEnv(KW, 1, infos="some")
    a.close()
    b.close()


class _Log:
    def __init__(self):
        self.rows = {}

    def record(self, key, value, exclude=None):
        self.rows[key] = value


def test_metrics_callback_gains_match_a_per_step_map():
    env = open_env(KW)
    space = env.unwrapped.space
    env.close()
    rows = [space.spec.gains.row(n) for n in space.params]
    cb = ExoMetricsCallback(space.params, space.to_array, gain_rows=rows)
    log = _Log()
    cb.model = SimpleNamespace(logger=log)     # BaseCallback.logger is the model's
    rng = np.random.default_rng(2)
    steps = [rng.uniform(-1.3, 1.3, (4, space.dim)).astype(np.float32) for _ in range(7)]
    done = np.zeros(4, bool)
    cb._on_rollout_start()
    for a in steps:
        cb.locals = {"infos": [{} for _ in range(4)], "dones": done, "clipped_actions": np.clip(a, -1, 1)}
        cb._on_step()
    cb._on_rollout_end()
    ref = np.concatenate([space.to_array(np.clip(np.asarray(np.clip(a, -1, 1), dtype=float), -1, 1))[:, rows]
                          for a in steps])
    for i, name in enumerate(space.params):
        for j, joint in enumerate(("hip", "knee", "ankle")):
            assert log.rows[f"gains/{name}/{joint}"] == float(ref[:, i, j].mean())
        np.testing.assert_array_equal(log.rows[f"gains_hist/{name}"],
                                      ref[:, i, :].mean(axis=1).astype(np.float32))


def test_rollout_without_mean_gains_has_the_same_episodes(model):
    pred = make_predict(model)
    seeds = [2**31 + k for k in range(3)]
    full = rollout(pred, KW, seeds, record_gains=True)
    lean = rollout(pred, KW, seeds, record_gains=True, mean_gains=False)
    for k in ("rmse_deg", "chattering_index", "control_energy", "failed", "J", "returns"):
        np.testing.assert_array_equal(getattr(lean, k), getattr(full, k))
    assert lean.gains.shape == full.gains.shape and np.isnan(lean.gains).all()
    assert lean.trajectories == [] and len(full.trajectories) == 3


@pytest.mark.slow
def test_same_seed_same_model(tmp_path):
    from agents.train import train

    over = [*TINY, "eval_freq=32"]
    runs = [train("schedule", "smc_irc", "realistic", timesteps=96, n_envs=2, seed=5, overrides=over,
                  out=tmp_path / f"r{i}", progress=False).run_dir for i in range(2)]
    for name in ("model.zip", "best/model.zip"):
        z = [zipfile.ZipFile(r / name) for r in runs]
        weights = [n for n in z[0].namelist() if n.endswith(".pth")]
        assert weights and all(z[0].read(n) == z[1].read(n) for n in weights)
    assert (runs[0] / "vecnormalize.json").read_bytes() == (runs[1] / "vecnormalize.json").read_bytes()
