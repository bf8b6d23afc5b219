"""Evaluation: seed scheme, fixed gains vs the env, determinism, statistics, figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.episodes import (  # noqa: E402
    Episodes,
    callback_seeds,
    fixed_gains_episodes,
    held_out_seeds,
    rollout,
    statistics,
)
from agents.evaluate import evaluate  # noqa: E402
from agents.train import train  # noqa: E402
from agents.vec import TrainScenarioSeeds  # noqa: E402
from exo_gym.sim.metrics import cvar  # noqa: E402
from exo_gym.sim.stats import TEST_SEED_BASE, TRAIN_SEED_HIGH  # noqa: E402


@pytest.fixture(scope="module")
def schedule_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "sc"
    return train("schedule", "smc_irc", "realistic", timesteps=256, n_envs=2, seed=1, out=out,
                 overrides=["env_kwargs.duration=0.2", "n_steps=64", "batch_size=64", "n_epochs=2",
                            "eval_freq=256", "eval_episodes=2", "checkpoint_freq=256"], progress=False)


def test_seed_sets_are_disjoint():
    cbs = set(callback_seeds(10_000))
    a, b = set(held_out_seeds(0, 1000)), set(held_out_seeds(1, 1000))
    assert not (cbs & a) and not (a & b)
    assert min(cbs) >= TRAIN_SEED_HIGH and min(a) >= TEST_SEED_BASE
    with pytest.raises(ValueError, match="seed must be >= 0"):
        held_out_seeds(-1, 3)


def test_training_scenario_seeds_stay_below_the_evaluation_seeds():
    import gymnasium as gym

    env = TrainScenarioSeeds(gym.make("exo_gym:ExoLeg-v0", scenario="realistic", duration=0.2))
    first = [env.reset(seed=5)[1]["scenario_seed"] for _ in range(1)]
    draws = first + [env.reset()[1]["scenario_seed"] for _ in range(50)]
    again = [env.reset(seed=5)[1]["scenario_seed"]] + [env.reset()[1]["scenario_seed"] for _ in range(50)]
    assert draws == again                          # seeded: same seed, same scenario draws
    assert max(draws) < TRAIN_SEED_HIGH and len(set(draws)) == len(draws)


@pytest.mark.parametrize("mode", ["episodic", "schedule"])
def test_fixed_gains_batch_path_equals_stepping_the_env(mode):
    """Baselines run through SimConfig.run_batch; a policy through the env. Same episodes."""
    kw = {"mode": mode, "controller": "smc_irc", "scenario": "realistic", "duration": 0.3}
    seeds = held_out_seeds(3, 3)
    via_env = rollout(lambda obs: np.zeros((len(obs), 2), np.float32), kw, seeds)   # action 0 = Table 3
    via_batch = fixed_gains_episodes(kw, None, seeds, "table3")
    for k in ("rmse_deg", "chattering_index", "control_energy", "J"):
        np.testing.assert_allclose(getattr(via_env, k), getattr(via_batch, k), rtol=1e-12, err_msg=k)
    assert len(set(via_env.rmse_deg[:, 0].tolist())) == 3   # the seeds really give different episodes


def test_evaluation_is_deterministic_for_a_seed(schedule_run, tmp_path):
    r1 = evaluate(schedule_run.run_dir, episodes=3, seed=7, out=tmp_path / "a", figures=False)
    r2 = evaluate(schedule_run.run_dir, episodes=3, seed=7, out=tmp_path / "b", figures=False)
    r3 = evaluate(schedule_run.run_dir, episodes=3, seed=8, out=tmp_path / "c", figures=False)
    assert r1["controllers"] == r2["controllers"]
    assert r1["controllers"]["policy"]["rmse_deg"] != r3["controllers"]["policy"]["rmse_deg"]
    assert r1["seeds"]["first"] == TEST_SEED_BASE + 7 * 2**20


def test_evaluate_writes_tables_and_schedule_figure(schedule_run, tmp_path):
    res = evaluate(schedule_run.run_dir, episodes=4, seed=0, out=tmp_path, baselines="table3")
    assert set(res["controllers"]) == {"policy", "table3"}
    md = (tmp_path / "evaluation.md").read_text()
    assert "| policy | hip |" in md and "| table3 | ankle |" in md and "policy vs" in md
    assert (tmp_path / "evaluation.json").is_file()
    assert (tmp_path / "gain_schedule.png").stat().st_size > 10_000
    assert (tmp_path / "j_by_seed.png").is_file()
    c = res["comparison"]["table3"]
    assert c["J_improvement"] == pytest.approx(1 - c["J_mean_policy"] / c["J_mean_baseline"])


def test_statistics_are_mean_std_and_cvar_of_the_episodes():
    rng = np.random.default_rng(0)
    x = rng.uniform(size=(20, 3))
    ep = Episodes("x", list(range(20)), x, 2 * x, 3 * x, np.zeros(20, bool), [""] * 20, x.sum(1),
                  np.ones((20, 7, 3)))
    s = statistics(ep)
    np.testing.assert_allclose(s["rmse_deg"]["mean"], x.mean(0))
    np.testing.assert_allclose(s["chattering_index"]["std"], (2 * x).std(0))
    worst2 = np.sort(3 * x, axis=0)[-2:].mean(0)       # CVaR 90 % of 20 values: the worst 2
    np.testing.assert_allclose(s["control_energy"]["cvar90"], worst2)
    np.testing.assert_allclose(s["control_energy"]["cvar90"], cvar(3 * x, 0.9))
    assert s["failure_rate"] == 0.0 and s["J"]["mean"] == pytest.approx(x.sum(1).mean())


def test_vecnormalize_pickle_runs_no_code(tmp_path):
    """A pickle whose unpickling would create a file: refused without --trust-pickle, and read
    by the arrays-only unpickler with it; the marker never appears."""
    import pickle

    from agents.callbacks import load_vecnormalize_stats

    from .conftest import Payload

    marker = tmp_path / "pwned"
    bad = tmp_path / "vecnormalize.pkl"
    bad.write_bytes(pickle.dumps({"obs_rms": Payload(marker), "norm_obs": True}))
    with pytest.raises(ValueError, match="--trust-pickle"):
        load_vecnormalize_stats(bad)
    with pytest.raises(ValueError, match="does not hold VecNormalize"):
        load_vecnormalize_stats(bad, trust_pickle=True)
    assert not marker.exists()


def test_two_tuned_files_of_the_same_name_get_two_labels(tmp_path):
    from agents.evaluate import _parse_baselines

    files = []
    for run in ("tune-a", "tune-b"):
        (tmp_path / run).mkdir()
        f = tmp_path / run / "result.json"
        f.write_text('{"gains": {"lam": 50.0}}')
        files.append(f)
    labels = [lab for lab, _ in _parse_baselines(f"tuned:{files[0]},tuned:{files[1]}", "smc_irc")]
    assert labels == ["tuned:result.json", "tuned:tune-b/result.json"]
    with pytest.raises(ValueError, match="given twice"):
        _parse_baselines(f"tuned:{files[1]},tuned:{files[0]},tuned:{files[1]}", "smc_irc")   # b twice


# --- intervals: one run over episodes, several runs over seeds x episodes ---------------------

@pytest.fixture(scope="module")
def second_run(tmp_path_factory):
    """The schedule run's configuration trained again on another seed."""
    out = tmp_path_factory.mktemp("runs") / "sc2"
    return train("schedule", "smc_irc", "realistic", timesteps=256, n_envs=2, seed=2, out=out,
                 overrides=["env_kwargs.duration=0.2", "n_steps=64", "batch_size=64", "n_epochs=2",
                            "eval_freq=256", "eval_episodes=2", "checkpoint_freq=256"], progress=False)


def test_one_run_reports_its_intervals_over_episodes_from_the_saved_j(schedule_run, tmp_path):
    import json

    from scipy.stats import trim_mean

    from exo_gym.sim.stats import interval_estimate, iqm

    res = evaluate(schedule_run.run_dir, episodes=6, seed=2, out=tmp_path, figures=False)
    saved = json.loads((tmp_path / "evaluation.json").read_text())
    j = np.array(saved["per_episode"]["J"]["policy"])
    assert saved["per_episode"]["seeds"] == held_out_seeds(2, 6) and saved["seeds"]["pool"] == "test"
    iv = saved["intervals"]
    assert iv["over"] == "test episodes" and iv["runs"] == 1
    assert tuple(iv["iqm"].values()) == interval_estimate(iqm, j[:, None])
    assert iv["iqm"]["point"] == pytest.approx(trim_mean(j, 0.25))
    assert "one training seed says nothing of the spread between trainings" in res["markdown"]


def test_several_runs_report_iqm_and_intervals_over_seeds_and_episodes(schedule_run, second_run, tmp_path,
                                                                        capsys):
    import json

    from exo_gym.cli import main
    from exo_gym.sim.stats import interval_estimate, iqm

    a, b = str(schedule_run.run_dir), str(second_run.run_dir)
    assert main(["evaluate", "--model", a, "--model", b, "--episodes", "4", "--no-figures",
                 "--out", str(tmp_path / "two")]) == 0
    out = capsys.readouterr().out
    assert "2 training seeds x 4 episodes" in out and "| policy vs |" in out
    saved = json.loads((tmp_path / "two" / "evaluation.json").read_text())
    runs = np.array(saved["per_episode"]["J"]["policy"])
    assert runs.shape == (2, 4) and saved["intervals"]["over"] == "training seeds x test episodes"
    assert tuple(saved["intervals"]["iqm"].values()) == interval_estimate(iqm, runs)
    for i, r in enumerate(saved["runs"]):     # each run's own report, on the same test seeds
        own = json.loads((tmp_path / "two" / Path(r["report"]).with_suffix(".json")).read_text())
        assert own["per_episode"]["J"]["policy"] == runs[i].tolist()
        assert own["per_episode"]["J"]["table3"] == saved["per_episode"]["J"]["table3"]
    # a quoted glob is the same two runs, in sorted order, and the same numbers
    (tmp_path / "g").mkdir()
    (tmp_path / "g" / "seed-1").symlink_to(a)
    (tmp_path / "g" / "seed-2").symlink_to(b)
    assert main(["evaluate", "--model", str(tmp_path / "g" / "seed-*"), "--episodes", "4", "--no-figures",
                 "--json", "--out", str(tmp_path / "glob")]) == 0
    via_glob = json.loads(capsys.readouterr().out)
    assert [Path(r["run"]).name for r in via_glob["runs"]] == ["seed-1", "seed-2"]
    assert via_glob["intervals"] == saved["intervals"]
    assert main(["evaluate", "--model", str(tmp_path / "nothing-*"), "--out", str(tmp_path / "no")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--model: no run folder or model file matches" in err
    assert not (tmp_path / "no").exists()


def test_runs_of_different_envs_are_refused_before_anything_is_written(schedule_run, norm_run, tmp_path,
                                                                       capsys):
    from exo_gym.cli import main

    argv = ["evaluate", "--model", str(schedule_run.run_dir), "--model", str(norm_run), "--out",
            str(tmp_path / "x")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "differ in env_kwargs" in err and "mode" in err
    assert main(argv[:4] + argv[2:3] + argv[5:]) == 2           # the same run twice
    assert "is given twice" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
