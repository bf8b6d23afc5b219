"""``exo-gym sweep``: config validation, a tiny sweep on Ray Tune interrupted and resumed, the leaderboard."""

from __future__ import annotations

import copy
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("stable_baselines3")
pytest.importorskip("ray.tune")

from exo_gym.cli import main  # noqa: E402
from tests.timing import startup_fixture  # noqa: E402, F401 (the `startup` fixture)

ROOT = Path(__file__).resolve().parents[2]

#: two trials of 512 steps of 0.3 s episodes, one after the other (so an interrupt finds one done)
TINY = {
    "name": "tiny",
    "train": {"mode": "episodic", "controller": "smc_irc", "scenario": "nominal", "timesteps": 512,
              "n_envs": 4,
              "set": {"env_kwargs.duration": 0.3, "n_steps": 16, "batch_size": 32, "n_epochs": 2,
                      "eval_freq": 128, "eval_episodes": 2, "checkpoint_freq": 64}},
    "search": {"learning_rate": {"loguniform": [3.0e-4, 3.0e-3]}, "seed": {"grid": [0, 1]}},
    # what is tested is resume, not ASHA: a grace period of the whole run stops no trial early
    "scheduler": {"type": "asha", "grace_period": 512, "reduction_factor": 2},
    "num_samples": 1, "max_concurrent": 1,
    "evaluation": {"top_k": 2, "episodes": 3, "retrain_seeds": 2},
}


def _write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


# --- validation: one line, exit 2, nothing written ------------------------------------------

def _set(d: dict, dotted: str, value) -> None:
    *parents, last = dotted.split(".")
    for p in parents:
        d = d.setdefault(p, {})
    d[last] = value


@pytest.mark.parametrize("field, value, message", [
    ("train.colour", "red", "train.colour: unknown field"),
    ("epochs", 3, "epochs: unknown field"),
    ("search.learning_rate", {"lognormal": [1e-4, 1e-3]},
     "search.learning_rate: unknown distribution 'lognormal'"),
    ("search.learning_rate", {"loguniform": [0, 1e-3]}, "search.learning_rate.loguniform: must be > 0"),
    ("search.gamma", {"uniform": [0.99, 0.9]}, "search.gamma.uniform: needs low < high"),
    ("search.vf_coef", {"choice": [0.5, "many"]}, "search.vf_coef value 'many': vf_coef: not a number"),
    ("search.learning_rat", {"choice": [1e-3]}, "unknown hyperparameter 'learning_rat'"),
    ("search.seed", {"uniform": [0, 3]}, "search.seed: seeds are integers"),
    ("scheduler.type", "hyperband", "scheduler.type: unknown scheduler 'hyperband'"),
    ("scheduler.grace_period", 0, "scheduler.grace_period: must be in [1, 512]"),
    ("scheduler", {"type": "pbt", "mutate": ["n_steps"]}, "scheduler.mutate: 'n_steps' cannot change"),
    ("train.timesteps", "lots", "train.timesteps: must be an integer"),
    ("evaluation.tuned", "no-such.json", "evaluation.tuned: tuning result no-such.json is not a file"),
])
def test_a_bad_sweep_config_is_one_line_and_exit_2(tmp_path, capsys, field, value, message):
    data = copy.deepcopy(TINY)
    _set(data, field, value)
    cfg = _write(tmp_path / "bad.yaml", data)
    rc = main(["sweep", "--config", str(cfg), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.count("\n") == 1 and err.startswith("exo-gym sweep: error: ") and message in err, err
    assert str(cfg) in err or "--" in err
    assert not (tmp_path / "out").exists()        # checked before the sweep folder is made


def test_resume_refuses_a_config_and_a_folder_that_is_no_sweep(tmp_path, capsys):
    assert main(["sweep", "--resume", str(tmp_path), "--config", "x.yaml"]) == 2
    assert "--resume takes the sweep's own config" in capsys.readouterr().err
    assert main(["sweep", "--resume", str(tmp_path)]) == 2
    assert "is not a sweep folder" in capsys.readouterr().err


def test_the_shipped_sweep_configs_are_valid(tmp_path, monkeypatch):
    """Every agents/configs/sweep_*.yaml passes the checks (with a stand-in for the tuning result
    the schedule one reads, which a fresh clone does not have)."""
    from agents.sweep import load_sweep_config

    monkeypatch.chdir(tmp_path)
    tuned = tmp_path / "runs" / "tune-j-smc_irc-lam_K_phi_wn_zeta-realistic-0" / "result.json"
    tuned.parent.mkdir(parents=True)
    tuned.write_text(json.dumps({"controller": "smc_irc", "gains": {"lam": [50, 53, 41], "K": [5.6, 7.3, 5.6],
                                                                    "phi": 0.18, "wn": 300, "zeta": 9.7}}))
    files = sorted((ROOT / "agents" / "configs").glob("sweep_*.yaml"))
    assert len(files) >= 2
    for f in files:
        spec = load_sweep_config(f)
        assert spec["train"]["timesteps"] > 0 and spec["search"], f


def test_a_missing_baseline_names_the_command_that_makes_it(tmp_path, monkeypatch, capsys):
    """The schedule sweep's warm-start gains are a tune result: a fresh clone lacks them, and
    the refusal says so and where the tune command (in the config's comments) writes them."""
    monkeypatch.chdir(tmp_path)
    cfg = ROOT / "agents" / "configs" / "sweep_schedule_realistic.yaml"
    text = cfg.read_text()
    assert "exo-gym tune" in text, "the config's comments give the tune command"
    out = text.split("exo-gym tune", 1)[1].split("--out", 1)[1].split()[0]      # where it writes
    assert main(["sweep", "--config", str(cfg), "--out", str(tmp_path / "s"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "train.set.env_kwargs.gains" in err and "exo-gym tune" in err
    assert f"its --out {out})" in err
    assert not (tmp_path / "s").exists()


# --- a sweep, interrupted and resumed --------------------------------------------------------

def _status(folder: Path):
    try:
        return json.loads((folder / "config.json").read_text()).get("status")
    except (OSError, ValueError):
        return None


@pytest.fixture(scope="module")
def resumed_sweep(tmp_path_factory, startup):
    """Start the tiny sweep in a subprocess, Ctrl-C it once the first trial has finished and the
    second has started, then ``--resume`` it here."""
    # hang guards only, never reached by a passing run (tests/timing.py): for the first trial, and
    # for Ray Tune to stop
    start_s, stop_s = startup.guard(240), startup.guard(120)
    tmp = tmp_path_factory.mktemp("sweep")
    cfg = _write(tmp / "tiny.yaml", TINY)
    out = tmp / "sweep-tiny"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    cmd = [sys.executable, "-m", "exo_gym.cli", "sweep", "--config", str(cfg), "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, cwd=tmp, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    folders = [out / "trials" / "trial-00000", out / "trials" / "trial-00001"]
    deadline, first = time.monotonic() + start_s, None
    while time.monotonic() < deadline and proc.poll() is None and first is None:
        # Tune may start either trial first: wait for one done and the other begun
        for a, b in (folders, folders[::-1]):
            if _status(a) == "completed" and (b / "checkpoint" / "state.json").is_file():
                first = a
        time.sleep(0.05)
    t_sig = time.monotonic()
    proc.send_signal(signal.SIGINT)
    try:
        stdout, stderr = proc.communicate(timeout=stop_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    took = time.monotonic() - t_sig
    assert first is not None, f"the sweep ended before it could be interrupted: {stderr}"
    before = {"history": (first / "eval_history.json").read_bytes(),
              "commands": json.loads((first / "config.json").read_text())["commands"]}
    interrupted = {"rc": proc.returncode, "stderr": stderr, "sweep_json": (out / "sweep.json").exists(),
                   "took": took}
    rc = main(["sweep", "--resume", str(out), "--quiet"])
    return {"out": out, "rc": rc, "before": before, "first": first, "interrupted": interrupted}


@pytest.mark.slow
def test_an_interrupted_sweep_says_how_to_resume_it(resumed_sweep, startup):
    it = resumed_sweep["interrupted"]
    assert it["rc"] == 130, it["stderr"]
    # Stopping is Ray Tune's graceful stop (the running trial stopped, the experiment state saved)
    # and ray.shutdown(): measured 7-9 s idle (12-16 baselines: partly Ray's own fixed waits, hence
    # the 30 s floor) and 24 s under ten CPU hogs (4 baselines); 40 baselines leave room at any
    # load.  That it stopped instead of
    # finishing is what the missing leaderboard below shows (the second trial and the held-out
    # evaluation of both were still to run).
    startup.assert_within(it["took"], k=40, floor=30.0, what="exo-gym sweep stopping after Ctrl-C")
    assert "resume with: exo-gym sweep --resume" in it["stderr"]
    assert not it["sweep_json"]                  # no leaderboard of a sweep that is not done


@pytest.mark.slow
def test_resume_completes_the_sweep_without_rerunning_finished_trials(resumed_sweep):
    out = resumed_sweep["out"]
    assert resumed_sweep["rc"] == 0
    first = resumed_sweep["first"]
    assert (first / "eval_history.json").read_bytes() == resumed_sweep["before"]["history"]
    assert json.loads((first / "config.json").read_text())["commands"] == resumed_sweep["before"]["commands"]
    res = json.loads((out / "sweep.json").read_text())
    assert sorted(t["trial"] for t in res["trials"]) == ["trial-00000", "trial-00001"]
    for t in res["trials"]:
        assert t["status"] == "completed" and t["steps"] == 512, t
        conf = json.loads((out / t["run_dir"] / "config.json").read_text())
        assert conf["status"] == "completed" and conf["num_timesteps"] == 512
        assert conf["hyperparams"]["learning_rate"] == pytest.approx(t["params"]["learning_rate"])
        assert conf["seed"] == t["params"]["seed"]
        for f in ("model.zip", "best/model.zip", "tb", "eval_history.csv"):
            assert (out / t["run_dir"] / f).exists(), f
    assert sorted(t["params"]["seed"] for t in res["trials"]) == [0, 1]
    assert "commands" in json.loads((out / "sweep_config.json").read_text())


@pytest.mark.slow
def test_the_leaderboard_ranks_trials_on_the_selection_pool(resumed_sweep):
    from agents.episodes import selection_seeds

    out = resumed_sweep["out"]
    res = json.loads((out / "sweep.json").read_text())
    trials = res["trials"]
    assert [t["rank"] for t in trials] == [1, 2]
    js = [t["selection"]["J_mean"] for t in trials]
    assert js == sorted(js)
    for t in trials:     # the selection J is exo-gym evaluate's on a selection block, beside Table 3
        ev = json.loads((out / t["run_dir"] / "selection" / "evaluation.json").read_text())
        assert ev["seeds"]["pool"] == "selection" and ev["per_episode"]["seeds"] == selection_seeds(0, 3)
        assert t["selection"]["J_mean"] == ev["controllers"]["policy"]["J"]["mean"]
        assert t["selection"]["vs"]["table3"]["improvement"] == ev["comparison"]["table3"]["J_improvement"]
    assert res["selection_baselines"]["table3"]["J_mean"] == pytest.approx(6.0)
    md = (out / "leaderboard.md").read_text()
    assert f"| 1 | {trials[0]['trial']} |" in md and "vs table3" in md
    rows = list(csv.DictReader((out / "leaderboard.csv").open()))
    assert [r["trial"] for r in rows] == [t["trial"] for t in trials]
    assert float(rows[0]["selection_J_mean"]) == pytest.approx(js[0])
    # the result files hold no wall times; timing.json does
    assert "wall_time_s" not in json.dumps(res) and "wall_time_s" in (out / "timing.json").read_text()


@pytest.mark.slow
def test_the_pick_and_two_fresh_seeds_are_reported_on_the_test_pool(resumed_sweep):
    """The real sweep: the pick's configuration trained again on evaluation.retrain_seeds fresh seeds,
    each a complete run evaluated on the test pool, and the intervals those saved J give."""
    from agents.episodes import held_out_seeds
    from exo_gym.sim.stats import interval_estimate, iqm

    out = resumed_sweep["out"]
    res = json.loads((out / "sweep.json").read_text())
    test = res["test"]
    assert test["pick"]["trial"] == res["trials"][0]["trial"] and len(test["retrained"]) == 2
    for r in test["retrained"]:
        conf = json.loads((out / r["run_dir"] / "config.json").read_text())
        assert conf["status"] == "completed" and conf["num_timesteps"] == 512 == r["steps"]
        assert conf["seed"] == r["seed"] and r["seed"] not in (0, 1)
        ev = json.loads((out / r["run_dir"] / "test" / "evaluation.json").read_text())
        assert ev["seeds"]["pool"] == "test" and ev["per_episode"]["seeds"] == held_out_seeds(0, 3)
    runs = np.array(test["per_episode"]["J"]["runs"])
    assert runs.shape == (2, 3)
    assert tuple(test["intervals"]["iqm"].values()) == interval_estimate(iqm, runs)
    assert res["budgets"]["rl"]["retrain_env_steps"] == 2 * 512
    assert res["budgets"]["rl"]["trial_env_steps"] == 2 * 512
