"""exo_gym.sim.objective: J from arrays, the failure rule, and the schedule mode's accumulator weights."""

from __future__ import annotations

import numpy as np
import pytest

from exo_gym.sim.metrics import Metrics
from exo_gym.sim.objective import (
    FAIL_FACTOR,
    PENALTY_SEEDS,
    Objective,
    Scales,
    Weights,
    failure_penalty,
)

#: Hand-made scales: no simulation needed for the algebra of J.
SCALES = Scales(rmse_deg=(1.0, 2.0, 0.5), chattering_index=(100.0, 200.0, 400.0),
                control_energy=(10.0, 20.0, 40.0), n_steps=1000)
R0, C0, E0 = (np.array(v) for v in (SCALES.rmse_deg, SCALES.chattering_index, SCALES.control_energy))


def _metrics(rmse, ci, en, failed) -> Metrics:
    z = np.zeros_like(np.asarray(rmse, dtype=float))
    return Metrics(rmse_deg=np.asarray(rmse, dtype=float), chattering_index=np.asarray(ci, dtype=float),
                   control_energy=np.asarray(en, dtype=float), ci_per_s=z, hf_share=z, s_p2p=z,
                   max_error_deg=z, max_torque=z, steps=np.zeros(np.shape(failed), int),
                   failed=np.asarray(failed), fail_reason="", fail_time=np.zeros(np.shape(failed)))


def test_table3_metrics_score_three_per_weighted_term():
    obj = Objective(SCALES, Weights(0.5, 2.0, 1.0))
    assert obj.value(R0, C0, E0, False) == pytest.approx(3 * 3.5, rel=1e-15)
    assert isinstance(obj.value(R0, C0, E0, False), float)


def test_value_of_a_batch_clips_and_penalises_failures_and_non_finite_metrics():
    obj = Objective(SCALES, Weights(1.0, 1.0, 0.0))
    assert obj.penalty == FAIL_FACTOR * 6.0
    rmse = np.stack([R0, 2 * R0, R0, np.full(3, np.nan), 1e6 * R0])
    ci = np.stack([C0] * 5)
    j = obj.value(rmse, ci, np.stack([E0] * 5), np.array([False, False, True, False, False]))
    np.testing.assert_allclose(j, [6.0, 9.0, 60.0, 60.0, 60.0], rtol=1e-15)
    assert Objective(SCALES, Weights(), j_fail=7.5).value(2 * R0, C0, E0, False) == 7.5   # 9 clipped


def test_value_of_metrics_is_value_of_their_arrays():
    obj = Objective(SCALES, Weights(1.0, 0.5, 0.25))
    rng = np.random.default_rng(0)
    rmse, ci, en = rng.uniform(0.5, 2.0, (3, 4, 3)) * np.stack([R0, C0, E0])[:, None]
    failed = np.array([False, True, False, False])
    np.testing.assert_array_equal(obj.value_of(_metrics(rmse, ci, en, failed)),
                                  obj.value(rmse, ci, en, failed))


def test_accumulator_weights_are_the_per_unit_costs_of_e2_ci_and_en():
    w = Weights(0.5, 2.0, 0.25)
    c = Objective(SCALES, w).accumulator_weights(10)
    assert c.shape == (9,)
    np.testing.assert_allclose(c[0:3], w.w_rmse / (SCALES.n_steps * np.radians(R0) ** 2), rtol=1e-14)
    np.testing.assert_allclose(c[3:6], w.w_ci / C0, rtol=1e-15)
    np.testing.assert_allclose(c[6:9], w.w_en / E0, rtol=1e-15)


def test_interval_costs_of_a_stationary_table3_episode_add_up_to_its_j():
    """Error at RMSE0 every step, CI and EN spread over the intervals: the costs sum to J = 3 sum(w)."""
    w = Weights(1.0, 0.5, 0.25)
    obj = Objective(SCALES, w)
    steps = 10
    n_int = SCALES.n_steps // steps
    share = np.random.default_rng(1).dirichlet(np.ones(n_int))          # uneven CI / EN per interval
    mse = np.radians(R0) ** 2                                              # stationary error
    costs = [obj.interval_cost(mse, s * C0, s * E0, steps) for s in share]
    assert sum(costs) == pytest.approx(obj.value(R0, C0, E0, False), rel=1e-12)
    increments = np.concatenate([mse * steps, share[0] * C0, share[0] * E0])
    assert obj.accumulator_weights(steps) @ increments == pytest.approx(costs[0], rel=1e-14)


def test_failure_penalty_follows_the_completed_table3_episodes_when_they_score_higher():
    assert failure_penalty(6.0) == FAIL_FACTOR * 6.0
    per = np.array([8.0, 12.0, np.nan, 1e9])
    failed = np.array([False, False, False, True])                         # nan and the failure left out
    assert failure_penalty(6.0, per, failed) == FAIL_FACTOR * 10.0
    assert failure_penalty(6.0, [1.0, 2.0], [False, False]) == FAIL_FACTOR * 6.0   # never below nominal
    assert failure_penalty(6.0, [5.0], [True]) == FAIL_FACTOR * 6.0                  # nothing completed


def test_for_config_penalty_on_a_disturbed_scenario_is_table3_j_over_the_penalty_seeds():
    from exo_gym.sim.config import SimConfig

    cfg = SimConfig(controller="smc", scenario="realistic", duration=0.5)
    w = Weights(1.0, 1.0, 0.5)
    obj = Objective.for_config(cfg, w)
    plain = Objective(obj.scales, w, j_fail=np.inf)                        # J unclipped
    js = [plain.value_of(cfg.run(None, seed=s, record=False).metrics) for s in PENALTY_SEEDS]
    assert obj.penalty == pytest.approx(FAIL_FACTOR * max(w.table3_value, float(np.mean(js))), rel=1e-12)
    assert Objective.for_config(SimConfig(controller="smc", duration=0.5), w).penalty == FAIL_FACTOR * 7.5
