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


def test_three_pools_disjoint_de_seed_varied_pools_fixed(monkeypatch):
    calls = []
    real = bm.solve_de

    def spy(problem, *, budget, seed, progress):
        calls.append((seed, list(problem.seeds), list(problem.held_out_seeds)))
        return real(problem, budget=budget, seed=seed, progress=progress)

    monkeypatch.setattr(bm, "solve_de", spy)
    res, _ = bm.run_benchmark(["smc"], "realistic", budget=40, n_seeds=2, n_select=2, n_held_out=3,
                              tuner_seeds=3, seed=4, **SHORT)
    s = res["settings"]
    tune, sel, test = (set(s[k]) for k in ("tuning_seeds", "selection_seeds", "held_out_seeds"))
    assert (len(tune), len(sel), len(test)) == (2, 2, 3)
    assert not tune & sel and not tune & test and not sel & test
    # DE's seed differs per tuner seed; the scenario pools do not
    assert [c[0] for c in calls] == s["de_seeds"] == bm.tuner_seed_values(4, 3)
    assert len(set(s["de_seeds"])) == 3
    assert all(c[1] == s["tuning_seeds"] and c[2] == s["held_out_seeds"] for c in calls)
    runs = res["controllers"]["smc"]["runs"]
    assert len({json.dumps(r["gains"], sort_keys=True) for r in runs}) > 1      # different candidates
    # every tuner seed's gains on every test episode: the pooled row, and the matrix it ranks on
    d = res["controllers"]["smc"]
    assert d["held_out"]["tuned"]["episodes"] == 9 and np.shape(d["test_J"]["tuned"]) == (3, 3)
    # the written gains are the run the selection pool picked
    pick = int(np.argmin([r["J_selection"] for r in runs]))
    assert d["selected_run"] == pick and d["tuned_gains"] == runs[pick]["gains"]


def test_pools_do_not_move_with_each_other():
    from tuning.problem import scenario_seeds, selection_seeds

    tune, test = scenario_seeds(7, 4, 32)
    sel = selection_seeds(7, 8, tune + test)
    assert selection_seeds(7, 3, tune + test) == sel[:3]                # a prefix: n does not move it
    assert scenario_seeds(7, 4, 32) == (tune, test)
    # a seed the stream would draw but another pool holds is skipped
    assert selection_seeds(7, 2, tune + test + [sel[0]]) == sel[1:3]
    assert not set(sel) & set(tune + test)


def test_row_iqm_is_scipys_trimmed_mean_and_rows_rank_on_it():
    from scipy.stats import trim_mean

    res, _ = bm.run_benchmark(["smc", "ctc"], "realistic", budget=20, n_seeds=2, n_select=1, n_held_out=4,
                              tuner_seeds=2, seed=1, **SHORT)
    for d in res["controllers"].values():
        for which in ("tuned", "default"):
            j = np.asarray(d["test_J"][which])
            e = d["estimate"][which]
            assert e["iqm"] == pytest.approx(trim_mean(j.ravel(), 0.25), rel=1e-12)
            assert e["low"] <= e["iqm"] <= e["high"]
            per_run = [trim_mean(row, 0.25) for row in j]
            assert e["spread"] == pytest.approx([min(per_run), max(per_run)], rel=1e-12)
    from exo_gym.analysis.benchmark import leaderboard_rows

    rows = leaderboard_rows(res)
    assert [r["rank"] for r in rows] == sorted(r["rank"] for r in rows)


def test_ties_by_overlap_constructed():
    from exo_gym.analysis.benchmark import leaderboard_markdown, leaderboard_rows, rank_with_ties

    # A and B overlap, C lies above both, D overlaps C only
    est = [(1.0, 0.5, 1.5), (2.0, 1.4, 2.5), (3.0, 2.6, 3.2), (3.1, 3.0, 3.5)]
    assert rank_with_ties(est) == [1, 1, 3, 3]
    assert rank_with_ties([(1.0, 0.9, 1.1), (2.0, 1.9, 2.1)]) == [1, 2]     # apart: ranked
    # not transitive: the third overlaps the second only, so it ranks below the first alone
    assert rank_with_ties([(1.0, 0.5, 1.5), (2.0, 1.4, 2.5), (2.4, 1.6, 3.0)]) == [1, 1, 2]
    # zero-width intervals of the same law a rounding apart tie; a real gap does not
    x = 5.74225075938901
    assert rank_with_ties([(x, x, x), (x + 4e-15, x + 4e-15, x + 4e-15)]) == [1, 1]
    assert rank_with_ties([(x, x, x), (x * (1 + 1e-6),) * 3]) == [1, 2]
    res, _ = bm.run_benchmark(["smc", "ctc"], "nominal", budget=20, tuner_seeds=2, **SHORT)
    # overwrite the four rows' estimates with two overlapping pairs apart from each other
    fake = {("smc", "tuned"): (1.0, 0.9, 1.2), ("ctc", "tuned"): (1.1, 1.0, 1.3),
            ("smc", "default"): (5.0, 4.8, 5.2), ("ctc", "default"): (5.1, 5.1, 5.1)}
    for (c, w), (p, lo, hi) in fake.items():
        res["controllers"][c]["estimate"][w].update(iqm=p, low=lo, high=hi)
    rows = leaderboard_rows(res)
    assert [(r["controller"], r["gains"], r["rank"], r["tie"]) for r in rows] == [
        ("smc", "tuned", 1, True), ("ctc", "tuned", 1, True),
        ("smc", "default", 3, True), ("ctc", "default", 3, True)]
    assert rows[0]["ties_with"] == [("ctc", "tuned")] and rows[3]["ties_with"] == [("smc", "default")]
    md = leaderboard_markdown(res)
    assert md.count("| 1 (tie) |") == 2 and md.count("| 3 (tie) |") == 2
    assert "| CTC (PD) tuned (1) |" in md and "| SMC default (3) |" in md
    # nominal (deterministic): tuned rows at the CI floor tie even when their intervals are apart
    fake[("ctc", "tuned")] = (2.0, 1.9, 2.1)
    for (c, w), (p, lo, hi) in fake.items():
        res["controllers"][c]["estimate"][w].update(iqm=p, low=lo, high=hi)
    ci = {"smc": [100.0, 100.0, 100.0], "ctc": [100.5, 100.5, 100.5]}     # totals 300 and 301.5
    for c, v in ci.items():
        res["controllers"][c]["held_out"]["tuned"]["chattering_index"]["mean"] = v
    rows = leaderboard_rows(res)
    assert [(r["controller"], r["rank"], r["tie"]) for r in rows if r["gains"] == "tuned"] == [
        ("smc", 1, True), ("ctc", 1, True)]
    ci["ctc"] = [110.0] * 3                                               # 10 % above the floor
    res["controllers"]["ctc"]["held_out"]["tuned"]["chattering_index"]["mean"] = ci["ctc"]
    rows = leaderboard_rows(res)
    assert [(r["controller"], r["rank"], r["tie"]) for r in rows if r["gains"] == "tuned"] == [
        ("smc", 1, False), ("ctc", 2, False)]


def test_full_and_default_sizes():
    assert bm.resolve_sizes("realistic") == {
        "n_seeds": bm.SIZES["default"]["n_seeds"], "n_held_out": bm.SIZES["default"]["n_held_out"],
        "n_select": bm.SIZES["default"]["n_select"], "tuner_seeds": bm.SIZES["default"]["tuner_seeds"],
        "budget": bm.SIZES["default"]["candidates"]["other"] * bm.SIZES["default"]["n_seeds"]}
    f = bm.SIZES["full"]
    assert bm.resolve_sizes("stress", full=True) == {
        "n_seeds": f["n_seeds"], "n_held_out": f["n_held_out"], "n_select": f["n_select"],
        "tuner_seeds": f["tuner_seeds"], "budget": f["candidates"]["other"] * f["n_seeds"]}
    assert bm.resolve_sizes("nominal", full=True)["budget"] == f["candidates"]["nominal"]
    assert bm.resolve_sizes("nominal")["n_select"] == 0
    # a given size wins; the budget follows the given tuning seeds
    assert bm.resolve_sizes("realistic", full=True, n_seeds=2)["budget"] == 2 * f["candidates"]["other"]
    assert f["tuner_seeds"] >= 3 and bm.SIZES["default"]["tuner_seeds"] >= 3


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
