"""The batch kernel's threads: the calling thread and ``numba.get_num_threads() - 1`` helper
threads, each running the kernel's compiled row loop on its own block of rows.

Why not numba's ``prange``: its pool hands every call to worker threads and puts the calling
thread to sleep until they finish, three thread wake-ups per call.  On a small VM a wake-up
costs 50-300 us (a sleeping thread's vCPU halts), and a vector env's step is a call of well under
a millisecond, so with numba's pool a 64-env step ran slower on two threads than on one.  Here
the calling thread works on its own block while the helpers wake, and that block is sized from
measured costs so that the helpers finish first: one wake-up per helper, overlapped with work.
When the helpers' wake-up would cost more than their share saves, or sharing measured no faster
than running alone (timed from call to call, so that the caller's own work in between counts:
it slows down after a shared call, whose rows sit in the other core's cache), the call runs on
the calling thread alone.  Long calls are shared the same way: the kernel has no ``prange``
loop (one compiled row loop per controller keeps a first compile to seconds), so it passes no
``bulk=``; a caller that has a ``prange`` loop may pass one for long calls.

Every row runs the same compiled segment whatever the split, so the bits never depend on it
(or on the thread count); only the time does.  The loops are ``njit(nogil=True)`` functions
``loop(b0, b1, states, stop, *rest)`` that advance rows ``b0 <= b < b1``.
"""

from __future__ import annotations

import os
import threading
import time

import numba
import numpy as np

from exo_gym.fields import S_FAIL, S_K

__all__ = ["RowPool", "POOL", "row_work"]

#: Calls between two runs of the way (shared or alone) that measured slower: what it costs may
#: have changed (another process's load came and went).
_PROBE_EVERY = 32
#: Sharing must measure this much faster than running alone to be chosen: measurements on a
#: small VM swing by about as much, and a shared call that does not pay costs the other core.
_SHARED_GAIN = 0.10
#: The wake-up the split plans for is this quantile of the latest ``_WAKES`` ones: a helper that
#: ends after the calling thread costs it a sleep and a wake-up of its own, one that ends early
#: only some idle time, so the plan takes a slow wake-up rather than a typical one.
_WAKE_QUANTILE = 75
_WAKES = 32
#: A call whose threads' shares each take this many wake-ups or more goes to the kernel's
#: ``prange`` loop when it has one: numba compiles that loop's body with its arrays marked as not
#: aliasing one another, which runs a full batch of episodes 5-10 % faster per row (measured
#: here), more than numba's pool's three wake-ups then cost (6 % of the call at most).
_BULK_WAKES = 50


def row_work(states: np.ndarray, stop) -> np.ndarray:
    """Control steps each row of ``states`` has to go to ``stop`` (a step, or one per row);
    0 for a row that failed (the segment returns at once)."""
    w = np.subtract(stop, states[:, S_K])
    np.maximum(w, 0.0, out=w)
    w[states[:, S_FAIL] != 0.0] = 0.0
    return w


class _Helper:
    """One helper thread: waits for a job, runs it, says it is done."""

    def __init__(self, index: int) -> None:
        self._go = threading.Semaphore(0)
        self._done = threading.Semaphore(0)
        self._job: tuple | None = None
        self.started = self.ended = 0.0
        self.error: BaseException | None = None
        threading.Thread(target=self._serve, name=f"exo-gym-rows-{index}", daemon=True).start()

    def _serve(self) -> None:
        while True:
            self._go.acquire()
            self.started = time.perf_counter()
            loop, args = self._job
            try:
                loop(*args)
            except BaseException as exc:    # handed to the calling thread, which raises it
                self.error = exc
            self.ended = time.perf_counter()
            self._job = None
            self._done.release()

    def submit(self, loop, args: tuple) -> None:
        self.error = None
        self._job = (loop, args)
        self._go.release()

    def wait(self) -> None:
        self._done.acquire()


class _Recent:
    """A quantile of the latest ``size`` measurements (robust to the odd descheduled call)."""

    def __init__(self, quantile: int = 50, size: int = _WAKES) -> None:
        self._q, self._size = quantile, size
        self._xs: list[float] = []
        self.value: float | None = None

    def add(self, x: float) -> None:
        xs = self._xs
        xs.append(x)
        del xs[:-self._size]
        self.value = sorted(xs)[(len(xs) - 1) * self._q // 100]

    def __len__(self) -> int:
        return len(self._xs)


class _Costs:
    """Seconds per control step of one row loop: on the calling thread and on a helper (within
    shared calls: what the split plans with), and of whole calls shared and run alone (what the
    choice between the two compares)."""

    def __init__(self) -> None:
        self.main, self.helper = _Recent(), _Recent()
        self.shared, self.alone = _Recent(), _Recent()


class RowPool:
    """Runs a row loop over a batch on the calling thread and helper threads (see the module).

    Attributes ``calls_alone`` and ``calls_split`` count the calls that ran on the calling
    thread alone and those that were shared (``calls_bulk`` of them by the ``prange`` loop);
    :attr:`wake_s` is the wake-up (seconds from handing a helper its block to its start) the
    split plans for, ``None`` before the first shared call.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._helpers: list[_Helper] = []
        self._wakes = _Recent(_WAKE_QUANTILE)
        self._costs: dict = {}           # row loop -> _Costs
        self._pending: tuple | None = None  # the latest call's timing, completed by the next call
        self._since_probe = 0
        self.calls_alone = 0
        self.calls_split = 0
        self.calls_bulk = 0

    @property
    def wake_s(self) -> float | None:
        return self._wakes.value

    def reset(self) -> None:
        """Forget the helpers and the estimates (after a fork: the helpers did not come along)."""
        self.__init__()

    def run(self, loop, states: np.ndarray, stop, *rest, bulk=None) -> None:
        """``loop(b0, b1, states, stop, *rest)`` over all rows of ``states``, in blocks, or
        ``bulk(states, stop, *rest)`` (a ``prange`` loop over the rows) for a long call."""
        n = states.shape[0]
        threads = min(numba.get_num_threads(), n)
        # a second thread calling in while the pool is busy runs its batch alone
        if threads < 2 or not self._lock.acquire(blocking=False):
            loop(0, n, states, stop, *rest)
            return
        try:
            self._run(loop, threads, states, stop, rest, bulk)
        finally:
            self._lock.release()

    def _plan(self, costs: _Costs | None, total: float, threads: int, bulk) -> str | float:
        """``"bulk"``, ``"alone"`` or the calling thread's share of a shared call."""
        wake = self._wakes.value
        if costs is None or wake is None or costs.main.value is None:
            return 1.0 / threads            # no estimates yet: equal shares, which measure them
        main, helper = costs.main.value, costs.helper.value
        if bulk is not None and main * total / threads >= _BULK_WAKES * wake:
            return "bulk"
        per_helper = helper * total / (threads - 1)
        # the helpers, woken first, end before the calling thread, even after a slow wake-up
        share = (wake + per_helper) / (main * total + per_helper)
        if share >= 1.0:
            return "alone"
        # the model can be wrong (a busy or a throttled machine): whichever of sharing and running
        # alone measured faster runs, and the other one runs now and then to measure it again
        if len(costs.alone) < 3:
            return "alone"
        if len(costs.shared) < 3:
            return share
        self._since_probe += 1
        shared_wins = costs.shared.value < (1.0 - _SHARED_GAIN) * costs.alone.value
        if self._since_probe >= _PROBE_EVERY:
            self._since_probe = 0
            shared_wins = not shared_wins
        return share if shared_wins else "alone"

    def _settle(self, loop, now: float) -> None:
        """Book the latest call's time per step with its way (shared or alone).

        When this call follows it closely on the same loop (a vector env's next step), the time
        booked runs from its start to this call's start: the caller's work in between is slower
        after a shared call (the rows the helpers wrote are in the other core's cache), and that
        belongs to the choice too.  Otherwise it is the call alone.
        """
        if self._pending is None:
            return
        last, ring, t0, t1, total = self._pending
        self._pending = None
        close = last is loop and now - t1 <= 2.0 * (t1 - t0)
        ring.add(((now if close else t1) - t0) / total)

    def _run(self, loop, threads: int, states, stop, rest: tuple, bulk) -> None:
        n = states.shape[0]
        t_start = time.perf_counter()
        self._settle(loop, t_start)
        cum = np.cumsum(row_work(states, stop))
        total = float(cum[-1])
        if total <= 0.0:
            loop(0, n, states, stop, *rest)
            return
        costs = self._costs.get(loop)
        plan = self._plan(costs, total, threads, bulk)
        if plan == "bulk":
            bulk(states, stop, *rest)
            self.calls_bulk += 1
            return
        if costs is None:
            costs = self._costs[loop] = _Costs()
        if plan == "alone":
            loop(0, n, states, stop, *rest)
            self._pending = (loop, costs.alone, t_start, time.perf_counter(), total)
            self.calls_alone += 1
            return
        # block edges: the calling thread's rows first, then equal parts of the rest of the work
        targets = total * (plan + (1.0 - plan) * np.arange(threads - 1) / (threads - 1))
        edges = np.minimum(np.searchsorted(cum, targets, side="left") + 1, n).tolist() + [n]
        mine = edges[0]
        blocks = [(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]
        if not blocks:
            loop(0, n, states, stop, *rest)
            self._pending = (loop, costs.alone, t_start, time.perf_counter(), total)
            self.calls_alone += 1
            return
        started = len(self._helpers) < len(blocks)      # a new thread's start is no wake-up
        while len(self._helpers) < len(blocks):
            self._helpers.append(_Helper(len(self._helpers) + 1))
        used = self._helpers[:len(blocks)]
        t0 = time.perf_counter()
        for h, (a, b) in zip(used, blocks, strict=True):
            h.submit(loop, (a, b, states, stop, *rest))
        waited = 0
        try:
            loop(0, mine, states, stop, *rest)
        finally:
            # even after an error in its own block the caller waits for the helpers: they write
            # into its arrays
            t_mine = time.perf_counter()
            try:
                for h in used:
                    h.wait()
                    waited += 1
            finally:
                if waited < len(used):
                    # interrupted while waiting (Ctrl-C): leave the helpers to finish and start
                    # afresh, so that no stale "done" reaches a later call
                    self._helpers = []
        for h in used:
            if h.error is not None:
                raise h.error
        t_end = time.perf_counter()
        self.calls_split += 1
        self._pending = (loop, costs.shared, t_start, t_end, total)
        if mine:
            costs.main.add((t_mine - t0) / float(cum[mine - 1]))
        if not started:
            self._wakes.add(max(h.started for h in used) - t0)
        for h, (a, b) in zip(used, blocks, strict=True):
            done = float(cum[b - 1] - (cum[a - 1] if a else 0.0))
            if done > 0.0:
                costs.helper.add((h.ended - h.started) / done)


#: The process's pool, shared by every kernel module.
POOL = RowPool()

if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=POOL.reset)
