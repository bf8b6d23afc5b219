"""Solvers: the paper's two-gain problem beats Table 3, infeasibility is reported, seeded runs repeat."""

from __future__ import annotations

import numpy as np
import pytest

from tuning.pareto import front_csv, non_dominated, run_sweep
from tuning.problem import TuningProblem
from tuning.solvers import grid_scan, plot_grid, result_dict, solve_de, solve_local

DUR = 2.0


def _problem(**kw):
    return TuningProblem("smc_irc", "wn,zeta", duration=DUR, **{"rmse_max": 1.0, **kw})


def test_de_beats_table3_ci_under_an_rmse_bound_table3_meets():
    p = _problem()
    t3 = p.evaluate_arrays(p.table3_array)
    assert np.all(t3.rmse[0] <= 1.0)                     # the bound is one Table 3 meets
    r = solve_de(p, budget=240, seed=0)
    ev = r.evaluation
    assert r.feasible and np.all(ev.rmse[0] <= 1.0) and ev.fail_rate[0] == 0
    assert ev.ci_mean[0].sum() < t3.ci_mean[0].sum()
    assert r.evaluations <= 240
    # the history is monotone: the best feasible value never gets worse
    best = [h["best"] for h in r.history if h["best"] is not None]
    assert best and all(b1 <= b0 for b0, b1 in zip(best, best[1:], strict=False))


def test_unreachable_bound_is_reported_infeasible():
    p = _problem(rmse_max=1e-6)
    r = solve_de(p, budget=120, seed=0)
    assert not r.feasible
    assert r.message.startswith("infeasible")
    d = result_dict(r, held_out=False)
    assert d["feasible"] is False and d["constraints"]["rmse_deg"]["ok"] is False
    assert min(d["constraints"]["rmse_deg"]["value"]) > 1e-6


def test_seeded_runs_are_identical():
    a = solve_de(_problem(), budget=150, seed=3)
    b = solve_de(_problem(), budget=150, seed=3)
    np.testing.assert_array_equal(a.u, b.u)
    assert a.history == b.history and a.evaluations == b.evaluations
    assert a.gains == b.gains


@pytest.mark.parametrize("method", ["slsqp", "cobyla", "trust-constr"])
def test_local_search_from_table3_improves(method):
    p = _problem(rmse_max=0.8)
    r = solve_local(p, budget=60, method=method)
    t3 = p.evaluate(np.zeros(2))
    assert r.feasible and r.objective < t3.objective[0]
    assert r.evaluations <= 60


def test_grid_scan_one_batch_with_table3_node(tmp_path):
    p = _problem()
    calls = p.batch_calls
    g = grid_scan(p, n=5)
    assert p.batch_calls == calls + 1 and p.evaluations == 25
    i0 = np.where(g.u_axes[0] == 0.0)[0]
    assert len(i0) == 1                                          # Table 3 is a node
    np.testing.assert_allclose(g.values[0][i0[0]], 60.0)        # Table 3 wn
    obj = g.evaluation.objective.reshape(5, 5)
    assert g.result.feasible and g.result.objective == obj[g.feasible].min()
    plot_grid(g, tmp_path / "h.png")
    assert (tmp_path / "h.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_grid_needs_two_coordinates():
    with pytest.raises(ValueError, match="exactly two"):
        grid_scan(TuningProblem("smc_irc", "wn", duration=0.2), n=3)


def test_budget_too_small_is_refused():
    with pytest.raises(ValueError, match="budget"):
        solve_de(_problem(), budget=5)


def test_non_dominated():
    pts = [{"feasible": True, "ci_total": 1.0, "rmse_max_deg": 2.0},
           {"feasible": True, "ci_total": 2.0, "rmse_max_deg": 1.0},
           {"feasible": True, "ci_total": 2.0, "rmse_max_deg": 2.0},
           {"feasible": False, "ci_total": 0.5, "rmse_max_deg": 0.5}]
    assert non_dominated(pts) == [True, True, False, False]


def test_pareto_sweep_bounds_checkpoint_and_csv(tmp_path):
    ck = tmp_path / "ck.json"
    kw = dict(scenario="nominal", budget=60, seed=0, params="wn,zeta", duration=1.0, checkpoint=ck)
    r = run_sweep(["smc_irc"], [0.2, 1.0], **kw)
    d = r["controllers"]["smc_irc"]
    kinds = [p["kind"] for p in d["points"]]
    assert kinds.count("iso_table3") == 1 and len(kinds) == 3
    for p in d["points"]:
        if p["feasible"]:
            assert p["rmse_max_deg"] <= p["eps_deg"]
    iso = next(p for p in d["points"] if p["kind"] == "iso_table3")
    assert iso["eps_deg"] == d["table3"]["rmse_max_deg"]
    # Table 3 itself meets its own RMSE, so the iso point must be feasible and no worse in CI
    assert iso["feasible"] and iso["ci_total"] <= d["table3"]["ci_total"]
    # resuming from the checkpoint repeats the result without simulating the points again
    again = run_sweep(["smc_irc"], [0.2, 1.0], **kw)
    assert again["new_evaluations"] == 0 and again["resumed_points"] == 3
    assert again["controllers"]["smc_irc"]["points"] == d["points"]
    # a checkpoint whose numbers the current model does not reproduce is discarded, not trusted
    import json

    saved = json.loads(ck.read_text())
    saved["points"]["smc_irc"][0]["ci_total"] *= 1.01
    ck.write_text(json.dumps(saved))
    redo = run_sweep(["smc_irc"], [0.2, 1.0], **kw)
    assert redo["checkpoint_discarded"] == 3 and redo["resumed_points"] == 0
    assert redo["controllers"]["smc_irc"]["points"] == d["points"]
    lines = front_csv(r).splitlines()
    assert lines[0].startswith("controller,kind,eps_deg") and len(lines) == 1 + 1 + 3
