"""exo_gym.sim.stats: CVaR, summaries, the streaming summary, the Clopper-Pearson interval, the tuner's
reduction, and the seed rules (pinned values)."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest

from exo_gym.sim.stats import (
    EVAL_SEED_BASE,
    TEST_BLOCK,
    TEST_SEED_BASE,
    TRAIN_SEED_HIGH,
    RunningSummary,
    aggregate,
    block_seeds,
    clopper_pearson,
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


# --- the streaming summary ------------------------------------------------------------------


def _stream(n: int, seed: int = 0, fail: float = 0.1):
    """Fake per-episode metrics: heavy-tailed values with ties, failures at control steps."""
    rng = np.random.default_rng(seed)
    x = rng.lognormal(size=(n, 12))
    x[rng.random(n) < 0.05, 2] = 1.5                      # ties in one column
    failed = rng.random(n) < fail
    reasons = np.where(rng.random(n) < 0.7, "tracking error bound exceeded", "numerical blow-up").tolist()
    fail_time = rng.integers(1, 500, size=n) * 0.002
    torque = rng.normal(size=(n, 3))
    return x, failed, reasons, fail_time, torque


def _feed(n, sizes, data, **kw):
    x, failed, reasons, fail_time, torque = data
    s = RunningSummary(12, n, worst_columns=3, **kw)
    i = 0
    for b in sizes:
        b = min(b, n - i)
        s.update(x[i:i + b], failed[i:i + b], reasons[i:i + b], fail_time[i:i + b], torque[i:i + b], start=i)
        i += b
    assert i == n
    return s


def _splits(n, rng):
    yield [n]                                   # one block
    yield [1] * n                               # episode by episode
    yield [7] * (n // 7 + 1)
    yield rng.integers(1, 400, size=n).tolist()  # ragged


def test_running_summary_equals_the_batch_summary_whatever_the_blocks():
    n = 3001
    data = _stream(n)
    x, failed, reasons, fail_time, torque = data
    ok = ~failed
    states = []
    for sizes in _splits(n, np.random.default_rng(1)):
        s = _feed(n, sizes, data)
        assert (s.count, s.completed, s.failed) == (n, int(ok.sum()), int(failed.sum()))
        for cols in (slice(0, 3), slice(3, 6), slice(9, 12)):
            ref = summary(x[ok][:, cols], worst=True)
            got = s.summary(cols)
            assert list(got) == list(ref)
            np.testing.assert_allclose(got["mean"], ref["mean"], rtol=1e-12, atol=0)
            np.testing.assert_allclose(got["std"], ref["std"], rtol=1e-12, atol=0)
            assert got["worst"] == ref["worst"]
            assert got["cvar90"] == ref["cvar90"]                        # cvar's floats, bit for bit
            assert got["cvar90"] == cvar(x[ok][:, cols], 0.9, axis=0).tolist()
        assert s.fail_time_median() == float(np.median(fail_time[failed]))
        assert s.worst_values().tolist() == torque.max(axis=0).tolist()
        assert s.fail_reasons == {r: sum(1 for q, f in zip(reasons, failed, strict=True) if f and q == r)
                                  for r in set(np.array(reasons)[failed].tolist())}
        states.append(s.state())
    for arrays, meta in states[1:]:                  # the same bytes, however the stream was cut
        assert meta == states[0][1]
        for k in ("mean", "m2", "worst", "worst_values", "sample", "fail_time_values", "fail_time_counts"):
            assert arrays[k].tobytes() == states[0][0][k].tobytes(), k
        assert np.sort(arrays["top"], axis=0).tobytes() == np.sort(states[0][0]["top"], axis=0).tobytes()


def test_median_failure_time_is_numpys_for_odd_and_even_counts():
    for n_fail in (1, 2, 5, 6, 40):
        t = np.array([0.004, 0.002, 0.01, 0.004, 0.006, 0.002] * 7)[:n_fail]
        s = RunningSummary(1, n_fail)
        s.update(np.zeros((n_fail, 1)), np.ones(n_fail, bool), ["x"] * n_fail, t)
        assert s.fail_time_median() == float(np.median(t))
        assert s.summary() is None and s.failed == n_fail
    assert RunningSummary(1, 3).fail_time_median() is None


def test_running_summary_state_round_trips_through_npz_and_json_without_pickle():
    n = 2000
    data = _stream(n, seed=3, fail=0.3)
    whole = _feed(n, [50] * 40, data, sample=300)
    s = RunningSummary(12, n, worst_columns=3, sample=300)

    def feed(summ, lo, hi):
        for i in range(lo, hi, 50):
            summ.update(*(d[i:i + 50] for d in data), start=i)

    feed(s, 0, 1000)
    arrays, meta = s.state()
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    back = np.load(io.BytesIO(buf.getvalue()), allow_pickle=False)
    r = RunningSummary.from_state({k: back[k] for k in back.files}, json.loads(json.dumps(meta)))
    feed(r, 1000, n)
    for cols in (slice(0, 3), slice(6, 9)):
        assert r.summary(cols) == whole.summary(cols)
    assert r.fail_reasons == whole.fail_reasons and r.fail_time_median() == whole.fail_time_median()
    for a, b in zip(r.sample(), whole.sample(), strict=True):
        assert a.tobytes() == b.tobytes()
    arrays["mean"] = arrays["mean"][:5]
    with pytest.raises(ValueError, match="mean has shape"):
        RunningSummary.from_state(arrays, meta)


def test_running_summary_refuses_blocks_out_of_order_or_beyond_its_size():
    s = RunningSummary(2, 5)
    s.update(np.ones((2, 2)), [False, False], start=0)
    with pytest.raises(ValueError, match="index order: expected episode 2, got 3"):
        s.update(np.ones((1, 2)), [False], start=3)
    with pytest.raises(ValueError, match="sized for 5 episodes"):
        s.update(np.ones((4, 2)), [False] * 4)
    with pytest.raises(ValueError, match="shape"):
        s.update(np.ones((2, 3)), [False, False])


def test_streaming_state_is_bounded_but_for_the_cvar_tail():
    sizes = {}
    for n in (20_000, 200_000):
        x, failed, reasons, fail_time, torque = _stream(n, seed=5)
        s = RunningSummary(12, n, worst_columns=3)
        most = 0
        for i in range(0, n, 1000):
            j = slice(i, i + 1000)
            s.update(x[j], failed[j], reasons[j], fail_time[j], torque[j], start=i)
            most = max(most, s.nbytes())
        assert most <= RunningSummary.bytes_needed(12, n) + 16 * 500   # + the failure-time counts
        arrays, meta = s.state()
        assert arrays["top"].shape == (s.capacity, 12) == (math.ceil(0.1 * n), 12)
        assert arrays["fail_time_values"].size <= 499           # one count per control step at most
        sizes[n] = {k: v.nbytes for k, v in arrays.items() if k not in ("top", "fail_time_values",
                                                                        "fail_time_counts")}
        assert len(json.dumps(meta)) < 1000
    assert sizes[20_000] == sizes[200_000]                    # 12 columns and the prefix sample, not N
    assert RunningSummary.bytes_needed(12, 1_000_000) < 25e6   # a million episodes: ~20 MB


# --- Clopper-Pearson ------------------------------------------------------------------------


def test_clopper_pearson_has_its_closed_forms_at_the_ends():
    for n in (1, 10, 1000, 1_000_000):
        low, high = clopper_pearson(0, n)
        assert low == 0.0 and high == pytest.approx(1 - 0.025 ** (1 / n), rel=1e-12)
        low, high = clopper_pearson(n, n)
        assert high == 1.0 and low == pytest.approx(0.025 ** (1 / n), rel=1e-12)
    assert clopper_pearson(0, 1_000_000)[1] == pytest.approx(3.6889e-6, rel=1e-4)   # "rule of 3.7"
    low, high = clopper_pearson(5, 10)                        # textbook: (0.1871, 0.8129)
    assert (round(low, 4), round(high, 4)) == (0.1871, 0.8129)
    low, high = clopper_pearson(1, 10, 0.9)
    assert low == pytest.approx(1 - 0.95 ** 0.1, rel=1e-12)   # Beta(1, n) quantile in closed form


def test_clopper_pearson_is_symmetric_and_covers_every_rate():
    n = 12
    ivs = [clopper_pearson(k, n) for k in range(n + 1)]
    for k, (low, high) in enumerate(ivs):
        mirror = ivs[n - k]
        assert low == pytest.approx(1 - mirror[1], abs=1e-14)
        assert high == pytest.approx(1 - mirror[0], abs=1e-14)
        assert low <= k / n <= high
    for p in np.linspace(0.001, 0.999, 199):                  # exact binomial coverage >= 95 %
        cover = sum(math.comb(n, k) * p**k * (1 - p) ** (n - k)
                    for k, (low, high) in enumerate(ivs) if low <= p <= high)
        assert cover >= 0.95 - 1e-12, p


@pytest.mark.parametrize("args", [(-1, 5), (6, 5), (0, 0), (1, 5, 1.0), (1, 5, 0.0)])
def test_clopper_pearson_refuses_impossible_counts(args):
    with pytest.raises(ValueError):
        clopper_pearson(*args)
