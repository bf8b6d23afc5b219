"""The benchmark driver: one J for every controller, same budget, disjoint held-out seeds,
reproducible result files, plug-in controllers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from exo_gym.cli import main
from tuning import benchmark as bm

ROOT = Path(__file__).resolve().parents[2]
SHORT = {"duration": 0.3}


def test_nominal_benchmark_common_j_and_tuned_not_worse():
    res, timing = bm.run_benchmark(["smc", "ctc"], "nominal", budget=20, **SHORT)
    s = res["settings"]
    assert s["budget"] == 20 and s["n_held_out"] == 0 and s["tuning_seeds"] == []
    smc, ctc = res["controllers"]["smc"], res["controllers"]["ctc"]
    # the scales are SMC's own Table 3 metrics: it scores 3 joints x 2 terms
    assert smc["tuning"]["J_default"] == pytest.approx(6.0, rel=1e-12)
    assert smc["held_out"]["default"]["J"]["mean"] == pytest.approx(6.0, rel=1e-12)
    for d in (smc, ctc):
        assert all(r["evaluations"] <= 20 for r in d["runs"]) and len(d["runs"]) == 3
        assert d["tuning"]["J_tuned"] <= d["tuning"]["J_default"]      # the default is in DE's population
        assert len(d["free"]) == 3 * len(d["default_gains"])           # every gain, per joint
    assert set(timing["controllers"]) == {"smc", "ctc"}


def test_disturbed_benchmark_holds_seeds_out():
    res, _ = bm.run_benchmark(["smc"], "realistic", budget=20, n_seeds=2, n_held_out=3, seed=4, **SHORT)
    s = res["settings"]
    assert len(s["tuning_seeds"]) == 2 and len(s["held_out_seeds"]) == 3
    assert not set(s["tuning_seeds"]) & set(s["held_out_seeds"])
    ev = res["controllers"]["smc"]["held_out"]["tuned"]
    assert ev["episodes"] == 3 and len(ev["rmse_deg"]["cvar90"]) == 3
    # the tuning problem drew the same seeds (the driver checks it): same rule, same selection seed
    assert s["objective"]["smc_table3_tuning_seeds"]["episodes"] == 2


def test_settings_are_refused_before_any_work():
    with pytest.raises(ValueError, match="--seeds"):
        bm.run_benchmark(["smc"], "nominal", budget=20, n_seeds=2, **SHORT)
    with pytest.raises(ValueError, match="--budget"):
        bm.run_benchmark(["smc"], "realistic", budget=5, n_seeds=2, n_held_out=2, **SHORT)
    with pytest.raises(ValueError, match="limit|exceed|too"):
        bm.run_benchmark(["smc"], "realistic", budget=10**9, n_seeds=2, n_held_out=2)


def _cli(tmp_path, name, *extra):
    out = tmp_path / name
    rc = main(["benchmark", "--scenario", "nominal", "--controllers", "smc,smc_lpf", "--budget", "20",
               "--duration", "0.3", "--quiet", "--out", str(out), *extra])
    assert rc == 0
    return out


def test_same_seed_same_bytes_and_the_files(tmp_path, capsys):
    a = _cli(tmp_path, "a")
    capsys.readouterr()
    b = _cli(tmp_path, "b", "--json")
    printed = json.loads(capsys.readouterr().out)
    assert set(printed["controllers"]) == {"smc", "smc_lpf"}
    for f in ("leaderboard.md", "leaderboard.csv", "benchmark.json", "gains/smc.json", "scatter.png",
              "bode_smc_lpf.png"):
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    res = json.loads((a / "benchmark.json").read_text())
    assert "timing" not in json.dumps(res) and (a / "timing.json").exists()
    assert res["files"] == sorted(res["files"])
    # the tuned gains file is what `exo-gym simulate --gains` reads
    assert main(["simulate", "--controller", "smc_lpf", "--gains", str(a / "gains" / "smc_lpf.json"),
                 "--duration", "0.3", "--json"]) == 0


def test_plugin_controller_joins(tmp_path):
    out = tmp_path / "p"
    # a copy: numba names a function's cache file after the source file, not the module, so a
    # plug-in run of examples/custom_controller.py would leave in examples/__pycache__ a cache
    # that names the plug-in's module, which the script itself cannot load (numba's own limit)
    plugin = tmp_path / "custom_controller.py"
    plugin.write_text((ROOT / "examples" / "custom_controller.py").read_text())
    rc = main(["benchmark", "--scenario", "nominal", "--plugin", str(plugin),
               "--controllers", "adaptive_smc,smc", "--budget", "20", "--duration", "0.3", "--quiet",
               "--no-figures", "--out", str(out)])
    assert rc == 0
    res = json.loads((out / "benchmark.json").read_text())
    assert list(res["controllers"]) == ["adaptive_smc", "smc"]
    assert np.isfinite(res["controllers"]["adaptive_smc"]["held_out"]["tuned"]["J"]["mean"])
