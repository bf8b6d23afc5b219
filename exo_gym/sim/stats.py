"""Statistics over episodes and the seeds episodes are drawn with: the one home of both.

Summaries
    :func:`cvar` (mean of the worst tail), :func:`summary` (mean, population std,
    optionally the worst value, and CVaR per column) and :func:`aggregate` (mean or CVaR
    over one axis, the tuner's reduction over its seeds).  Larger is worse for every
    quantity the project summarises (RMSE, CI, EN, J), so the tail is the upper one.

Seeds
    A scenario seed fixes an episode's draws (:meth:`exo_gym.sim.config.SimConfig.run`).
    Every list of seeds comes from here:

    * :func:`episode_seeds` -- ``SeedSequence(entropy).generate_state(n)`` (uint32): the
      robustness study's episodes and any seed derived from a tuple of integers (the
      Pareto sweep's per-point solver seeds).  Prefix-stable in ``n``.
    * :func:`scenario_seeds` -- the tuner's disjoint tuning and held-out sets.
    * :func:`block_seeds` -- consecutive seeds in a numbered block of a range, the
      layout that keeps training, evaluation-callback and held-out test seeds of the
      RL agents disjoint (:data:`TRAIN_SEED_HIGH`, :data:`EVAL_SEED_BASE`,
      :data:`TEST_SEED_BASE`, :data:`TEST_BLOCK`).

    The three rules predate this module and their seeds appear in saved results
    (robustness reports, tuning results, evaluation reports), so each keeps its own
    numbers; what they share is this one place and the SeedSequence underneath the
    first two.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["CVAR_ALPHA", "AGGREGATES", "cvar", "summary", "aggregate", "episode_seeds",
           "scenario_seeds", "block_seeds", "TRAIN_SEED_HIGH", "EVAL_SEED_BASE", "TEST_SEED_BASE",
           "TEST_BLOCK"]

#: Level of every CVaR the project reports (the mean of the worst 10 %); ``summary`` calls it "cvar90".
CVAR_ALPHA = 0.9
#: Reductions :func:`aggregate` knows.
AGGREGATES = ("mean", "cvar")

#: Training scenario seeds are drawn in ``[0, TRAIN_SEED_HIGH)``.
TRAIN_SEED_HIGH = 2**31
#: The evaluation callback during training uses ``EVAL_SEED_BASE + k``.
EVAL_SEED_BASE = 2**31
#: Held-out test seeds: block ``s`` of ``TEST_BLOCK`` seeds from ``TEST_SEED_BASE`` for ``--seed s``.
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
        Block number, >= 0 (e.g. ``exo-gym evaluate --seed``).
    n : int
        Number of seeds, in ``[1, size]`` (so that blocks never overlap).
    size : int
        Seeds per block.

    Returns
    -------
    list of int
        ``base + block * size + k`` for ``k < n``.
    """
    if block < 0:
        raise ValueError(f"seed must be >= 0, got {block}")
    if not 0 < n <= size:
        raise ValueError(f"episodes must be in [1, {size}], got {n}")
    return [int(base) + int(block) * int(size) + k for k in range(int(n))]
