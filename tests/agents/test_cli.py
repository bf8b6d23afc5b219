"""``exo-gym train`` / ``exo-gym evaluate``: end to end, and the one-line exit-2 error contract."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("stable_baselines3")

from exo_gym.cli import main  # noqa: E402


def test_train_then_evaluate_json(tmp_path, capsys):
    run = tmp_path / "run"
    base = tmp_path / "base.json"     # base gains (the action's centre) from a file
    base.write_text(json.dumps({"controller": "smc_irc", "gains": {"wn": 70.0, "zeta": 4.0}}))
    assert main(["train", "--mode", "episodic", "--timesteps", "64", "--n-envs", "2", "--seed", "2",
                 "--set", "env_kwargs.duration=0.3", "--set", "n_steps=16", "--set", "batch_size=32",
                 "--set", "eval_episodes=1", "--set", f"env_kwargs.gains={base}", "--no-progress",
                 "--out", str(run), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["timesteps"] == 64 and summary["run_dir"] == str(run)
    conf = json.loads((run / "config.json").read_text())
    assert conf["commands"][0].startswith("exo-gym train ")
    # the run keeps its own copy of the base gains: overwriting the original changes nothing
    assert conf["env_kwargs"]["gains"] == str(run / "base_gains.json")
    assert json.loads((run / "base_gains.json").read_text())["gains"]["wn"] == 70.0
    base.write_text(json.dumps({"controller": "smc_irc", "gains": {"wn": 300.0, "zeta": 1.0}}))
    tuned = tmp_path / "tuned.json"
    tuned.write_text(json.dumps({"controller": "smc_irc", "gains": {"wn": 50.0, "zeta": 6.0}}))
    assert main(["evaluate", "--model", str(run), "--episodes", "2", "--seed", "1", "--no-figures",
                 "--baseline", f"table3,tuned:{tuned}", "--out", str(tmp_path / "ev"), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res["controllers"]) == {"policy", "table3", "tuned:tuned.json"}
    assert res["controllers"]["table3"]["J"]["mean"] == pytest.approx(6.0)   # Table 3 on nominal
    assert res["controllers"]["tuned:tuned.json"]["J"]["mean"] != res["controllers"]["table3"]["J"]["mean"]
    assert (tmp_path / "ev" / "evaluation.md").is_file()
    assert res["env_kwargs"]["gains"] == str(run / "base_gains.json")


@pytest.mark.parametrize("argv, needle", [
    (["train", "--controller", "pid"], "invalid choice"),
    (["train", "--mode", "online"], "invalid choice"),
    (["train", "--timesteps", "0"], "--timesteps must be > 0"),
    (["train", "--timesteps", "-5"], "--timesteps must be > 0"),
    (["train", "--n-envs", "0"], "--n-envs must be > 0"),
    (["train", "--set", "nonsense"], "KEY=VALUE"),
    (["train", "--set", "learning_rat=1"], "unknown hyperparameter"),
    (["train", "--config", "/nonexistent/ppo.yaml"], "does not exist"),
    (["train", "--resume", "/nonexistent/run"], "not a run folder"),
    (["train", "--scenario", "windy", "--timesteps", "8"], "scenario"),
    (["evaluate", "--model", "/nonexistent/model.zip"], "does not exist"),
    (["evaluate", "--model", "/"], "no model.zip"),
    (["evaluate", "--model", "x.zip", "--episodes", "0"], "must be > 0"),
])
def test_bad_options_one_line_exit_2(argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)      # nothing may be written into the repository
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert needle in err, err
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())
