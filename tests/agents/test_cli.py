"""``exo-gym train`` / ``exo-gym evaluate``: end to end, and the one-line exit-2 error contract."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("stable_baselines3")

from exo_gym.cli import main  # noqa: E402


@pytest.mark.slow
def test_train_then_evaluate_json(tmp_path, capsys):
    run = tmp_path / "run"
    base = tmp_path / "base.json"     # base gains (the action's centre) from a file
    base.write_text(json.dumps({"controller": "smc_irc", "gains": {"wn": 70.0, "zeta": 4.0}}))
    assert main(["train", "--mode", "episodic", "--timesteps", "64", "--n-envs", "2", "--seed", "2",
                 "--set", "env_kwargs.duration=0.3", "--set", "n_steps=16", "--set", "batch_size=32",
                 "--set", "eval_episodes=1", "--set", f"env_kwargs.gains={base}", "--quiet",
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
    (["train", "--timesteps", "0"], "--timesteps: must be > 0"),
    (["train", "--timesteps", "-5"], "--timesteps: must be > 0"),
    (["train", "--n-envs", "0"], "--n-envs: must be > 0"),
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


BAD_GAINS = {"list": "[1, 2]", "null": "null",
             "unknown_key": '{"controller": "smc_irc", "gains": {"wn": 70, "bogus": 1}}'}


@pytest.mark.parametrize("extra, needle", [
    (["--set", "learning_rate=abc"], "--set learning_rate: not a number: 'abc'"),
    (["--set", "ent_coef=[1,2]"], "--set ent_coef: not a number: [1, 2]"),
    (["--set", "env_kwargs.bogus=1"], "--set env_kwargs.bogus: not an argument of ExoLeg-v0"),
    (["--set", "n_epochs=1000000000"], "n_epochs x steps (PPO's sample passes)"),
    (["--set", "n_epochs=abc"], "--set n_epochs must be an integer"),
    (["--set", "gamma=2"], "--set gamma must be <= 1"),
    (["--set", "batch_size=1"], "--set batch_size must be >= 2"),
    (["--set", "clip_range=lin_x"], "--set clip_range: not a number or lin_<number>"),
    (["--set", "policy_kwargs.net_arch=[64, -1]"], "--set policy_kwargs.net_arch layer width must be >= 1"),
    (["--set", "policy_kwargs.activation_fn=os.system"], "policy_kwargs.activation_fn: unknown activation"),
    (["--set", "policy_kwargs.optimizer_class=x"], "policy_kwargs.optimizer_class: unknown policy keyword"),
    (["--set", "normalize=dict(clip_obs=-1)"], "--set normalize: normalize.clip_obs must be > 0"),
    (["--set", "rollout_buffer_class=x"], "--set rollout_buffer_class: not supported"),
    (["--set", "eval_freq=0"], "--set eval_freq must be >= 1"),
    (["--set", "torch_threads=1.5"], "--set torch_threads must be an integer"),
    (["--set", "env_kwargs.duration=abc"], "env_kwargs: duration must be finite and > 0"),
    (["--set", "n_steps=100000000"], "the rollout buffer (n_steps 100000000 x n_envs 2) needs"),
    (["--timesteps", "100000000000"], "over the limit"),
    (["--n-envs", "1000000000"], "over the limit"),
    (["--seed", "-1"], "--seed: must be >= 0"),
    (["--resume", "x", "--overwrite"], "give one of them"),
    (["--trust-pickle"], "--trust-pickle only applies to --resume"),
] + [(["--set", f"env_kwargs.gains=GAINS:{k}"], "gains") for k in BAD_GAINS])
def test_train_validates_everything_before_the_run_folder(extra, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    # on a cold kernel cache the env's first build says on stderr that it compiles: not the refusal
    monkeypatch.setenv("EXO_GYM_QUIET_COMPILE", "1")
    out = tmp_path / "run"
    for k, text in BAD_GAINS.items():
        (tmp_path / f"{k}.json").write_text(text)
    extra = [e.replace("GAINS:", str(tmp_path) + "/") + (".json" if e.startswith("env_kwargs.gains=GAINS")
                                                          else "") for e in extra]
    argv = ["train", "--timesteps", "64", "--n-envs", "2", "--quiet", "--out", str(out)] + extra
    if "--resume" in extra:
        argv = ["train", "--resume", "x", "--overwrite"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert needle in err, err
    assert not out.exists() and not (tmp_path / "runs").exists()


@pytest.mark.parametrize("kind", list(BAD_GAINS))
def test_evaluate_bad_tuned_baseline_file_one_line(kind, norm_run, capsys, tmp_path):
    f = tmp_path / "g.json"
    f.write_text(BAD_GAINS[kind])
    out = tmp_path / "ev"
    assert main(["evaluate", "--model", str(norm_run), "--episodes", "1", "--baseline", f"table3,tuned:{f}",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(f) in err, err
    assert not out.exists()          # checked before the output folder and any episode


def test_evaluate_bad_scenario_names_the_option(norm_run, capsys, tmp_path):
    out = tmp_path / "e"
    assert main(["evaluate", "--model", str(norm_run), "--scenario", "windy", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("exo-gym evaluate: error: --scenario windy: scenario must be one of"), err
    assert not (tmp_path / "e").exists()


def test_every_option_states_its_default():
    import argparse

    from agents.cli import add_arguments

    for name in ("train", "evaluate"):
        p = argparse.ArgumentParser()
        add_arguments(name, p)
        for a in p._actions:
            if a.dest == "help" or a.option_strings == ["--quiet", "--no-progress"]:   # shared helper's
                continue
            assert a.help and ("default" in a.help or "required" in a.help), (name, a.option_strings)
    p = argparse.ArgumentParser()
    add_arguments("train", p)
    help_text = p.format_help().replace("\n", " ")
    # the shipped configs' numbers, not "the config's"
    assert "60000 for episodic, 2000000 for schedule" in " ".join(help_text.split())
    assert p.parse_args(["--no-progress"]).quiet and p.parse_args(["--quiet"]).quiet


def test_train_prints_the_evaluate_command_that_loads_its_model(tmp_path, capsys):
    run = tmp_path / "my run"
    assert main(["train", "--mode", "episodic", "--timesteps", "32", "--n-envs", "2",
                 "--set", "env_kwargs.duration=0.3", "--set", "n_steps=16", "--set", "batch_size=32",
                 "--set", "eval_episodes=1", "--quiet", "--out", str(run)]) == 0
    lines = capsys.readouterr().out.splitlines()
    cmd = next(ln for ln in lines if ln.startswith("evaluate with: "))[len("evaluate with: "):]
    import shlex

    argv = shlex.split(cmd)
    assert argv[:2] == ["exo-gym", "evaluate"]
    assert main([*argv[1:], "--episodes", "1", "--no-figures"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"loaded {run / 'best' / 'model.zip'}") and "saved at step 32" in out
