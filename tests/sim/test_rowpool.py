"""The batch kernel's threads (exo_gym.sim.rowpool): every row runs once whatever the plan, the
plan follows the measured costs, and errors, interrupts, other threads and forks leave the pool
usable.  The row loops here are Python callables that count what they ran (the compiled loops'
bits are tested in tests/sim/test_kernel.py)."""

from __future__ import annotations

import multiprocessing as mp
import threading

import numba
import numpy as np
import pytest

from exo_gym import fields as fl
from exo_gym.sim.rowpool import _BULK_WAKES, _PROBE_EVERY, _SHARED_GAIN, RowPool, _Costs, row_work

pytestmark = pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two numba threads")


@pytest.fixture
def two_threads():
    before = numba.get_num_threads()
    numba.set_num_threads(2)
    yield
    numba.set_num_threads(before)


def _states(n: int, k: float = 0.0) -> np.ndarray:
    st = np.zeros((n, fl.NSTATE))
    st[:, fl.S_K] = k
    return st


def _counting_loop(threads_seen: set | None = None):
    def loop(b0, b1, states, stop, counts):
        if threads_seen is not None:
            threads_seen.add(threading.get_ident())
        counts[b0:b1] += 1
    return loop


def test_row_work_counts_steps_to_go_and_nothing_for_failed_rows():
    st = _states(4, 3.0)
    st[1, fl.S_K] = 9.0
    st[2, fl.S_FAIL] = 1.0
    assert row_work(st, 5).tolist() == [2.0, 0.0, 0.0, 2.0]
    assert row_work(st, np.array([4, 12, 12, 3])).tolist() == [1.0, 3.0, 0.0, 0.0]


@pytest.mark.parametrize("plan", [0.5, 0.0, 0.01, 0.99, 1 / 3, "alone", "bulk"])
@pytest.mark.parametrize("n", [2, 3, 17])
def test_every_row_runs_exactly_once_whatever_the_plan(plan, n, two_threads, monkeypatch):
    pool = RowPool()
    monkeypatch.setattr(pool, "_plan", lambda *a: plan)
    counts = np.zeros(n, dtype=np.int64)
    bulk_calls = []

    def bulk(states, stop, c):
        bulk_calls.append(1)
        c += 1

    seen: set = set()
    pool.run(_counting_loop(seen), _states(n), 10, counts, bulk=bulk)
    assert counts.tolist() == [1] * n
    assert bool(bulk_calls) == (plan == "bulk")
    if isinstance(plan, float) and plan < 0.99:
        assert len(seen) == 2 and pool.calls_split == 1     # the calling thread and a helper


def test_rows_with_no_work_or_one_thread_run_on_the_calling_thread(two_threads):
    pool = RowPool()
    seen: set = set()
    counts = np.zeros(5, dtype=np.int64)
    pool.run(_counting_loop(seen), _states(5, 10.0), 10, counts)     # every row at its stop
    numba.set_num_threads(1)
    pool.run(_counting_loop(seen), _states(5), 10, counts)
    assert counts.tolist() == [2] * 5 and seen == {threading.get_ident()}
    assert pool.calls_split == 0


def _with_costs(main: float, helper: float, wake: float, shared: float | None = None,
                alone: float | None = None) -> tuple:
    pool, costs = RowPool(), _Costs()
    for _ in range(8):
        costs.main.add(main)
        costs.helper.add(helper)
        pool._wakes.add(wake)
        for ring, x in ((costs.shared, shared), (costs.alone, alone)):
            if x is not None:
                ring.add(x)
    return pool, costs


def test_the_split_follows_the_measured_costs():
    # 1 us a step, 100 us to wake a helper; sharing measured faster than running alone
    pool, costs = _with_costs(1e-6, 1e-6, 1e-4, shared=0.6e-6, alone=1e-6)
    bulk = object()
    assert RowPool()._plan(None, 1000.0, 2, bulk) == 0.5          # nothing measured: equal shares
    assert pool._plan(costs, 2 * _BULK_WAKES * 100 + 1.0, 2, bulk) == "bulk"
    assert pool._plan(costs, 2 * _BULK_WAKES * 100 + 1.0, 2, None) != "bulk"
    assert pool._plan(costs, 50.0, 2, bulk) == "alone"           # work < wake-up: alone
    share = pool._plan(costs, 1000.0, 2, bulk)
    # the helper (woken after 100 us) and the calling thread end together: 1000 s = 100 + 1000 (1 - s)
    assert share == pytest.approx(0.55)
    slow_helper = _with_costs(1e-6, 2e-6, 1e-4, shared=0.6e-6, alone=1e-6)
    assert slow_helper[0]._plan(slow_helper[1], 1000.0, 2, None) > share
    assert pool._plan(costs, 1000.0, 3, None) < share            # two helpers take more


def test_the_faster_way_runs_and_the_other_is_measured_now_and_then():
    # sharing measured slower than running alone (a busy machine, slow wake-ups)
    pool, costs = _with_costs(1e-6, 1e-6, 1e-4, shared=1.1e-6, alone=1e-6)
    plans = [pool._plan(costs, 1000.0, 2, None) for _ in range(3 * _PROBE_EVERY)]
    assert sum(p != "alone" for p in plans) == 3
    assert all(p == pytest.approx(0.55) for p in plans if p != "alone")
    fast = _with_costs(1e-6, 1e-6, 1e-4, shared=0.6e-6, alone=1e-6)
    plans = [fast[0]._plan(fast[1], 1000.0, 2, None) for _ in range(3 * _PROBE_EVERY)]
    assert plans.count("alone") == 3
    # a way with too few measurements runs next
    unmeasured = _with_costs(1e-6, 1e-6, 1e-4, shared=0.6e-6)
    assert unmeasured[0]._plan(unmeasured[1], 1000.0, 2, None) == "alone"
    unshared = _with_costs(1e-6, 1e-6, 1e-4, alone=1e-6)
    assert unshared[0]._plan(unshared[1], 1000.0, 2, None) == pytest.approx(0.55)
    # a gain within the measurements' swing is not one
    close = _with_costs(1e-6, 1e-6, 1e-4, shared=(1 - _SHARED_GAIN) * 1.01e-6, alone=1e-6)
    assert close[0]._plan(close[1], 1000.0, 2, None) == "alone"


def test_the_pool_learns_costs_from_its_calls(two_threads):
    pool = RowPool()
    loop = _counting_loop()
    counts = np.zeros(8, dtype=np.int64)
    for _ in range(5):
        pool.run(loop, _states(8), 10, counts)
    assert counts.tolist() == [5] * 8
    costs = pool._costs[loop]
    assert pool.wake_s is not None and pool.wake_s > 0.0
    assert costs.main.value > 0.0 and costs.shared.value > 0.0
    assert pool.calls_split + pool.calls_alone == 5 and pool.calls_split >= 1


@pytest.mark.parametrize("where", ["helper", "calling thread"])
def test_an_error_in_a_block_reaches_the_caller_and_the_pool_still_works(where, two_threads,
                                                                         monkeypatch):
    pool = RowPool()
    monkeypatch.setattr(pool, "_plan", lambda *a: 0.5)

    def failing(b0, b1, states, stop, counts):
        if (b0 > 0) == (where == "helper"):
            raise ZeroDivisionError(where)
        counts[b0:b1] += 1

    counts = np.zeros(4, dtype=np.int64)
    with pytest.raises(ZeroDivisionError, match=where):
        pool.run(failing, _states(4), 10, counts)
    counts[:] = 0
    pool.run(_counting_loop(), _states(4), 10, counts)
    assert counts.tolist() == [1] * 4


def test_threads_calling_at_once_each_get_their_rows_run(two_threads):
    pool = RowPool()
    loop = _counting_loop()
    outs = [np.zeros(16, dtype=np.int64) for _ in range(3)]

    def work(c):
        for _ in range(200):
            pool.run(loop, _states(16), 10, c)

    ts = [threading.Thread(target=work, args=(c,)) for c in outs]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert all(c.tolist() == [200] * 16 for c in outs)


def _child(q) -> None:
    from exo_gym.sim.rowpool import POOL

    numba.set_num_threads(2)
    counts = np.zeros(6, dtype=np.int64)
    for _ in range(3):
        POOL.run(_counting_loop(), _states(6), 10, counts)
    q.put((counts.tolist(), POOL.calls_split + POOL.calls_alone))


@pytest.mark.skipif("fork" not in mp.get_all_start_methods(), reason="no fork here")
def test_a_forked_child_gets_a_fresh_pool(two_threads):
    from exo_gym.sim.rowpool import POOL

    counts = np.zeros(6, dtype=np.int64)
    POOL.run(_counting_loop(), _states(6), 10, counts)      # the parent's helpers exist now
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_child, args=(q,))
    p.start()
    got = q.get(timeout=60)
    p.join(timeout=60)
    assert got == ([3] * 6, 3)


def test_an_interrupt_while_waiting_leaves_no_stale_helper(two_threads, monkeypatch):
    from exo_gym.sim import rowpool

    pool = RowPool()
    monkeypatch.setattr(pool, "_plan", lambda *a: 0.5)
    real_wait = rowpool._Helper.wait
    calls = []

    def wait_once_interrupted(self):
        calls.append(1)
        if len(calls) == 1:
            raise KeyboardInterrupt
        real_wait(self)

    monkeypatch.setattr(rowpool._Helper, "wait", wait_once_interrupted)
    with pytest.raises(KeyboardInterrupt):
        pool.run(_counting_loop(), _states(4), 10, np.zeros(4, dtype=np.int64))
    assert pool._helpers == []              # the interrupted call's helper is not reused
    for _ in range(3):
        counts = np.zeros(4, dtype=np.int64)
        pool.run(_counting_loop(), _states(4), 10, counts)
        assert counts.tolist() == [1] * 4
