"""TuningProblem: bounds validation, batched evaluation against single episodes, aggregation, caching."""

from __future__ import annotations

import numpy as np
import pytest

from exo_gym.sim.config import SimConfig
from exo_gym.sim.metrics import cvar
from exo_gym.sim.objective import Weights
from tuning.problem import TuningProblem, scenario_seeds


@pytest.mark.parametrize("bounds, match", [
    ({"wn": (600.0, 10.0)}, r"bounds\[wn\]: low must be < high"),
    ({"wn": (50.0, 50.0)}, r"bounds\[wn\]: low must be < high"),
    ({"zeta": (0.0, 5.0)}, r"bounds\[zeta\]: low must be > 0"),
    ({"zeta": (-1.0, 5.0)}, r"bounds\[zeta\]: low must be > 0"),
    ({"foo": (1.0, 2.0)}, r"bounds: unknown gain 'foo'"),
    ({"lam": (1.0, 2.0)}, r"bounds: gain 'lam' is not free"),
])
def test_bad_bounds_are_refused(bounds, match):
    with pytest.raises(ValueError, match=match):
        TuningProblem("smc_irc", "wn,zeta", bounds=bounds, duration=0.1)


@pytest.mark.parametrize("kwargs, match", [
    ({"params": "wn,foo"}, r"params: unknown gain 'foo'"),
    ({"controller": "smc", "params": "wn"}, r"params: unknown gain 'wn' for smc"),
    ({"objective": "rmse"}, r"objective must be one of"),
    ({"aggregate": "max"}, r"aggregate must be one of"),
    ({"rmse_max": 0.0}, r"rmse_max must be > 0"),
    ({"n_seeds": 4}, r"nominal scenario is deterministic"),
    ({"scenario": "realistic", "seeds": [3, 3]}, r"repeated seed"),
])
def test_bad_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TuningProblem(**{"controller": "smc_irc", "duration": 0.1, **kwargs})


def test_scenario_seeds_are_disjoint_and_reproducible():
    tune, held = scenario_seeds(7, 16, 16)
    assert len(set(tune) | set(held)) == 32
    assert (tune, held) == scenario_seeds(7, 16, 16)
    assert scenario_seeds(7, 16, 3) == (tune, held[:3])        # tuning seeds ignore n_held
    p = TuningProblem("smc_irc", scenario="realistic", seeds=[1, 2], n_held_out=5, duration=0.1)
    assert p.seeds == [1, 2] and len(p.held_out_seeds) == 5 and not set(p.held_out_seeds) & {1, 2}


@pytest.mark.parametrize("aggregate", ["mean", "cvar"])
def test_batch_evaluation_matches_single_episodes(aggregate):
    """One batch call of candidates x seeds gives each candidate's per-seed episodes, aggregated."""
    p = TuningProblem("smc_irc", "wn,zeta", scenario="realistic", n_seeds=3, duration=0.6,
                      aggregate=aggregate, rmse_max=2.0)
    u = np.array([[0.0, 0.0], [0.4, -0.3], [-0.5, 0.6]])
    calls = p.batch_calls
    ev = p.evaluate(u)
    assert p.batch_calls == calls + 1 and p.evaluations == 9
    cfg = SimConfig("smc_irc", scenario="realistic", duration=0.6)
    agg = np.mean if aggregate == "mean" else (lambda x, axis: cvar(x, 0.9, axis=axis))
    for i in range(3):
        ms = [cfg.run(p.space.to_gains(u[i]), seed=s, record=False).metrics for s in p.seeds]
        ci = np.array([m.chattering_index.sum() for m in ms])
        rm = np.array([m.rmse_deg for m in ms])
        np.testing.assert_allclose(ev.objective[i], agg(ci, axis=0), rtol=1e-12)
        np.testing.assert_allclose(ev.rmse[i], agg(rm, axis=0), rtol=1e-12)
        np.testing.assert_allclose(ev.ci_mean[i], np.mean([m.chattering_index for m in ms], axis=0),
                                   rtol=1e-12)


def test_cache_same_u_same_value_no_new_episodes():
    p = TuningProblem("smc_irc", "wn,zeta", duration=0.5)
    u = np.array([[0.1, 0.2], [0.3, -0.4]])
    a = p.evaluate(u)
    n, calls = p.evaluations, p.batch_calls
    b = p.evaluate(u[::-1])
    assert p.evaluations == n and p.batch_calls == calls
    np.testing.assert_array_equal(a.objective, b.objective[::-1])
    # a fresh problem (empty cache) computes the same value
    np.testing.assert_array_equal(TuningProblem("smc_irc", "wn,zeta", duration=0.5).evaluate(u).objective,
                                  a.objective)


def test_scipy_vectorised_shapes():
    p = TuningProblem("smc_irc", "wn,zeta", duration=0.3)
    x = np.array([[0.0, 0.5, -0.5], [0.0, 0.2, 0.1]])        # (dim, S) as scipy passes it
    assert p.objective(x).shape == (3,)
    assert p.constraint_fun(x).shape == (4, 3)
    assert isinstance(p.objective(x[:, 0]), float)
    assert p.constraint_fun(x[:, 0]).shape == (4,)
    assert p.objective(np.zeros((2, 0))).shape == (0,)
    np.testing.assert_array_equal(p.constraint_fun(x)[:, 1], p.constraint_fun(x[:, 1]))


def test_objective_j_is_the_env_reward_definition():
    """Table 3 on the nominal scenario scores J = 3 (w_rmse + w_ci + w_en) by reward.py's definition."""
    w = Weights(1.0, 2.0, 0.5)
    p = TuningProblem("stsmc", "lam", objective="j", weights=w, duration=0.5)
    np.testing.assert_allclose(p.objective(np.zeros(1)), w.table3_value, rtol=1e-12)


def test_failure_is_infeasible_and_penalised():
    """A slow, under-damped IRC filter (wn and zeta at their lower bounds) loses the gait."""
    p = TuningProblem("smc_irc", "wn,zeta", duration=2.0, rmse_max=None)
    ev = p.evaluate(np.array([[-1.0, -1.0], [0.0, 0.0]]))
    assert ev.fail_rate[0] == 1.0 and ev.fail_rate[1] == 0.0
    assert p.feasible(ev).tolist() == [False, True]
    assert ev.objective[0] == p.fail_value > ev.objective[1]


def test_constraint_report_values():
    p = TuningProblem("smc_irc", "wn,zeta", duration=0.5, rmse_max=(1.0, 2.0, 3.0))
    rep = p.constraint_report(np.zeros(2))
    ev = p.evaluate(np.zeros(2))
    assert rep["rmse_deg"]["bound"] == [1.0, 2.0, 3.0]
    assert rep["rmse_deg"]["value"] == ev.rmse[0].tolist()
    assert rep["failure_rate"] == {"bound": 0.0, "value": 0.0, "ok": True}
    assert 0 < rep["irc_filter_stable"]["value"] < 1 and rep["irc_filter_stable"]["ok"]
