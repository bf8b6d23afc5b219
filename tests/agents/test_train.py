"""PPO training: files of a run, TensorBoard scalars, save/load, resume, interruption, learning."""

from __future__ import annotations

import json
import re
import shutil
import sys

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents import callbacks as cb  # noqa: E402
from agents.episodes import callback_seeds, held_out_seeds, make_predict, rollout  # noqa: E402
from agents.run_config import load_config  # noqa: E402
from agents.tbexport import load_scalars  # noqa: E402
from agents.train import train  # noqa: E402
from agents.trained_policy import load_policy  # noqa: E402
from exo_gym.cli import main  # noqa: E402

# short episodes and small rollouts: a run of a few hundred steps takes seconds
SMALL = ["env_kwargs.duration=0.5", "n_steps=16", "batch_size=32", "eval_freq=128", "eval_episodes=2",
         "checkpoint_freq=128"]


@pytest.fixture(scope="module")
def episodic_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "ep"
    res = train("episodic", "smc_irc", "nominal", timesteps=512, n_envs=4, seed=0, overrides=SMALL,
                out=out, progress=False)
    return res


def test_run_folder_holds_model_stats_config_and_history(episodic_run):
    d = episodic_run.run_dir
    for f in ("model.zip", "model.json", "vecnormalize.json", "config.json", "README.md", "eval_history.csv",
              "eval_history.json", "best/model.zip", "best/model.json", "best/vecnormalize.json",
              "checkpoint/model.zip", "checkpoint/vecnormalize.json", "checkpoint/state.json"):
        assert (d / f).is_file(), f
    assert not list(d.rglob("*.pkl"))      # no pickle is written
    conf = json.loads((d / "config.json").read_text())
    assert conf["status"] == "completed" and conf["num_timesteps"] == 512 == episodic_run.timesteps
    assert conf["env_kwargs"] == {"mode": "episodic", "controller": "smc_irc", "scenario": "nominal",
                                  "duration": 0.5}
    assert conf["hyperparams"]["n_steps"] == 16
    assert json.loads((d / "checkpoint/state.json").read_text())["num_timesteps"] == 512
    model, vecnorm, conf2, path = load_policy(d / "model.zip")
    assert model.num_timesteps == 512 and vecnorm is not None and conf2 == conf
    # no temporary file of an atomic write is left behind
    assert not list(d.rglob("*.tmp"))


def test_tensorboard_events_hold_custom_scalars(episodic_run):
    sc = load_scalars(episodic_run.run_dir / "tb")
    for tag in ("exo/rmse_deg/hip", "exo/ci/knee", "exo/en/ankle", "exo/J", "exo/failure_rate",
                "gains/wn/hip", "gains/zeta/ankle", "eval/J_mean", "eval/rmse_deg/knee",
                "rollout/ep_rew_mean", "train/value_loss"):
        assert tag in sc, tag
    steps, vals = sc["exo/failure_rate"]
    assert steps.max() == 512 and np.all((vals >= 0) & (vals <= 1))
    # the gains logged are those the actions map to: inside the env's bounds
    _, wn = sc["gains/wn/hip"]
    assert np.all((wn >= 10.0) & (wn <= 600.0))
    # episode J logged from the infos equals -reward (episodic mode): same objective
    _, j = sc["exo/J"]
    _, rew = sc["rollout/ep_rew_mean"]
    assert np.all(j > 0) and np.all(rew < 0)
    assert (episodic_run.run_dir / "figures" / "exo_metrics.png").is_file()


def test_short_ppo_run_improves_j_over_untrained_policy(episodic_run):
    """The untrained policy (evaluated by the callback at step 0, its mean action ~ Table 3)
    vs the trained one on held-out seeds: J must drop by at least 30 %."""
    hist = json.loads((episodic_run.run_dir / "eval_history.json").read_text())
    j_untrained = hist[0]["J_mean"]
    assert hist[0]["timesteps"] == 0
    model, vecnorm, conf, _ = load_policy(episodic_run.run_dir / "model.zip")
    ep = rollout(make_predict(model, vecnorm), conf["env_kwargs"], held_out_seeds(0, 2))
    assert ep.J.mean() < 0.7 * j_untrained, (ep.J.mean(), j_untrained)
    assert not ep.failed.any()


def test_save_load_and_evaluate_give_the_same_actions(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from agents.vec import dummy_vec_env

    env_kwargs = {"mode": "schedule", "controller": "smc_irc", "scenario": "realistic", "duration": 0.2}
    venv = VecNormalize(dummy_vec_env(env_kwargs, 2, seed=3))
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=32, n_epochs=1, seed=3, device="cpu")
    model.learn(64)
    cb.save_model_atomic(model, tmp_path / "model.zip")
    cb.save_vecnormalize_atomic(venv, tmp_path / "vecnormalize.json")
    (tmp_path / "config.json").write_text(json.dumps({"env_kwargs": env_kwargs}))
    loaded, vn, _, _ = load_policy(tmp_path)
    obs = np.random.default_rng(0).normal(size=(50, venv.observation_space.shape[0])).astype(np.float32)
    a_live = make_predict(model, venv)(obs)
    a_loaded = make_predict(loaded, vn)(obs)
    np.testing.assert_array_equal(a_live, a_loaded)
    assert np.ptp(a_live) > 0   # the observation normalisation is part of what round-trips
    seeds = callback_seeds(2)
    e1 = rollout(make_predict(model, venv), env_kwargs, seeds)
    e2 = rollout(make_predict(loaded, vn), env_kwargs, seeds)
    np.testing.assert_array_equal(e1.J, e2.J)
    np.testing.assert_array_equal(e1.gains, e2.gains)


def test_interrupt_saves_checkpoint_and_resume_continues_step_count(episodic_run, tmp_path, monkeypatch):
    run_dir = tmp_path / "ep"
    shutil.copytree(episodic_run.run_dir, run_dir)
    conf = json.loads((run_dir / "config.json").read_text())
    conf["run_dir"] = str(run_dir)
    (run_dir / "config.json").write_text(json.dumps(conf))
    steps_before = load_scalars(run_dir / "tb")["exo/J"][0].max()

    calls = {"n": 0}
    orig = cb.ExoMetricsCallback._on_rollout_end

    def interrupt_second_rollout(self):
        orig(self)
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt   # what Ctrl-C does in the middle of learn()

    monkeypatch.setattr(cb.ExoMetricsCallback, "_on_rollout_end", interrupt_second_rollout)
    res = train(resume=run_dir, timesteps=1024, progress=False)
    assert res.interrupted and res.timesteps == 512 + 2 * 64
    state = json.loads((run_dir / "checkpoint/state.json").read_text())
    assert state["num_timesteps"] == res.timesteps
    assert json.loads((run_dir / "config.json").read_text())["status"] == "interrupted"

    monkeypatch.setattr(cb.ExoMetricsCallback, "_on_rollout_end", orig)
    res = train(resume=run_dir, progress=False)
    assert not res.interrupted and res.timesteps == 1024
    model, _, _, _ = load_policy(run_dir / "model.zip")
    assert model.num_timesteps == 1024
    sc = load_scalars(run_dir / "tb")
    assert steps_before == 512 and sc["exo/J"][0].max() == 1024
    hist = json.loads((run_dir / "eval_history.json").read_text())
    steps = [h["timesteps"] for h in hist]
    assert steps == sorted(steps) and steps[-1] >= 896 and steps.count(0) == 1


def test_config_overrides_and_validation():
    cfg = load_config("schedule", overrides=["learning_rate=1e-3", "policy_kwargs.net_arch=[32, 32]",
                                             "eval_freq=500", "env_kwargs.decision_steps=5"])
    assert cfg["hyperparams"]["learning_rate"] == 1e-3
    assert cfg["hyperparams"]["policy_kwargs"]["net_arch"] == [32, 32]
    assert cfg["exo_gym"]["env_kwargs"]["decision_steps"] == 5
    assert cfg["exo_gym"]["eval_freq"] == 500
    with pytest.raises(ValueError, match="unknown hyperparameter 'learning_rat'"):
        load_config("episodic", overrides=["learning_rat=1"])
    with pytest.raises(ValueError, match="normalize: unknown key"):
        load_config("episodic", overrides=["normalize=dict(norm_ob=True)"])
    with pytest.raises(ValueError, match="n_steps must be >= 1"):
        load_config("episodic", overrides=["n_steps=0"])


def test_native_vec_adapter_matches_dummy_vec_env():
    """Same seeds, same actions: the SB3 adapter over the native vector env gives DummyVecEnv's
    transitions, including SB3's same-step resets and terminal observations."""
    from agents.vec import NativeVecEnv, dummy_vec_env

    kw = {"mode": "schedule", "controller": "smc_irc", "scenario": "realistic", "duration": 0.1}
    a, b = dummy_vec_env(kw, 3, seed=4), NativeVecEnv(kw, 3, seed=4)
    np.testing.assert_array_equal(a.reset(), b.reset())
    acts = np.random.default_rng(1).uniform(-1, 1, (12, 3, 2)).astype(np.float32)
    n_done = 0
    for act in acts:   # 5 decisions per episode: two resets per env
        oa, ra, da, ia = a.step(act)
        ob, rb, db, ib = b.step(act)
        np.testing.assert_array_equal(oa, ob)
        np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(da, db)
        for x, y, d in zip(ia, ib, da, strict=True):
            np.testing.assert_array_equal(x["rmse_deg"], y["rmse_deg"])
            if d:
                np.testing.assert_array_equal(x["terminal_observation"], y["terminal_observation"])
                assert x["J"] == y["J"] and x["TimeLimit.truncated"] == y["TimeLimit.truncated"]
                n_done += 1
    assert n_done == 6
    # the sub-environments' attributes and methods, as DummyVecEnv's envs give them
    for name in ("render_mode", "mode", "decision_steps"):
        assert b.get_attr(name) == a.get_attr(name), name
    assert b.get_attr("sim")[0].settings() == a.get_attr("sim")[0].settings()
    want = a.env_method("gains_to_action", {"wn": 90.0, "zeta": 2.0})
    np.testing.assert_array_equal(b.env_method("gains_to_action", {"wn": 90.0, "zeta": 2.0}), want)


# --- a run that stops early is resumable, or restartable with --overwrite -------------------------

TINY_CLI = ["train", "--mode", "episodic", "--timesteps", "128", "--n-envs", "4", "--quiet",
            "--set", "env_kwargs.duration=0.3", "--set", "n_steps=16", "--set", "batch_size=32",
            "--set", "n_epochs=1", "--set", "eval_episodes=1"]


def test_crash_leaves_a_resumable_and_restartable_folder(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    orig = cb.ExoMetricsCallback._on_rollout_end

    def crash(self):
        raise ValueError("a hyperparameter went bad")   # e.g. NaN actions discovered late

    monkeypatch.setattr(cb.ExoMetricsCallback, "_on_rollout_end", crash)
    assert main(TINY_CLI + ["--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "training stopped at step 64: a hyperparameter went bad" in err
    assert f"--resume {out}" in err and "--overwrite" in err
    conf = json.loads((out / "config.json").read_text())
    assert conf["status"].startswith("crashed at step 64")
    # the step-0 checkpoint (old code: "has no checkpoint/model.zip to resume from")
    assert json.loads((out / "checkpoint/state.json").read_text())["num_timesteps"] == 0
    monkeypatch.setattr(cb.ExoMetricsCallback, "_on_rollout_end", orig)
    assert main(["train", "--resume", str(out), "--quiet"]) == 0
    assert json.loads((out / "config.json").read_text())["status"] == "completed"
    hist = [h["timesteps"] for h in json.loads((out / "eval_history.json").read_text())]
    assert hist == sorted(hist) and hist.count(0) == 1 and hist[-1] == 128
    # the same --out again: refused, or started afresh with --overwrite
    assert main(TINY_CLI + ["--out", str(out)]) == 2
    assert "already holds results (pass --overwrite" in capsys.readouterr().err
    (out / "notes.txt").write_text("mine")
    assert main(TINY_CLI + ["--out", str(out), "--overwrite", "--timesteps", "64"]) == 0
    hist = [h["timesteps"] for h in json.loads((out / "eval_history.json").read_text())]
    assert hist == [0, 64]                       # the old run's history is gone
    assert json.loads((out / "model.json").read_text())["timesteps"] == 64
    assert (out / "notes.txt").read_text() == "mine"     # files that are not the run's are kept


def test_crash_before_config_is_restartable(tmp_path, capsys, monkeypatch):
    """PPO refusing the hyperparameters at construction: nothing is left behind."""
    def refuse(*a, **k):
        raise AssertionError("`n_steps * n_envs` must be greater than 1")

    monkeypatch.setattr("stable_baselines3.PPO._setup_model", refuse)
    out = tmp_path / "run"
    assert main(TINY_CLI + ["--out", str(out)]) == 2
    assert "PPO refused them" in capsys.readouterr().err
    assert not out.exists()


# --- held-out evaluations: at the end too, best/ among all of them -------------------------------

def test_short_run_evaluates_at_the_end_and_best_is_chosen_among_all(norm_run, capsys):
    """eval_freq 10000 (the default) and 128 steps: the old code evaluated at step 0 only, so best/
    held the untrained model and evaluate picked it."""
    hist = json.loads((norm_run / "eval_history.json").read_text())
    assert [h["timesteps"] for h in hist] == [0, 64, 128]
    best = min(hist, key=lambda h: h["J_mean"])
    info = json.loads((norm_run / "best/model.json").read_text())
    assert info["kind"] == "best" and info["timesteps"] == best["timesteps"]
    assert info["eval_J_mean"] == best["J_mean"]
    assert json.loads((norm_run / "model.json").read_text()) == {"kind": "final", "timesteps": 128,
                                                                   "requested_timesteps": 128}
    readme = (norm_run / "README.md").read_text()
    assert f"saved at step {best['timesteps']}" in readme and "3 evaluations" in readme
    assert main(["evaluate", "--model", str(norm_run), "--episodes", "1", "--no-figures", "--baseline", "",
                 "--out", str(norm_run.parent / "ev-best")]) == 0
    text = capsys.readouterr().out
    assert text.splitlines()[0].startswith(f"loaded {norm_run / 'best' / 'model.zip'}: the model of the "
                                           f"best held-out evaluation during training, saved at step "
                                           f"{best['timesteps']} of 128 requested")


def test_eval_every_gives_at_least_four_evaluations_between_start_and_end():
    from agents.budget import trained_steps
    from agents.run_config import eval_every

    for requested, size, freq in [(2000, 256, 4096), (100_000, 256, 10_000), (64, 64, 4096),
                                     (5000, 128, 100), (10**7, 4096, 100_000)]:
        every = eval_every(freq, requested, size)
        assert every % size == 0 and every <= max(size, freq)
        rollouts = trained_steps(requested, size, 1) // size
        between = (trained_steps(requested, size, 1) - 1) // every
        assert between >= min(4, rollouts - 1), (requested, size, freq, every)


def test_progress_bar_stops_at_the_requested_steps(capsys, monkeypatch):
    from types import SimpleNamespace

    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)     # the bar shows on a terminal only
    monkeypatch.delenv("EXO_GYM_NO_PROGRESS", raising=False)
    bar = cb.ProgressBarCallback(total=200, desc="t")
    model = SimpleNamespace(num_timesteps=0, get_env=lambda: None, logger=None)
    bar.init_callback(model)
    bar.on_training_start({}, {})
    for n in (64, 128, 192, 256):       # PPO collects whole rollouts: 256 for 200 requested
        model.num_timesteps = n
        bar.on_step()
        assert bar.bar.n == min(n, 200)
    bar.on_training_end()
    err = capsys.readouterr().err
    # the counts shown, not the rate (which may hold any digits, "2565323.55step/s")
    counts = re.findall(r"(\d+)/(\d+) \[", err)
    assert "100%" in err and counts and counts[-1] == ("200", "200")
    assert all(int(done) <= 200 and total == "200" for done, total in counts), counts


def test_progress_bar_is_silent_off_a_terminal(capsys):
    from types import SimpleNamespace

    bar = cb.ProgressBarCallback(total=200, desc="t")
    model = SimpleNamespace(num_timesteps=0, get_env=lambda: None, logger=None)
    bar.init_callback(model)
    bar.on_training_start({}, {})
    model.num_timesteps = 256
    bar.on_step()
    bar.on_training_end()
    assert capsys.readouterr().err == ""


# --- determinism of the policy ---------------------------------------------------------------

def test_identical_observations_get_identical_actions_whatever_the_batch(norm_run):
    model, vecnorm, conf, _ = load_policy(norm_run)
    obs = np.random.default_rng(2).uniform(0, 1, (1, vecnorm.mean.size)).astype(np.float32)
    pred = make_predict(model, vecnorm)
    acts = [pred(np.repeat(obs, b, axis=0)) for b in (1, 2, 3, 5, 16, 17)]
    for a in acts:
        assert np.all(a == acts[0][0]), [float(np.abs(a - acts[0][0]).max()) for a in acts]
    mixed = np.vstack([obs, np.random.default_rng(3).uniform(0, 1, (6, vecnorm.mean.size)).astype(np.float32),
                       obs])
    out = pred(mixed)
    assert np.all(out[0] == acts[0][0]) and np.all(out[-1] == acts[0][0])


def test_policy_j_has_no_spread_on_the_nominal_scenario(norm_run):
    """Nominal: every held-out seed is the same episode, so J must be identical (Table 3's std is 0);
    batches of 16 and 4 (20 seeds) must not change the policy's gains."""
    model, vecnorm, conf, _ = load_policy(norm_run)
    kw = dict(conf["env_kwargs"], scenario="nominal")
    ep = rollout(make_predict(model, vecnorm), kw, held_out_seeds(0, 20))
    assert np.ptp(ep.J) == 0 and np.ptp(ep.gains, axis=0).max() == 0


def test_a_run_gives_the_process_its_thread_counts_back(tmp_path):
    """Training sets torch's and numba's threads from its config (schedule: one numba thread); the
    caller's settings come back afterwards, so code that runs after it in the same process (the
    bench's next section, a user's script) keeps its cores."""
    import numba
    import torch

    from agents.train import train
    from tests.agents.conftest import TINY

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("needs two numba threads")
    before = torch.get_num_threads(), numba.get_num_threads()
    numba.set_num_threads(2)
    try:
        train("schedule", "smc_irc", "nominal", timesteps=64, n_envs=2, seed=0,
              overrides=[*TINY, "numba_threads=1", "torch_threads=1"], out=tmp_path / "r", progress=False)
        assert numba.get_num_threads() == 2
        assert torch.get_num_threads() == before[0]
    finally:
        numba.set_num_threads(before[1])
