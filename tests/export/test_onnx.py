"""The ONNX export of a trained gain policy against stable-baselines3 and the env's gain map.

Two tiny runs of ``exo-gym train`` (a few hundred steps): a schedule policy with
VecNormalize's observation statistics and a linear-mapped gain (zeta on narrow
bounds), and an episodic policy over every gain per joint without observation
normalisation.  On a few hundred observations (uniform over the observation box,
where VecNormalize's clip acts, and from the env itself) the graph's action must
equal SB3's deterministic ``predict`` and its gains the env's ``action_to_gains`` to 1e-5.
"""

from __future__ import annotations

import json
import pickle
import shutil

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
ort = pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")

from agents.evaluate import load_policy, open_env  # noqa: E402
from agents.train import train  # noqa: E402
from exo_gym.cli import main  # noqa: E402
from exo_gym.export.onnx_policy import read_obs_norm  # noqa: E402

SMALL = ["n_steps=64", "batch_size=64", "n_epochs=1", "eval_freq=100000", "eval_episodes=1",
         "checkpoint_freq=100000", "env_kwargs.duration=1.0"]
RUNS = {
    "schedule": dict(mode="schedule", controller="smc_irc", scenario="realistic",
                     overrides=SMALL + ["env_kwargs.params=lam,K,phi,wn,zeta",
                                        "env_kwargs.bounds.zeta=[2.0, 4.0]"]),
    "episodic": dict(mode="episodic", controller="stsmc", scenario="nominal",
                     overrides=SMALL + ["env_kwargs.params=all"]),
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    return {name: train(timesteps=256, n_envs=2, seed=0, out=root / name, progress=False, **kw).run_dir
            for name, kw in RUNS.items()}


def _observations(env, n_uniform: int = 300, n_env: int = 60) -> np.ndarray:
    sp = env.observation_space
    rng = np.random.default_rng(1)
    obs = [rng.uniform(sp.low, sp.high, (n_uniform, sp.shape[0])).astype(np.float32)]
    o, _ = env.reset(seed=0)
    seen = [o]
    while len(seen) < n_env:
        o, _, term, trunc, _ = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        seen.append(o)
        if term or trunc:
            seen.append(env.reset()[0])
    return np.vstack([*obs, np.array(seen, np.float32)])


def _check(run_dir, out) -> dict:
    assert main(["export", "--target", "onnx", "--model", str(run_dir), "--out", str(out)]) == 0
    model, vecnorm, conf, _ = load_policy(run_dir)
    env = open_env(conf["env_kwargs"])
    try:
        obs = _observations(env)
        x = vecnorm.normalize_obs(obs) if vecnorm is not None and vecnorm.norm_obs else obs
        a_sb3 = model.predict(x, deterministic=True)[0]
        sess = ort.InferenceSession(str(out / "policy.onnx"), providers=["CPUExecutionProvider"])
        a_onnx, g_onnx = sess.run(None, {"observation": obs})
        g_env = np.stack([env.unwrapped.action_to_gains(a).to_array() for a in a_sb3])
        n_gain_rows = len(env.unwrapped.space.spec.gain_names)
    finally:
        env.close()
    np.testing.assert_allclose(a_onnx, a_sb3, rtol=0, atol=1e-5)
    np.testing.assert_allclose(g_onnx[:, :n_gain_rows], g_env[:, :n_gain_rows], rtol=1e-5)
    np.testing.assert_array_equal(g_onnx[:, n_gain_rows:], 1.0)     # unused rows, as Gains.to_array
    return {"actions": a_sb3, "gains": g_onnx, "meta": json.loads((out / "policy.json").read_text())}


@pytest.mark.parametrize("name", list(RUNS))
def test_onnx_equals_sb3_and_the_env(name, runs, tmp_path):
    r = _check(runs[name], tmp_path)
    meta = r["meta"]
    assert meta["mode"] == name and meta["controller"] == RUNS[name]["controller"]
    assert meta["obs_normalisation"] == (name == "schedule")
    assert np.ptp(r["actions"], axis=0).min() > 0          # the observations move the policy


def test_saturating_policy_clips_like_sb3(runs, tmp_path):
    """The trained policies stay near 0: scale the actor's last layer so that actions reach the
    box edges and pass through 0 exactly, and check the clip and every branch of the gain map."""
    run = tmp_path / "run"
    shutil.copytree(runs["schedule"], run, ignore=shutil.ignore_patterns("tb", "best", "checkpoint"))
    model, _, _, _ = load_policy(run)
    net = model.policy.action_net
    net.weight.data *= 300.0
    net.bias.data[:] = 0.0
    net.weight.data[0] = 0.0           # coordinate 0 is exactly 0: the map's u == 0 case
    model.save(run / "model.zip")
    r = _check(run, tmp_path / "onnx")
    a = r["actions"]
    assert np.all(a[:, 0] == 0.0)
    for k in range(1, a.shape[1]):
        assert (a[:, k] == 1.0).any() and (a[:, k] == -1.0).any() and (np.abs(a[:, k]) < 1).any(), k


def test_loading_executes_no_pickled_code(tmp_path):
    """A statistics file whose pickle would write a file when unpickled normally."""
    target = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (open, (str(target), "w"))

    evil = tmp_path / "vecnormalize.pkl"
    evil.write_bytes(pickle.dumps({"norm_obs": True, "payload": Payload()}))
    with pytest.raises(ValueError, match="--trust-pickle"):       # a pickle needs the flag
        read_obs_norm(evil)
    with pytest.raises(ValueError, match="VecNormalize"):         # and even then runs nothing
        read_obs_norm(evil, trust_pickle=True)
    assert not target.exists()
