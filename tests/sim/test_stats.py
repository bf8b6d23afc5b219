"""exo_gym.sim.stats: CVaR, summaries, the tuner's reduction, and the seed rules (pinned values)."""

from __future__ import annotations

import numpy as np
import pytest

from exo_gym.sim.stats import (
    EVAL_SEED_BASE,
    TEST_BLOCK,
    TEST_SEED_BASE,
    TRAIN_SEED_HIGH,
    aggregate,
    block_seeds,
    cvar,
    episode_seeds,
    scenario_seeds,
    summary,
)


def test_cvar_is_the_mean_of_the_upper_tail():
    x = np.arange(1.0, 11.0)
    assert cvar(x, 0.9) == 10.0
    assert cvar(x, 0.5) == 8.0                       # mean of 6..10
    assert cvar(x, 0.0) == pytest.approx(5.5)
    assert cvar(np.array([3.0, 1.0, 2.0]), 0.99) == 3.0   # at least one sample in the tail
    rows = np.array([[1.0, 5.0, 3.0, 4.0], [10.0, 0.0, 0.0, 2.0]])
    np.testing.assert_array_equal(cvar(rows, 0.5, axis=1), [4.5, 6.0])


def test_summary_has_mean_population_std_worst_and_cvar_in_order():
    x = np.array([[1.0, 10.0], [2.0, 20.0], [3.0, 30.0], [4.0, 40.0]])
    s = summary(x, worst=True)
    assert list(s) == ["mean", "std", "worst", "cvar90"]
    assert s["mean"] == [2.5, 25.0]
    np.testing.assert_allclose(s["std"], [np.sqrt(1.25), 10 * np.sqrt(1.25)], rtol=1e-15)
    assert s["worst"] == [4.0, 40.0] and s["cvar90"] == [4.0, 40.0]   # ceil(0.1 * 4) = 1 sample
    assert list(summary(x)) == ["mean", "std", "cvar90"]
    assert all(isinstance(v, float) for v in summary(np.array([1.0, 3.0])).values())
    assert summary(np.zeros((0, 3))) is None


def test_summary_reports_rounding_noise_of_identical_episodes_as_zero_only_when_asked():
    x = np.full((7, 3), 0.1)
    assert np.std(x, axis=0).max() > 0                      # the noise the option removes
    assert summary(x, std_rtol=1e-12)["std"] == [0.0, 0.0, 0.0]
    assert summary(x)["std"] == np.std(x, axis=0).tolist()
    spread = np.array([[1.0], [1.0 + 1e-9]])
    assert summary(spread, std_rtol=1e-12)["std"][0] > 0    # a real spread stays


def test_aggregate_reduces_one_axis_by_mean_or_cvar():
    x = np.arange(24.0).reshape(2, 4, 3)
    np.testing.assert_array_equal(aggregate(x, "mean", axis=1), x.mean(axis=1))
    np.testing.assert_array_equal(aggregate(x, "cvar", axis=1), x[:, 3])
    with pytest.raises(ValueError, match="aggregate must be one of"):
        aggregate(x, "median")


def test_episode_seeds_are_pinned_and_prefix_stable():
    # these seeds are written into robustness reports: they must never change
    assert episode_seeds(5, 3) == [16823399, 2940995229, 2290007392]
    assert episode_seeds(5, 3) == episode_seeds(5, 10)[:3] == episode_seeds((5,), 3)
    assert episode_seeds(6, 3) != episode_seeds(5, 3)
    derived = episode_seeds((0, 1, 2), 4)
    assert derived != episode_seeds((0, 2, 1), 4) and all(0 <= s < 2**32 for s in derived)


def test_scenario_seeds_are_pinned_disjoint_and_independent_of_the_held_count():
    tune, held = scenario_seeds(0, 4, 3)
    assert tune == [2024942972, 1722792819, 11774666, 679328861]
    assert held == [1421746521, 1454269175, 757617119]
    t2, h2 = scenario_seeds(0, 4, 50)
    assert t2 == tune and h2[:3] == held and not set(t2) & set(h2) and len(set(h2)) == 50
    given, h3 = scenario_seeds(0, 0, 5, tune=[held[0], 7])
    assert given == [held[0], 7] and held[0] not in h3


def test_block_seeds_keep_training_evaluation_and_test_seeds_apart():
    assert block_seeds(TEST_SEED_BASE, 7, 2, TEST_BLOCK) == [TEST_SEED_BASE + 7 * 2**20,
                                                              TEST_SEED_BASE + 7 * 2**20 + 1]
    assert TRAIN_SEED_HIGH <= EVAL_SEED_BASE < TEST_SEED_BASE
    a, b = block_seeds(0, 1, TEST_BLOCK, TEST_BLOCK), block_seeds(0, 2, 1, TEST_BLOCK)
    assert a[0] == TEST_BLOCK and a[-1] + 1 == b[0]          # a full block ends where the next begins
    with pytest.raises(ValueError, match="seed must be >= 0"):
        block_seeds(0, -1, 3, 10)
    with pytest.raises(ValueError, match=r"episodes must be in \[1, 10\]"):
        block_seeds(0, 0, 11, 10)
