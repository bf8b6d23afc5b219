"""Plug-in controllers on Ray workers: ``--backend ray`` and ``exo-gym sweep``.

The session's Ray workers know a plug-in controller only because the tasks carry the driver's
plug-in files (:mod:`exo_gym.sim.ray_backend`) and the sweep's config records them
(``agents/sweep_trial.py``).  ``adaptive_smc`` of ``examples/custom_controller.py`` has its law in
the plug-in file, so a worker's kernel imports the plug-in module by its name.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from exo_gym.cli import main
from tests.control.test_plugins import TWIN, clean_plugins  # noqa: F401  (a fixture)

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("clean_plugins")]

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "custom_controller.py"


def test_ray_backend_gives_the_bytes_of_local(ray_session, tmp_path, capsys):
    args = ["--plugin", str(EXAMPLE), "robustness", "--controller", "adaptive_smc", "--scenario", "realistic",
            "--episodes", "12", "--chunk", "3", "--duration", "0.3", "--no-figures", "--quiet"]
    assert main([*args, "--backend", "local", "--out", str(tmp_path / "local")]) == 0
    assert main([*args, "--backend", "ray", "--workers", "2", "--out", str(tmp_path / "ray")]) == 0
    for f in ("summary.csv", "report.md", "results.json"):
        assert (tmp_path / "ray" / f).read_bytes() == (tmp_path / "local" / f).read_bytes(), f
    timing = json.loads((tmp_path / "ray" / "timing.json").read_text())["backend"]
    assert timing["backend"] == "ray" and sum(timing["tasks_by_node"].values()) == 4
    tune = ["--plugin", str(TWIN), "tune", "--controller", "twin_smc", "--params", "K", "--budget", "12",
            "--duration", "0.3", "--quiet", "--json"]
    capsys.readouterr()
    assert main([*tune, "--backend", "local", "--out", str(tmp_path / "tl")]) == 0
    assert main([*tune, "--backend", "ray", "--workers", "2", "--out", str(tmp_path / "tr")]) == 0
    local, ray = (json.loads((tmp_path / d / "result.json").read_text()) for d in ("tl", "tr"))
    assert ray["gains"] == local["gains"] and ray["objective"] == local["objective"]


def test_a_sweep_trains_and_ranks_a_plugin_controller(ray_session, tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(yaml.safe_dump({
        "name": "twin",
        "train": {"mode": "episodic", "controller": "twin_smc", "scenario": "nominal", "timesteps": 128,
                  "n_envs": 2, "set": {"env_kwargs.duration": 0.3, "n_steps": 32, "batch_size": 32,
                                       "n_epochs": 1, "eval_freq": 64, "eval_episodes": 1,
                                       "checkpoint_freq": 64}},
        "search": {"learning_rate": {"choice": [1.0e-3]}, "seed": {"grid": [0]}},
        "scheduler": {"type": "asha", "grace_period": 128, "reduction_factor": 2},
        "num_samples": 1, "max_concurrent": 1,
        "evaluation": {"top_k": 1, "episodes": 2, "retrain_seeds": 1}}))
    out = tmp_path / "sweep"
    assert main(["--plugin", str(TWIN), "sweep", "--config", str(cfg), "--out", str(out), "--quiet",
                 "--json"]) == 0, capsys.readouterr().err
    spec = json.loads((out / "sweep_config.json").read_text())
    assert spec["plugins"] == [str(TWIN.resolve())]
    assert spec["commands"][0].startswith(f"exo-gym --plugin {TWIN} sweep ")
    res = json.loads((out / "sweep.json").read_text())
    (trial,) = res["trials"]
    recorded = json.loads((out / trial["run_dir"] / "config.json").read_text())["commands"][0]
    assert recorded.startswith(f"exo-gym --plugin {TWIN.resolve()} train --mode episodic "
                               "--controller twin_smc")
    assert trial["status"] == "completed" and trial["selection"]["failure_rate"] == 0.0
    # the re-training, a Ray task too, loads the plug-in before it trains
    (again,) = res["test"]["retrained"]
    assert again["steps"] == 128 and again["failure_rate"] == 0.0
    # J is scaled by SMC at its default gains (3 joints x 2 terms = 6 there): the worker's
    # twin_smc at its defaults is SMC's law exactly
    assert res["selection_baselines"]["table3"]["J_mean"] == 6.0
    assert res["test"]["baselines"]["table3"]["J_mean"] == 6.0
