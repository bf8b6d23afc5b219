"""``exo-gym --plugin FILE.py COMMAND``: a plug-in controller is a controller in every command.

The plug-in is ``tests/control/twin_plugin.py``: classical SMC under the name ``twin_smc``, so every
command's numbers for it must be the built-in ``smc``'s (the same seeds, the same tuner seeds),
which proves the command ran the plug-in's controller rather than merely accepting its name.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from exo_gym.cli import main
from tests.control.test_plugins import TWIN, clean_plugins  # noqa: F401  (a fixture)

pytestmark = pytest.mark.usefixtures("clean_plugins")

SIM = ["--duration", "0.3"]


def _json(capsys, argv: list[str]) -> dict:
    capsys.readouterr()
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def _as_smc(text: str) -> str:
    return text.replace("twin_smc", "smc").replace("Twin SMC", "SMC")


def test_help_lists_the_plugin_controller(capsys):
    with pytest.raises(SystemExit) as ex:
        main(["--plugin", str(TWIN), "tune", "--help"])
    assert ex.value.code == 0
    out = capsys.readouterr().out
    assert "twin_smc" in out and "--plugin FILE.py" in out


def test_simulate_before_and_after_the_command(capsys):
    smc = _json(capsys, ["simulate", "--controller", "smc", *SIM, "--json"])
    for argv in (["--plugin", str(TWIN), "simulate"], ["simulate", "--plugin", str(TWIN)],
                 [f"--plugin={TWIN}", "simulate"]):
        twin = _json(capsys, [*argv, "--controller", "twin_smc", *SIM, "--json"])
        for k in ("rmse_deg", "chattering_index", "control_energy"):
            assert twin[k] == smc[k], (argv, k)


def test_robustness_is_smc_byte_for_byte(tmp_path, capsys):
    args = ["--scenario", "realistic", "--episodes", "4", *SIM, "--no-figures", "--quiet"]
    assert main(["robustness", "--controller", "smc", *args, "--out", str(tmp_path / "s")]) == 0
    assert main(["--plugin", str(TWIN), "robustness", "--controller", "twin_smc", *args,
                 "--out", str(tmp_path / "t")]) == 0
    for f in ("summary.csv", "report.md"):
        assert _as_smc((tmp_path / "t" / f).read_text()) == (tmp_path / "s" / f).read_text(), f


def test_tune_and_pareto_find_smcs_gains(tmp_path, capsys):
    tune = ["--params", "K,phi", "--budget", "24", *SIM, "--seed", "0", "--quiet"]
    printed = {}
    for name, head in (("smc", []), ("twin_smc", ["--plugin", str(TWIN)])):
        capsys.readouterr()
        assert main([*head, "tune", "--controller", name, *tune, "--out", str(tmp_path / name)]) == 0
        printed[name] = capsys.readouterr().out
    smc, twin = (json.loads((tmp_path / n / "result.json").read_text()) for n in ("smc", "twin_smc"))
    assert twin["gains"] == smc["gains"] and twin["objective"] == smc["objective"]
    # the recorded re-run command loads the plug-in, and its default gains are not "Table 3"'s
    assert twin["command"].startswith(f"exo-gym --plugin {TWIN} tune --controller twin_smc ")
    assert f"re-run: `{twin['command']}`" in printed["twin_smc"]
    assert "| default |" in printed["twin_smc"] and "Table 3" not in printed["twin_smc"]
    assert "| Table 3 |" in printed["smc"]
    pareto = ["--params", "K", "--eps", "0.5", "--budget", "16", *SIM, "--quiet", "--json"]
    ps = _json(capsys, ["pareto", "--controller", "smc", *pareto, "--out", str(tmp_path / "ps")])
    pt = _json(capsys, ["--plugin", str(TWIN), "pareto", "--controller", "twin_smc", *pareto,
                        "--out", str(tmp_path / "pt")])
    assert [p["gains"] for p in pt["controllers"]["twin_smc"]["points"]] == \
        [p["gains"] for p in ps["controllers"]["smc"]["points"]]


def test_benchmark_both_ways_of_giving_the_plugin(tmp_path, capsys):
    args = ["--scenario", "nominal", "--controllers", "twin_smc,smc", "--budget", "20", *SIM, "--quiet",
            "--no-figures", "--json"]
    new = _json(capsys, ["--plugin", str(TWIN), "benchmark", *args, "--out", str(tmp_path / "a")])
    old = _json(capsys, ["benchmark", "--plugin", str(TWIN), *args, "--out", str(tmp_path / "b")])
    c = new["controllers"]
    assert c["twin_smc"]["tuned_gains"] == c["smc"]["tuned_gains"]
    assert old["controllers"] == c
    assert new["command"].startswith(f"exo-gym --plugin {TWIN} benchmark ")


def test_compare_runs_it_beside_the_paper(tmp_path, capsys):
    assert main(["--plugin", str(TWIN), "compare", "--controllers", "twin_smc", "--reference", "sine",
                 *SIM, "--no-figures", "--out", str(tmp_path)]) == 0
    rows = (tmp_path / "comparison.csv").read_text().splitlines()
    smc = [r.split(",") for r in rows if r.startswith("sine,smc,")]
    twin = [r.split(",") for r in rows if r.startswith("sine,twin_smc,")]
    assert len(twin) == 3
    for s, t in zip(smc, twin, strict=True):
        assert t[2:4] == s[2:4] and t[4] == "" and t[5:] == s[5:]     # no published values for it
    assert "Other controllers, default gains" in (tmp_path / "comparison.md").read_text()


def test_export_refuses_a_plugin_without_c_code(tmp_path, capsys):
    rc = main(["--plugin", str(TWIN), "export", "--target", "c", "--controller", "twin_smc",
               "--out", str(tmp_path / "c")])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "twin_smc" in err and "no C code" in err
    assert not (tmp_path / "c" / "exo_controller.c").exists()


def test_the_env_by_name():
    import gymnasium as gym

    from exo_gym.control.plugins import load_file

    load_file(TWIN)
    rewards = {}
    for name in ("smc", "twin_smc"):
        env = gym.make("exo_gym:ExoLeg-v0", controller=name, mode="schedule", duration=0.3)
        env.reset(seed=1)
        r = [env.step(np.full(env.action_space.shape, 0.3, np.float32))[1] for _ in range(3)]
        rewards[name] = r
        env.close()
    assert rewards["twin_smc"] == rewards["smc"]


@pytest.mark.parametrize("argv, words", [
    (["--plugin", "/nonexistent/p.py", "robustness", "--out", "{out}"],
     ["exo-gym robustness: error: --plugin /nonexistent/p.py: no such file"]),
    (["robustness", "--plugin", "/nonexistent/p.py", "--out", "{out}"],
     ["exo-gym robustness: error: --plugin /nonexistent/p.py: no such file"]),
    (["robustness", "--plug", str(TWIN), "--controller", "twin_smc", "--out", "{out}"],
     ["exo-gym robustness: error: argument --plugin: give the option in full, not --plug"]),
    (["--plugin"], ["exo-gym: error: argument --plugin: expected one argument"]),
    (["--plugin", "/nonexistent/p.py", "--help"],
     ["exo-gym: error: --plugin /nonexistent/p.py: no such file"]),
    (["robustness", "--plugin"], ["exo-gym robustness: error: argument --plugin: expected one argument"]),
])
def test_refusals_are_one_line(argv, words, capsys, tmp_path):
    rc = main([a.replace("{out}", str(tmp_path / "o")) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert all(w in err for w in words), err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_train_evaluate_and_onnx_export(tmp_path, capsys, ray_session):
    """A tiny PPO run on the plug-in's controller, its held-out evaluation (local, and on the
    session's Ray workers: the same bytes) and its ONNX export."""
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("onnx")
    run = tmp_path / "run"
    small = ["n_steps=64", "batch_size=64", "n_epochs=1", "eval_freq=100000", "eval_episodes=1",
             "checkpoint_freq=100000", "env_kwargs.duration=0.3"]
    argv = ["--plugin", str(TWIN), "train", "--mode", "episodic", "--controller", "twin_smc",
            "--timesteps", "64", "--n-envs", "1", "--out", str(run), "--quiet"]
    for s in small:
        argv += ["--set", s]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert f"evaluate with: exo-gym --plugin {TWIN} evaluate --model {run}" in out
    evaluate = ["--plugin", str(TWIN), "evaluate", "--model", str(run), "--episodes", "4", "--no-figures",
                "--out", str(tmp_path / "ev"), "--overwrite"]
    ev = _json(capsys, [*evaluate, "--json"])
    assert ev["controller"] == "twin_smc"
    local = (tmp_path / "ev" / "evaluation.json").read_bytes()
    assert main([*evaluate, "--backend", "ray", "--workers", "1"]) == 0
    assert (tmp_path / "ev" / "evaluation.json").read_bytes() == local
    assert main(["--plugin", str(TWIN), "export", "--target", "onnx", "--model", str(run),
                 "--out", str(tmp_path / "onnx")]) == 0
    meta = json.loads((tmp_path / "onnx" / "policy.json").read_text())
    assert meta["controller"] == "twin_smc"
    assert Path(tmp_path / "onnx" / "policy.onnx").stat().st_size > 0
