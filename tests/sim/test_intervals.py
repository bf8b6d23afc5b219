"""Interval estimates over training seeds (exo_gym.sim.stats): rliable's definitions.

The IQM and the probability of improvement are compared with ``rliable.metrics`` itself; the
stratified bootstrap (``rliable.library``, which needs ``arch``) by its defining properties:
coverage of the percentile interval, the strata (tasks) never resampled, and its seed."""

from __future__ import annotations

import numpy as np
import pytest

from exo_gym.sim.stats import interval_estimate, intervals_overlap, iqm, probability_of_improvement

rly_metrics = pytest.importorskip("rliable.metrics", reason="rliable is in the dev extra")


@pytest.mark.parametrize("shape", [(5, 1), (5, 100), (3, 7), (10, 10), (1, 4)])
def test_iqm_is_rliables(shape):
    rng = np.random.default_rng(sum(shape))
    x = rng.lognormal(size=shape)
    assert iqm(x) == rly_metrics.aggregate_iqm(x)
    batch = np.stack([x, 2 * x])                       # leading axes are kept
    np.testing.assert_array_equal(iqm(batch), [iqm(x), iqm(2 * x)])


@pytest.mark.parametrize("runs_x,runs_y,tasks", [(5, 5, 100), (3, 8, 4), (5, 5, 1)])
def test_probability_of_improvement_is_rliables(runs_x, runs_y, tasks):
    rng = np.random.default_rng(runs_x * 100 + tasks)
    x = rng.normal(size=(runs_x, tasks)).round(1)       # rounded: ties occur and count one half
    y = rng.normal(0.3, size=(runs_y, tasks)).round(1)
    assert probability_of_improvement(x, y, better="higher") == pytest.approx(
        rly_metrics.probability_of_improvement(x, y), abs=1e-15)
    # lower is better (J, RMSE, CI): rliable's P(-X > -Y)
    assert probability_of_improvement(x, y, better="lower") == pytest.approx(
        rly_metrics.probability_of_improvement(-x, -y), abs=1e-15)
    assert probability_of_improvement(x, x, better="lower") == 0.5
    assert probability_of_improvement(x - 100, y, better="lower") == 1.0
    with pytest.raises(ValueError, match="better"):
        probability_of_improvement(x, y, better="smaller")


def test_the_percentile_interval_covers_the_mean_at_its_level():
    """The interval of the mean of 30 runs covers the true mean in about 95 % of 400 experiments
    (a bootstrap that did not resample would cover almost never; one that resampled too widely,
    nearly always)."""
    rng = np.random.default_rng(7)
    covered = 0
    for k in range(400):
        x = rng.normal(1.0, 1.0, size=(30, 1))
        _, lo, hi = interval_estimate(lambda s: s.mean(axis=(-2, -1)), x, reps=2000, seed=k)
        covered += lo <= 1.0 <= hi
    assert 0.90 <= covered / 400 <= 0.98, covered / 400


def test_the_strata_are_the_tasks():
    """Runs are resampled within each task, tasks never: tasks that differ by orders of magnitude
    but whose runs agree give an interval of zero width (pooling the cells would not)."""
    x = np.tile(np.array([1.0, 10.0, 100.0, 1000.0]), (5, 1))     # 5 runs that agree on every task
    point, lo, hi = interval_estimate(iqm, x, reps=500)
    assert lo == point == hi
    y = x.copy()
    y[0] *= 2                                                        # one run differs
    _, lo, hi = interval_estimate(iqm, y, reps=500)
    assert lo < hi


def test_same_seed_same_interval_and_two_matrices():
    rng = np.random.default_rng(3)
    x, y = rng.normal(size=(5, 20)), rng.normal(0.5, size=(5, 20))
    def poi(a, b):
        return probability_of_improvement(a, b, better="lower")
    a = interval_estimate(poi, x, y, reps=3000, seed=11)
    assert a == interval_estimate(poi, x, y, reps=3000, seed=11)
    assert a != interval_estimate(poi, x, y, reps=3000, seed=12)
    assert a[1] <= a[0] <= a[2] and 0 <= a[1] and a[2] <= 1
    assert a[0] == poi(x, y)


def test_overlap_is_the_tie_rule():
    assert intervals_overlap((1, 0, 2), (3, 1.5, 4))
    assert not intervals_overlap((1, 0, 2), (3, 2.5, 4))


@pytest.mark.parametrize("scores,kw,match", [
    ([[1.0, np.nan]], {}, "finite"),
    (np.zeros((0, 3)), {}, "at least one"),
    ([[1.0]], {"reps": 0}, "reps"),
    ([[1.0]], {"confidence": 1.0}, "confidence"),
])
def test_bad_scores_are_refused(scores, kw, match):
    with pytest.raises(ValueError, match=match):
        interval_estimate(iqm, scores, **kw)
    with pytest.raises(ValueError, match="same tasks"):
        interval_estimate(lambda a, b: a.mean() - b.mean(), np.ones((2, 3)), np.ones((2, 4)))
