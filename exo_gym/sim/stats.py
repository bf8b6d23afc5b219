"""Statistics over episodes and the seeds episodes are drawn with: the one home of both.

Summaries
    :func:`cvar` (mean of the worst tail), :func:`summary` (mean, population std,
    optionally the worst value, and CVaR per column) and :func:`aggregate` (mean or CVaR
    over one axis, the tuner's reduction over its seeds).  Larger is worse for every
    quantity the project summarises (RMSE, CI, EN, J), so the tail is the upper one.

Streaming
    :class:`RunningSummary` is :func:`summary` for a stream of episodes too long to keep
    (``exo-gym robustness --episodes 1000000``): it consumes blocks of per-episode values in
    index order and keeps per column the count, Welford's running mean and M2, the worst value
    and the largest ``ceil((1 - CVAR_ALPHA) N)`` values (so its CVaR is :func:`cvar`'s, bit for
    bit), the failures per reason, the failure times as exact counts and a prefix sample.  Its
    state is a dict of arrays and a JSON-able dict (checkpoints without pickle).
    :func:`clopper_pearson` is the exact binomial interval of a failure rate.

Intervals over training seeds
    :func:`iqm`, :func:`probability_of_improvement` and :func:`interval_estimate` (a percentile
    interval from a stratified bootstrap) are rliable's definitions (Agarwal et al., NeurIPS
    2021), for claims about a learning method that rest on several training seeds;
    :func:`intervals_overlap` is the tie rule.

Seeds
    A scenario seed fixes an episode's draws (:meth:`exo_gym.sim.config.SimConfig.run`).
    Every list of seeds comes from here:

    * :func:`episode_seeds` -- ``SeedSequence(entropy).generate_state(n)`` (uint32): the
      robustness study's episodes and any seed derived from a tuple of integers (the
      Pareto sweep's per-point solver seeds).  Prefix-stable in ``n``.
    * :func:`scenario_seeds` -- the tuner's disjoint tuning and held-out sets.
    * :func:`block_seeds` -- consecutive seeds in a numbered block of a range, the
      layout that keeps the RL agents' three pools disjoint: training
      (``[0, TRAIN_SEED_HIGH)``), selection (the evaluation callback's block from
      :data:`EVAL_SEED_BASE`, of :data:`CALLBACK_BLOCK` seeds, and the sweep's top-k ranking,
      blocks of :data:`SELECT_BLOCK` from :data:`SELECT_SEED_BASE`) and test (blocks of
      :data:`TEST_BLOCK` from :data:`TEST_SEED_BASE`: what ``exo-gym evaluate`` and the sweep's
      final report use, on which nothing is chosen).  The ranges are consecutive and do not
      overlap: ``[0, 2**31)``, ``[2**31, 2**31 + 2**30)``, ``[2**31 + 2**30, 2**32)``,
      ``[2**32, 2**63)``.

    The three rules predate this module and their seeds appear in saved results
    (robustness reports, tuning results, evaluation reports), so each keeps its own
    numbers; what they share is this one place and the SeedSequence underneath the
    first two.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numba import njit

__all__ = ["CVAR_ALPHA", "AGGREGATES", "cvar", "summary", "aggregate", "RunningSummary", "clopper_pearson",
           "PREFIX_SAMPLE", "episode_seeds",
           "scenario_seeds", "block_seeds", "TRAIN_SEED_HIGH", "EVAL_SEED_BASE", "CALLBACK_BLOCK",
           "SELECT_SEED_BASE", "SELECT_BLOCK", "TEST_SEED_BASE", "TEST_BLOCK", "iqm",
           "probability_of_improvement", "interval_estimate", "intervals_overlap",
           "BOOTSTRAP_REPS"]

#: Level of every CVaR the project reports (the mean of the worst 10 %); ``summary`` calls it "cvar90".
CVAR_ALPHA = 0.9
#: Reductions :func:`aggregate` knows.
AGGREGATES = ("mean", "cvar")

#: Training scenario seeds are drawn in ``[0, TRAIN_SEED_HIGH)``.
TRAIN_SEED_HIGH = 2**31
#: The evaluation callback during training uses ``EVAL_SEED_BASE + k``, ``k < CALLBACK_BLOCK``
#: (selection pool: ``best/`` and the sweep's scheduler are chosen on it).
EVAL_SEED_BASE = 2**31
CALLBACK_BLOCK = 2**30
#: The sweep's top-k ranking (selection pool): block ``s`` of ``SELECT_BLOCK`` seeds from
#: ``SELECT_SEED_BASE`` for ``evaluation.seed: s``; the 1024 blocks end where the test pool starts.
SELECT_SEED_BASE = EVAL_SEED_BASE + CALLBACK_BLOCK
SELECT_BLOCK = 2**20
#: Held-out test seeds (test pool): block ``s`` of ``TEST_BLOCK`` seeds from ``TEST_SEED_BASE`` for
#: ``--seed s``.
TEST_SEED_BASE = 2**32
TEST_BLOCK = 2**20
_SEED_HIGH = 2**31 - 1      # scenario_seeds draws in [0, 2**31 - 1)


# --- summaries ----------------------------------------------------------------------


def cvar(x, alpha: float = CVAR_ALPHA, axis: int = 0) -> np.ndarray:
    """Conditional value at risk: the mean of the worst (largest) ``1 - alpha`` share.

    Parameters
    ----------
    x : array_like
        Samples along ``axis``.
    alpha : float
        Level in ``[0, 1)``; the tail holds ``max(1, ceil((1 - alpha) n))`` samples.
    axis : int
        Sample axis.

    Returns
    -------
    numpy.ndarray
        ``x`` reduced over ``axis``.
    """
    x = np.sort(np.asarray(x, dtype=float), axis=axis)
    n = x.shape[axis]
    k = max(1, int(np.ceil((1 - alpha) * n)))
    return np.take(x, np.arange(n - k, n), axis=axis).mean(axis=axis)


def summary(x, *, worst: bool = False, std_rtol: float = 0.0) -> dict | None:
    """Mean, population std, the worst value (optional) and CVaR 90 % over axis 0.

    Parameters
    ----------
    x : array_like, shape (n, ...)
        One row per episode.
    worst : bool
        Add ``"worst"``, the largest value (larger is worse for every summarised metric).
    std_rtol : float
        A std at or below ``std_rtol * |mean|`` is reported as 0: identical episodes
        leave rounding noise in ``np.std``, not a spread.  0 reports ``np.std`` as is.

    Returns
    -------
    dict or None
        ``{"mean", "std"[, "worst"], "cvar90"}`` as lists (floats for 1-D ``x``), in that
        order; None when ``x`` has no rows.
    """
    x = np.asarray(x, dtype=float)
    if x.shape[0] == 0:
        return None
    mean = np.mean(x, axis=0)
    std = np.std(x, axis=0)
    if std_rtol > 0:
        std = np.where(std <= std_rtol * np.abs(mean), 0.0, std)
    out = {"mean": mean.tolist(), "std": std.tolist()}
    if worst:
        out["worst"] = np.max(x, axis=0).tolist()
    out["cvar90"] = cvar(x, CVAR_ALPHA, axis=0).tolist()
    return out


def aggregate(x, how: str, axis: int = 0) -> np.ndarray:
    """Reduce ``x`` over ``axis`` by its mean or its CVaR at :data:`CVAR_ALPHA`.

    Parameters
    ----------
    x : array_like
    how : {"mean", "cvar"}
    axis : int

    Returns
    -------
    numpy.ndarray
    """
    if how == "mean":
        return np.asarray(x).mean(axis=axis)
    if how == "cvar":
        return cvar(x, CVAR_ALPHA, axis=axis)
    raise ValueError(f"aggregate must be one of {list(AGGREGATES)}, got {how!r}")


# --- streaming -----------------------------------------------------------------------

#: Episodes whose values :class:`RunningSummary` keeps in full (the first ones), for box plots.
PREFIX_SAMPLE = 10_000
_POOL_SLACK = 4096     # rows the tail pool may grow past twice its capacity before it is cut back


@njit(cache=True, fastmath=False)
def _welford_update(x, ok, n, mean, m2):   # pragma: no cover  (compiled; tested through RunningSummary)
    """Welford's update of ``(n, mean, m2)`` by the rows ``i`` of ``x`` with ``ok[i]``, one row
    after another: the result depends only on the sequence of rows, not on how it was cut."""
    for i in range(x.shape[0]):
        if ok[i]:
            n += 1
            for j in range(x.shape[1]):
                d = x[i, j] - mean[j]
                mean[j] += d / n
                m2[j] += d * (x[i, j] - mean[j])
    return n


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper-Pearson) interval of a binomial proportion: ``k`` events in ``n`` trials.

    ``low`` is the ``(1 - confidence) / 2`` quantile of Beta(k, n - k + 1) (0 for ``k = 0``),
    ``high`` the ``(1 + confidence) / 2`` quantile of Beta(k + 1, n - k) (1 for ``k = n``): the
    interval covers the true rate with probability at least ``confidence`` for every rate.

    Parameters
    ----------
    k, n : int
        Events (failed episodes) and trials (episodes), ``0 <= k <= n``, ``n >= 1``.
    confidence : float
        In ``(0, 1)``.

    Returns
    -------
    low, high : float
    """
    from scipy.stats import beta

    k, n = int(k), int(n)
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"clopper_pearson needs 0 <= k <= n and n >= 1, got k={k}, n={n}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    a = 1.0 - confidence
    low = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    high = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return low, high


def _tail_size(n: int, alpha: float) -> int:
    """Samples in the CVaR tail of ``n`` (the rule of :func:`cvar`)."""
    return max(1, int(np.ceil((1 - alpha) * n)))


class RunningSummary:
    """:func:`summary` of a stream of episodes, block by block in index order, in bounded memory.

    Every episode brings a row of ``columns`` values (its metrics), a failed flag and, if it
    failed, a reason and a time.  Statistics are over the completed episodes, as in the
    robustness report: per column the count, mean and M2 by Welford's sequential update (episode
    by episode, so the numbers do not depend on how the stream was cut into blocks), the worst
    (largest) value and the largest ``ceil((1 - alpha) total)`` values, from which :meth:`summary`
    takes the CVaR exactly as :func:`cvar` does (the same floats).  Over every episode it keeps
    the failures per reason, the failure times as exact counts per distinct time (a failure
    happens at a control step, so there are at most ``duration / dt`` of them and the median is
    exact), the maxima of ``worst_columns`` further values (e.g. the peak torque) and the first
    ``sample`` episodes' rows (box plots).

    Memory is independent of ``total`` except for the tail, ``ceil((1 - alpha) total)`` rows (at
    most about twice that between compactions).

    Parameters
    ----------
    columns : int
        Values per episode.
    total : int
        Episodes the stream will hold at most (sizes the tail).
    worst_columns : int
        Further values per episode of which only the maximum over every episode is kept.
    alpha : float
        CVaR level.
    sample : int
        Episodes kept in full from the start of the stream.
    """

    def __init__(self, columns: int, total: int, *, worst_columns: int = 0, alpha: float = CVAR_ALPHA,
                 sample: int = PREFIX_SAMPLE):
        if columns < 1 or total < 1 or worst_columns < 0 or sample < 0:
            raise ValueError(f"RunningSummary needs columns >= 1, total >= 1, worst_columns >= 0 and "
                             f"sample >= 0, got {columns}, {total}, {worst_columns}, {sample}")
        if not 0 <= alpha < 1:
            raise ValueError(f"alpha must be in [0, 1), got {alpha}")
        self.columns, self.total, self.worst_columns = int(columns), int(total), int(worst_columns)
        self.alpha, self.sample_size = float(alpha), int(min(sample, total))
        self.capacity = _tail_size(self.total, self.alpha)
        self.count = 0
        self.completed = 0
        self.fail_reasons: dict[str, int] = {}
        self._fail_times: dict[float, int] = {}
        self._mean = np.zeros(self.columns)
        self._m2 = np.zeros(self.columns)
        self._worst = np.full(self.columns, -np.inf)
        self._worst_values = np.full(self.worst_columns, -np.inf)
        self._top = np.empty((0, self.columns))
        self._pending: list[np.ndarray] = []
        self._pending_rows = 0
        self._sample = np.empty((self.sample_size, self.columns))
        self._sample_failed = np.zeros(self.sample_size, dtype=bool)

    @property
    def failed(self) -> int:
        """Failed episodes so far."""
        return self.count - self.completed

    # --- consuming ------------------------------------------------------------------------
    def update(self, values, failed, reasons=None, fail_time=None, worst_values=None,
               start: int | None = None) -> None:
        """Consume the next block of episodes.

        Parameters
        ----------
        values : array_like, shape (b, columns)
        failed : array_like of bool, shape (b,)
        reasons : sequence of str, length b, optional
            Why each episode failed (read where ``failed``).
        fail_time : array_like, shape (b,), optional
            When each episode failed (read where ``failed``).
        worst_values : array_like, shape (b, worst_columns), optional
        start : int, optional
            Index of the block's first episode: checked against the episodes consumed so far,
            so that a block out of order is an error rather than a different mean.
        """
        x = np.asarray(values, dtype=float)
        bad = np.asarray(failed, dtype=bool)
        b = bad.shape[0] if bad.ndim == 1 else -1
        if x.ndim != 2 or x.shape != (b, self.columns):
            raise ValueError(f"values must have shape (b, {self.columns}) and failed (b,), got "
                             f"{x.shape} and {bad.shape}")
        if start is not None and int(start) != self.count:
            raise ValueError(f"blocks must arrive in index order: expected episode {self.count}, got {start}")
        if self.count + b > self.total:
            raise ValueError(f"the stream was sized for {self.total} episodes; {self.count + b} given")
        if b == 0:
            return
        ok = ~bad
        if self.count < self.sample_size:
            take = min(b, self.sample_size - self.count)
            self._sample[self.count:self.count + take] = x[:take]
            self._sample_failed[self.count:self.count + take] = bad[:take]
        x = np.ascontiguousarray(x)
        self.completed = int(_welford_update(x, ok, self.completed, self._mean, self._m2))
        good = x[ok]
        if good.shape[0]:
            np.maximum(self._worst, good.max(axis=0), out=self._worst)
            self._pending.append(good)
            self._pending_rows += good.shape[0]
            if self._top.shape[0] + self._pending_rows > 2 * self.capacity + _POOL_SLACK:
                self._compact()
        if self.worst_columns:
            w = np.asarray(worst_values, dtype=float)
            if w.shape != (b, self.worst_columns):
                raise ValueError(f"worst_values must have shape ({b}, {self.worst_columns}), got {w.shape}")
            np.maximum(self._worst_values, w.max(axis=0), out=self._worst_values)
        if not ok.all():
            idx = np.flatnonzero(bad)
            if reasons is not None:
                for i in idx.tolist():
                    self.fail_reasons[reasons[i]] = self.fail_reasons.get(reasons[i], 0) + 1
            if fail_time is not None:
                times, counts = np.unique(np.asarray(fail_time, dtype=float)[idx], return_counts=True)
                for t, c in zip(times.tolist(), counts.tolist(), strict=True):
                    self._fail_times[t] = self._fail_times.get(t, 0) + c
        self.count += b

    def _compact(self) -> None:
        """Cut the tail pool back to its ``capacity`` largest values per column."""
        if not self._pending:
            return
        pool = np.concatenate([self._top, *self._pending])
        self._pending, self._pending_rows = [], 0
        rows = pool.shape[0]
        if rows > self.capacity:
            pool = np.partition(pool, rows - self.capacity, axis=0)[rows - self.capacity:]
        self._top = np.ascontiguousarray(pool)

    # --- results --------------------------------------------------------------------------
    def mean(self) -> np.ndarray:
        return self._mean.copy()

    def std(self) -> np.ndarray:
        """Population std, ``sqrt(M2 / n)``."""
        return np.sqrt(self._m2 / max(self.completed, 1))

    def worst(self) -> np.ndarray:
        return self._worst.copy()

    def worst_values(self) -> np.ndarray:
        """Maxima of the ``worst_columns`` values over every episode."""
        return self._worst_values.copy()

    def cvar(self, columns=None) -> np.ndarray:
        """CVaR at ``alpha`` of the completed episodes per column (of ``columns``, an index or
        slice): the same floats as :func:`cvar` of those columns of every completed row."""
        if self.completed == 0:
            raise ValueError("no completed episodes")
        self._compact()
        k = _tail_size(self.completed, self.alpha)
        top = np.sort(self._top, axis=0)
        rows = top.shape[0]
        tail = top[rows - k:] if columns is None else top[rows - k:, columns]
        # cvar() averages a C-ordered (k, width) array over axis 0: so does this, for the same bits
        return np.ascontiguousarray(tail).mean(axis=0)

    def summary(self, columns=None) -> dict | None:
        """``{"mean", "std", "worst", "cvar90"}`` of ``columns`` as lists (as
        :func:`summary` with ``worst=True``), or None before the first completed episode."""
        if self.completed == 0:
            return None
        sel = slice(None) if columns is None else columns
        return {"mean": self._mean[sel].tolist(), "std": self.std()[sel].tolist(),
                "worst": self._worst[sel].tolist(), "cvar90": self.cvar(sel).tolist()}

    def fail_time_median(self) -> float | None:
        """Median failure time, exactly as ``numpy.median`` of every failed episode's time."""
        if not self._fail_times:
            return None
        times = np.array(sorted(self._fail_times))
        cum = np.cumsum([self._fail_times[t] for t in times.tolist()])
        n = int(cum[-1])

        def nth(i: int) -> float:
            return times[int(np.searchsorted(cum, i, side="right"))]

        if n % 2:
            return float(nth(n // 2))
        return float(np.mean(np.array([nth(n // 2 - 1), nth(n // 2)])))   # as numpy.median

    def fail_times(self) -> tuple[np.ndarray, np.ndarray]:
        """Distinct failure times (sorted) and how many episodes failed at each."""
        times = sorted(self._fail_times)
        return np.array(times, dtype=float), np.array([self._fail_times[t] for t in times], dtype=np.int64)

    def sample(self) -> tuple[np.ndarray, np.ndarray]:
        """Rows and failed flags of the first ``min(count, sample)`` episodes."""
        n = min(self.count, self.sample_size)
        return self._sample[:n].copy(), self._sample_failed[:n].copy()

    # --- state ----------------------------------------------------------------------------
    def state(self) -> tuple[dict[str, np.ndarray], dict]:
        """``(arrays, meta)``: numpy arrays and a JSON-able dict from which :meth:`from_state`
        rebuilds this summary (``numpy.savez`` and ``json`` store them; no pickle)."""
        self._compact()
        values, failed = self.sample()
        times, counts = self.fail_times()
        arrays = {"mean": self._mean.copy(), "m2": self._m2.copy(), "worst": self._worst.copy(),
                  "worst_values": self._worst_values.copy(), "top": self._top.copy(),
                  "sample": values, "sample_failed": failed, "fail_time_values": times,
                  "fail_time_counts": counts}
        meta = {"columns": self.columns, "total": self.total, "worst_columns": self.worst_columns,
                "alpha": self.alpha, "sample": self.sample_size, "count": self.count,
                "completed": self.completed, "fail_reasons": dict(sorted(self.fail_reasons.items()))}
        return arrays, meta

    @classmethod
    def from_state(cls, arrays: dict, meta: dict, like: dict | None = None) -> RunningSummary:
        """The summary :meth:`state` described (shapes checked).

        ``like``: the sizes (``columns``, ``total``, ``worst_columns``, ``sample``) and ``alpha`` of
        the summary the caller expects; a state that declares others is refused before anything
        is allocated (a tampered ``total`` would otherwise size the tail).
        """
        def count(key, v=None):
            v = meta[key] if v is None else v
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ValueError(f"{key} must be an integer >= 0, got {v!r}")
            return int(v)

        try:
            for key, want in (like or {}).items():
                if meta[key] != want:
                    raise ValueError(f"{key} must be {want!r} (what the study's options make), "
                                     f"got {meta[key]!r}")
            alpha = meta["alpha"]
            if isinstance(alpha, bool) or not isinstance(alpha, (int, float)) or not 0 <= alpha < 1:
                raise ValueError(f"alpha must be a number in [0, 1), got {alpha!r}")
            s = cls(count("columns"), count("total"), worst_columns=count("worst_columns"),
                    alpha=float(alpha), sample=count("sample"))
            s.count, s.completed = count("count"), count("completed")
            if s.completed > s.count or s.count > s.total:
                raise ValueError(f"count must be in [completed, total] = [{s.completed}, {s.total}], "
                                 f"got {s.count}")
            s.fail_reasons = {str(k): count(f"fail_reasons.{k}", v) for k, v in meta["fail_reasons"].items()}
            c, n_sample = s.columns, min(s.count, s.sample_size)
            want = {"mean": (c,), "m2": (c,), "worst": (c,), "worst_values": (s.worst_columns,),
                    "top": (min(s.capacity, s.completed), c), "sample": (n_sample, c),
                    "sample_failed": (n_sample,)}
            for key, shape in want.items():
                if np.shape(arrays[key]) != shape:
                    raise ValueError(f"{key} has shape {np.shape(arrays[key])}, expected {shape}")
            times = np.asarray(arrays["fail_time_values"], dtype=float)
            counts = np.asarray(arrays["fail_time_counts"], dtype=np.int64)
            if times.ndim != 1 or times.shape != counts.shape:
                raise ValueError("failure times and their counts differ in shape")
            if times.size and int(counts.sum()) != s.failed:
                raise ValueError("failure times do not add up to the failure count")
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not a RunningSummary state ({type(exc).__name__}: {exc})") from None
        s._mean = np.array(arrays["mean"], dtype=float)
        s._m2 = np.array(arrays["m2"], dtype=float)
        s._worst = np.array(arrays["worst"], dtype=float)
        s._worst_values = np.array(arrays["worst_values"], dtype=float)
        s._top = np.ascontiguousarray(arrays["top"], dtype=float).copy()
        s._sample[:n_sample] = arrays["sample"]
        s._sample_failed[:n_sample] = np.asarray(arrays["sample_failed"], dtype=bool)
        s._fail_times = dict(zip(times.tolist(), counts.tolist(), strict=True))
        return s

    def nbytes(self) -> int:
        """Bytes of the arrays this summary holds now."""
        arrays = [self._mean, self._m2, self._worst, self._worst_values, self._top, self._sample,
                  self._sample_failed, *self._pending]
        return int(sum(a.nbytes for a in arrays)) + 16 * len(self._fail_times)

    @staticmethod
    def bytes_needed(columns: int, total: int, *, alpha: float = CVAR_ALPHA,
                     sample: int = PREFIX_SAMPLE) -> int:
        """Upper bound of :meth:`nbytes` for a stream of ``total`` episodes (without the failure
        times, at most one entry per control step)."""
        rows = 2 * _tail_size(total, alpha) + _POOL_SLACK
        return int(8 * columns * (rows + min(sample, total) + 4) + min(sample, total))


# --- interval estimates over training seeds (rliable's definitions) --------------------
#
# A claim about a learning method rests on several training runs (Agarwal et al., "Deep RL at the
# edge of the statistical precipice", NeurIPS 2021).  Scores are a (runs, tasks) matrix: one row
# per training seed, one column per task (here: a held-out test episode).  These are rliable's
# definitions (``rliable.metrics.aggregate_iqm``, ``probability_of_improvement``, and the
# percentile interval of ``rliable.library.get_interval_estimates`` with its stratified bootstrap:
# each task's runs resampled with replacement on their own); tests compare them with rliable.

#: Bootstrap resamples of :func:`interval_estimate` by default (rliable's examples use 2,000 to 50,000).
BOOTSTRAP_REPS = 10_000
_BOOT_CHUNK_CELLS = 4_000_000      # resampled score cells per chunk (32 MB of float64)


def _scores(x, what: str = "scores") -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim == 1:
        a = a[:, None]                 # one task
    if a.ndim != 2 or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"{what} must be a (runs, tasks) matrix with at least one of each, got shape "
                         f"{np.shape(x)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be finite (a failed episode needs a score, e.g. its J penalty)")
    return a


def iqm(scores) -> np.ndarray:
    """Interquartile mean: the mean of the middle 50 % of every score of the last two axes (the
    25 % trimmed mean over runs and tasks, ``scipy.stats.trim_mean``, as rliable's
    ``aggregate_iqm``).  Leading axes are kept (a batch of bootstrap resamples)."""
    from scipy.stats import trim_mean

    a = np.asarray(scores, dtype=float)
    flat = a.reshape(*a.shape[:-2], -1) if a.ndim >= 2 else a
    return trim_mean(flat, proportiontocut=0.25, axis=-1)


def probability_of_improvement(x, y, *, better: str) -> np.ndarray:
    """P(X > Y) per task averaged over tasks, for runs of X against runs of Y (rliable's
    ``probability_of_improvement``: the Mann-Whitney U statistic over ``m n`` pairs, a tie counting
    one half).  ``better="lower"`` for the project's quantities (J, RMSE, CI: larger is worse),
    where an improvement is X < Y; ``"higher"`` is rliable's convention.  Leading axes are kept.

    Computed by ranks, not pair by pair: per task the pairs with X > Y plus half the ties are
    ``R_x - n (n + 1) / 2``, ``R_x`` the sum of X's average ranks among both samples, so a task of
    ``n + m`` runs costs a sort rather than ``n m`` comparisons (one trained policy on 1,000 test
    episodes, bootstrapped 10,000 times, is 10^10 pairs)."""
    from scipy.stats import rankdata

    if better not in ("higher", "lower"):
        raise ValueError(f"better must be 'higher' or 'lower', got {better!r}")
    a, b = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    lead = np.broadcast_shapes(a.shape[:-2], b.shape[:-2])         # leading axes broadcast, as pairs did
    a, b = np.broadcast_to(a, lead + a.shape[-2:]), np.broadcast_to(b, lead + b.shape[-2:])
    n, m = a.shape[-2], b.shape[-2]
    ranks = rankdata(np.concatenate([a, b], axis=-2), axis=-2)
    u = (ranks[..., :n, :].sum(axis=-2) - n * (n + 1) / 2) / (n * m)      # P(X > Y), ties one half
    return (u if better == "higher" else 1.0 - u).mean(axis=-1)


def interval_estimate(statistic, *scores, reps: int = BOOTSTRAP_REPS, confidence: float = 0.95,
                      seed: int = 0) -> tuple[float, float, float]:
    """``(point, low, high)``: ``statistic`` of ``scores`` and its percentile interval from a
    stratified bootstrap (rliable's ``get_interval_estimates`` with ``method="percentile"``).

    Parameters
    ----------
    statistic : callable
        Of one (runs, tasks) matrix per entry of ``scores``, reducing their last two axes and
        keeping leading ones: :func:`iqm`, ``numpy.mean``-like lambdas, or
        ``lambda x, y: probability_of_improvement(x, y, better="lower")``.
    *scores : array_like
        (runs, tasks) matrices; each has the same tasks (columns).
    reps : int
        Bootstrap resamples: every resample draws, for each task of each matrix, that task's runs
        with replacement (the strata are the tasks; the runs are what varies between trainings).
    confidence : float
        Coverage of the interval, in (0, 1).
    seed : int
        Seed of the ``numpy.random.Generator`` of the resamples: the same seed, the same interval.
    """
    mats = [_scores(s, f"scores[{i}]") for i, s in enumerate(scores)]
    if len({m.shape[1] for m in mats}) != 1:
        raise ValueError(f"the score matrices must have the same tasks (columns), got shapes "
                         f"{[m.shape for m in mats]}")
    if isinstance(reps, bool) or not isinstance(reps, (int, np.integer)) or not 1 <= reps <= 10**7:
        raise ValueError(f"reps must be an integer in [1, 1e7], got {reps!r}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    point = float(statistic(*mats))
    rng = np.random.default_rng(seed)
    cells = max(int(m.size) for m in mats)
    chunk = max(1, _BOOT_CHUNK_CELLS // cells)
    stats = np.empty(int(reps))
    cols = [np.arange(m.shape[1]) for m in mats]
    for start in range(0, int(reps), chunk):
        k = min(chunk, int(reps) - start)
        resampled = [m[rng.integers(0, m.shape[0], size=(k, *m.shape)), c] for m, c in zip(mats, cols,
                                                                                             strict=True)]
        stats[start:start + k] = statistic(*resampled)
    tail = 100.0 * (1.0 - confidence) / 2.0
    low, high = np.percentile(stats, [tail, 100.0 - tail])
    return point, float(low), float(high)


def intervals_overlap(a: tuple, b: tuple) -> bool:
    """Whether two ``(point, low, high)`` estimates' intervals overlap: a tie, by the project's rule."""
    return not (a[2] < b[1] or b[2] < a[1])


# --- seeds --------------------------------------------------------------------------


def episode_seeds(entropy: int | Sequence[int], n: int) -> list[int]:
    """``n`` seeds from ``SeedSequence(entropy).generate_state(n)`` (uint32).

    Parameters
    ----------
    entropy : int or sequence of int
        An integer (``SeedSequence(s)`` and ``SeedSequence([s])`` are the same) or a tuple
        of integers naming a derived stream, e.g. ``(seed, controller_index, point)``.
    n : int
        Number of seeds; the first ``k`` do not depend on ``n``.

    Returns
    -------
    list of int
    """
    return [int(s) for s in np.random.SeedSequence(entropy).generate_state(n, dtype=np.uint32)]


def scenario_seeds(seed: int, n_tune: int, n_held: int, tune=None) -> tuple[list[int], list[int]]:
    """Disjoint tuning and held-out scenario seeds in ``[0, 2**31 - 1)``.

    Two independent streams spawned from ``SeedSequence(seed)``: the tuning seeds do not depend
    on ``n_held`` and the held-out seeds skip any tuning seed.

    Parameters
    ----------
    seed : int
        Selection seed.
    n_tune, n_held : int
        Sizes of the two sets.
    tune : list of int, optional
        Tuning seeds given by the user (replace the drawn ones; ``n_tune`` is then unused).

    Returns
    -------
    tune, held : list of int
    """
    r_tune, r_held = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    if tune is None:
        tune = [int(s) for s in r_tune.choice(_SEED_HIGH, size=n_tune, replace=False)]
    held: list[int] = []
    while len(held) < n_held:
        s = int(r_held.integers(0, _SEED_HIGH))
        if s not in tune and s not in held:
            held.append(s)
    return list(tune), held


def block_seeds(base: int, block: int, n: int, size: int) -> list[int]:
    """The first ``n`` seeds of block ``block`` of ``size`` seeds from ``base``.

    Parameters
    ----------
    base : int
        First seed of block 0.
    block : int
        Block number, an integer in [0, (2**63 - base) // size - 1] so that every seed of the
        block is below 2**63 (e.g. ``exo-gym evaluate --seed``: [0, 8796093018111]).
    n : int
        Number of seeds, in ``[1, size]`` (so that blocks never overlap).
    size : int
        Seeds per block.

    Returns
    -------
    list of int
        ``base + block * size + k`` for ``k < n``.
    """
    top = (2**63 - int(base)) // int(size) - 1      # the last block whose seeds all stay below 2**63
    why = f"(its seeds {base} + seed * {size} + k stay below 2**63)"
    if isinstance(block, bool) or not isinstance(block, (int, np.integer)):
        raise ValueError(f"seed must be an integer >= 0 and <= {top} {why}, got {block!r}")
    if not 0 <= block <= top:
        raise ValueError(f"seed must be >= 0 and <= {top} {why}, got {block}")
    if not 0 < n <= size:
        raise ValueError(f"episodes must be in [1, {size}], got {n}")
    return [int(base) + int(block) * int(size) + k for k in range(int(n))]
