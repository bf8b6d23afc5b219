"""A tuning problem: free gains, scenario set, objective, constraints, and its batched evaluation.

The decision vector is the coordinate ``u`` in ``[-1, 1]^dim`` of the project's one gain map,
:class:`exo_gym.control.gainspace.GainSpace` (``u = 0`` is Table 3).  A population of ``S`` candidates
on ``n`` seeds is ONE :meth:`exo_gym.sim.config.SimConfig.run_batch` call of ``S x n`` episodes
(split only when the scenario's exogenous signals would not fit in memory).  Inside
:func:`exo_gym.sim.backend.use_backend` with a remote backend (``--backend ray``) that call runs
on the cluster, which cuts it into tasks; this process then holds no exogenous signals, so the
split is only at the memory limit :meth:`~exo_gym.sim.config.SimConfig.run_batch` checks
(:meth:`TuningProblem.batch_episodes`).  Candidates' rows do not depend on the split, so the
results are the same bytes on every backend.

Per seed, the objective is the total chattering index (``"ci"``, the paper's), the env's
``J`` (``"j"``, :class:`exo_gym.sim.objective.Objective`) or the total control energy (``"energy"``);
it and each joint's RMSE are aggregated over the seeds by their mean or their CVaR at 90 %
(:func:`exo_gym.sim.stats.aggregate`).  A failed episode scores
:func:`exo_gym.sim.objective.failure_penalty` of the objective in use.  Constraints, all of the
form ``c(u) <= ub``:

* ``RMSE_j / rmse_max_j <= 1`` per joint (normalised so that the solvers see O(1) numbers),
* failure rate over the seeds ``<= 0``,
* the gains are a valid design: the controller's own check, :meth:`ControllerSpec.validate
  <exo_gym.control.registry.ControllerSpec.validate>` (for SMC + IRC: the discrete filter is stable
  and does not overflow), the same check ``exo-gym simulate --gains`` applies.  A candidate it
  refuses is not simulated and is infeasible, so what the tuner calls feasible, ``simulate``
  accepts.  The box's corners are checked when the problem is built, so a box such as
  ``wn`` up to ``1e308`` is refused up front with one line naming the bound.

Sizes are checked before any seed is drawn or any episode run: the episodes the problem runs
itself (Table 3, the failure penalty, the held-out check) plus those a caller reserves for a
solver (``reserve=``), against :mod:`exo_gym.sim.limits`.

Evaluations are cached by the exact bytes of ``u`` (the simulation is deterministic for fixed
settings and seeds, so the same ``u`` always has the same value); the cache stores metrics only,
so changing :attr:`TuningProblem.rmse_max` (the Pareto sweep) keeps it valid.
"""

from __future__ import annotations

import itertools
import math
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.optimize import NonlinearConstraint

from exo_gym.control.gainspace import GainSpace
from exo_gym.control.registry import make_gains
from exo_gym.fields import NGAIN
from exo_gym.io import first_line
from exo_gym.physics.model import JOINTS
from exo_gym.sim import limits
from exo_gym.sim.backend import current_backend
from exo_gym.sim.config import SimConfig
from exo_gym.sim.objective import (
    PENALTY_SEEDS,
    Objective,
    Weights,
    failure_penalty,
    reference_scales,
    table3_penalty,
)
from exo_gym.sim.stats import AGGREGATES, CVAR_ALPHA, aggregate, scenario_seeds

__all__ = ["TuningProblem", "Evaluation", "BudgetExhausted", "OBJECTIVES", "AGGREGATES",
           "CVAR_ALPHA", "scenario_seeds", "selection_seeds"]

OBJECTIVES = ("ci", "j", "energy")
_CACHE_SIZE = 200_000
def selection_seeds(seed: int, n: int, exclude) -> list[int]:
    """``n`` selection-pool scenario seeds in ``[0, 2**31 - 1)``, none in ``exclude``.

    The third stream spawned from ``SeedSequence(seed)`` (:func:`scenario_seeds` uses the first
    two), so the tuning and test pools of ``seed`` do not change with ``n`` and the three pools
    are disjoint: whatever is chosen (the best of several tuner seeds) is chosen on these, and
    the test pool reports it.
    """
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[2])
    taken = {int(s) for s in exclude if s is not None}
    out: list[int] = []
    while len(out) < n:
        s = int(rng.integers(0, 2**31 - 1))
        if s not in taken:
            taken.add(s)
            out.append(s)
    return out


_SEED_COUNT_MAX = 2**31 - 1     # scenario seeds are distinct integers in [0, 2**31 - 1)
_ALL_CORNERS_DIM = 10           # up to this many coordinates every corner of the box is checked


class BudgetExhausted(RuntimeError):
    """Raised by :meth:`TuningProblem.evaluate` when an evaluation would exceed :attr:`limit`."""


@dataclass
class Evaluation:
    """Aggregated results of ``S`` candidates (leading axis S)."""

    objective: np.ndarray    #: (S,) aggregated objective
    rmse: np.ndarray         #: (S, 3) aggregated RMSE per joint (deg), the constrained quantity
    fail_rate: np.ndarray    #: (S,) share of failed seeds
    rmse_mean: np.ndarray    #: (S, 3) mean over seeds
    ci_mean: np.ndarray      #: (S, 3)
    en_mean: np.ndarray      #: (S, 3)
    invalid: np.ndarray      #: (S,) 1.0 where the controller's check refused the gains (not simulated)

    _NCOL = 15

    @classmethod
    def from_rows(cls, rows: np.ndarray) -> Evaluation:
        r = np.atleast_2d(rows)
        return cls(r[:, 0], r[:, 1:4], r[:, 4], r[:, 5:8], r[:, 8:11], r[:, 11:14], r[:, 14])

    def rows(self) -> np.ndarray:
        return np.column_stack([self.objective, self.rmse, self.fail_rate, self.rmse_mean,
                                self.ci_mean, self.en_mean, self.invalid])


def _rmse_bound(rmse_max) -> np.ndarray:
    if rmse_max is None:
        return np.full(3, np.inf)
    items = rmse_max if isinstance(rmse_max, (list, tuple, np.ndarray)) else [rmse_max]
    if any(isinstance(v, (bool, np.bool_, str, bytes)) for v in np.ravel(np.asarray(items, dtype=object))):
        raise ValueError(f"rmse_max must be a number or 3 numbers (deg), got {rmse_max!r}")
    try:
        b = np.broadcast_to(np.asarray(rmse_max, dtype=float), (3,)).copy()
    except (TypeError, ValueError):
        raise ValueError(f"rmse_max must be a number or 3 numbers (deg), got {rmse_max!r}") from None
    if np.any(np.isnan(b)) or np.any(b <= 0):
        raise ValueError(f"rmse_max must be > 0 (deg), got {rmse_max!r}")
    if not np.all(np.isfinite(b)):    # as `tune --rmse-max inf`: an unbound is said with None
        raise ValueError(f"rmse_max must be finite (deg), got {rmse_max!r}; None lifts the bound")
    return b


class TuningProblem:
    """Controller + free gains + scenario set + objective + constraints.

    Parameters
    ----------
    controller : {"smc", "stsmc", "smc_irc"}
    params, per_joint, bounds, base
        Free gains and their box, passed to :class:`~exo_gym.control.gainspace.GainSpace`
        (default for SMC + IRC: ``wn, zeta``, the paper's problem; ``"all"``: every gain per joint).
    scenario : preset name, JSON path, dict or Scenario
    seeds : list of int, optional
        Tuning seeds.  Default: ``n_seeds`` seeds drawn from ``seed`` (see :func:`scenario_seeds`),
        disjoint from the ``n_held_out`` held-out seeds.  The nominal scenario is deterministic:
        it takes exactly one seed.
    n_seeds : int, optional
        Number of tuning seeds (default 1 for nominal, 16 otherwise).
    seed : int
        Seeds the choice of scenario seeds (the solvers take their own seed).
    n_held_out : int
        Held-out seeds for :meth:`held_out` (non-nominal scenarios).
    objective : {"ci", "j", "energy"}
    weights : exo_gym.sim.objective.Weights, optional
        Weights of J (objective ``"j"`` only).
    rmse_max : float, 3 floats or None
        Per-joint RMSE bound (deg); None: no tracking constraint (failures still infeasible).
    aggregate : {"mean", "cvar"}
        Over the seeds: mean, or CVaR at 90 % (mean of the worst 10 %).
    reserve : int or callable, optional
        Episodes the caller will run on this problem (a solver's budget): an int, or
        ``reserve(dim, n_seeds) -> int`` (it may raise ``ValueError`` for a budget that does not
        fit).  They are checked against :mod:`exo_gym.sim.limits` together with the problem's own
        episodes (:meth:`own_episodes`) before any seed is drawn or episode run; the total is
        :attr:`planned_episodes`.
    **sim
        Settings of :class:`~exo_gym.sim.config.SimConfig` (duration, dt, reference, ...).
    """

    def __init__(self, controller: str = "smc_irc", params=None, *, per_joint: bool | None = None,
                 bounds: dict | None = None, base=None, scenario="nominal", seeds=None,
                 n_seeds: int | None = None, seed: int = 0, n_held_out: int = 16,
                 objective: str = "ci", weights: Weights | None = None, rmse_max=1.0,
                 aggregate: str = "mean", max_batch_bytes: float = 512e6,
                 reserve: int | Callable[[int, int], int] | None = None, reward: Objective | None = None,
                 **sim) -> None:
        # validation first, then the size check, then the seeds: no episode runs in here
        # (the failure penalty and the reward's scales are computed on first use)
        if objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {list(OBJECTIVES)}, got {objective!r}")
        if aggregate not in AGGREGATES:
            raise ValueError(f"aggregate must be one of {list(AGGREGATES)}, got {aggregate!r}")
        if (weights is not None or reward is not None) and objective != "j":
            raise ValueError("weights and reward only apply to objective 'j'")
        self.sim_kwargs = dict(sim)
        self.config = SimConfig(controller=controller, scenario=scenario, **sim)
        self.controller = controller
        self.space = GainSpace(controller, params, per_joint=per_joint, bounds=bounds, base=base,
                               dt=self.config.dt, irc_method=self.config.irc_method)
        self._check_box()
        self.nominal = self.config.scenario.is_nominal
        self.seed = limits.check_seed(seed, "seed")
        self.objective_name = objective
        self.aggregate = aggregate
        self._weights = weights
        self._reward = reward        # a J with given scales (the benchmark's, common to every controller)
        self.rmse_max = rmse_max
        self.table3_array = make_gains(controller).to_array()
        # batches are split to stay under max_batch_bytes of the scenario's arrays
        self.max_batch = max(1, int(max_batch_bytes // self.config.episode_bytes()))
        seeds, n = self._count_seeds(seeds, n_seeds, n_held_out)
        extra = reserve(self.dim, n) if callable(reserve) else (0 if reserve is None else reserve)
        extra = limits.check_count(extra, "reserve (episodes)", 0)
        self.planned_episodes = self.own_episodes(n, n_held_out) + extra
        what = (f"tuning {controller} on {self.config.scenario.name} with {n} seed(s) ({extra} episodes "
                f"for the solver + {self.planned_episodes - extra} for Table 3 and the held-out check)")
        limits.check_work(self.planned_episodes, self.config.n_steps, self.config.substeps, what)
        # memory: the largest single batch (populations are split at max_batch; seeds of one
        # candidate, and the held-out check, are one call each)
        held = 2 * (n_held_out if not self.nominal else 1)
        self.config.check_size(max(min(self.max_batch, self.planned_episodes), n, held), what=what)
        self._draw_seeds(seeds, n, n_held_out)
        self._cache: OrderedDict[bytes, np.ndarray] = OrderedDict()
        self.evaluations = 0      # episodes simulated
        self.candidates = 0       # gain sets simulated (cache misses)
        self.batch_calls = 0
        self.limit: int | None = None
        self.on_episodes = None   # progress hook: called with the number of new episodes
        self.reset_tracking()

    def _count_seeds(self, seeds, n_seeds, n_held_out) -> tuple[list | None, int]:
        """Validate the seed settings without drawing any: (explicit seeds or None, count)."""
        limits.check_count(n_held_out, "n_held_out (held-out seeds)", 1, _SEED_COUNT_MAX // 2)
        if seeds is not None:
            seeds = [limits.check_seed(s, "seeds") for s in seeds]
            if not seeds:
                raise ValueError("seeds: give at least one tuning seed")
            if len(set(seeds)) != len(seeds):
                raise ValueError(f"seeds: repeated seed in {seeds}")
            n_seeds = len(seeds)
        n = (1 if self.nominal else 16) if n_seeds is None else n_seeds
        if isinstance(n, (int, np.integer)) and not isinstance(n, bool) and n < 1:
            raise ValueError(f"seeds: need at least one tuning seed, got {n}")
        n = limits.check_count(n, "seeds (tuning seeds)", 1, _SEED_COUNT_MAX // 2)
        if self.nominal and n != 1:
            raise ValueError("seeds: the nominal scenario is deterministic; tune it on 1 seed")
        return seeds, n

    def _draw_seeds(self, seeds, n, n_held_out) -> None:
        if self.nominal:
            self.seeds, self.held_out_seeds = [None], []
            return
        self.seeds, self.held_out_seeds = scenario_seeds(self.seed, n, n_held_out, seeds)

    def own_episodes(self, n_seeds: int, n_held_out: int) -> int:
        """Episodes the problem runs besides a solver's: Table 3's reference scales (one nominal
        episode), the failure penalty (Table 3 on the tuning seeds, or on J's penalty seeds),
        Table 3 on the tuning seeds for the report, and the held-out check of two gain sets."""
        penalty = 0 if self.nominal else (len(PENALTY_SEEDS) if self.objective_name == "j" else n_seeds)
        held = 2 * (n_held_out if not self.nominal else 2)
        return 1 + penalty + n_seeds + held

    def _check_box(self) -> None:
        """Refuse a box whose corners are not valid designs (one line naming the bound).

        Each coordinate's two ends (the others at Table 3) are checked first, to name one bound;
        then every corner of the box when it has at most ``_ALL_CORNERS_DIM`` coordinates, else
        the corners of every pair of coordinates and the two all-low / all-high corners (the
        built-in controllers' checks involve at most two gains of a joint).
        """
        dim, labels = self.dim, self.labels
        singles = [(i, s) for i in range(dim) for s in (-1.0, 1.0)]
        pts = np.zeros((len(singles), dim))
        for k, (i, s) in enumerate(singles):
            pts[k, i] = s
        for (i, s), g in zip(singles, self.space.to_array(pts), strict=True):
            reason = self.design_error(g)
            if reason is not None:
                lo, hi = self.space.low_high()
                end, val = ("high", hi[i]) if s > 0 else ("low", lo[i])
                raise ValueError(f"bounds[{labels[i]}]: the {end} end {val:g} is not a valid design "
                                 f"at dt={self.config.dt:g} ({reason})")
        if dim <= _ALL_CORNERS_DIM:
            corners = np.array(list(itertools.product((-1.0, 1.0), repeat=dim)))
        else:
            rows = [np.full(dim, -1.0), np.full(dim, 1.0)]
            for i, j in itertools.combinations(range(dim), 2):
                for si, sj in itertools.product((-1.0, 1.0), repeat=2):
                    r = np.zeros(dim)
                    r[i], r[j] = si, sj
                    rows.append(r)
            corners = np.array(rows)
        for u, g in zip(corners, self.space.to_array(corners), strict=True):
            reason = self.design_error(g)
            if reason is not None:
                where = ", ".join(f"{lab} {'high' if x > 0 else 'low'}"
                                  for lab, x in zip(labels, u, strict=True) if x != 0)
                names = ", ".join(f"bounds[{lab}]" for lab, x in zip(labels, u, strict=True) if x != 0)
                raise ValueError(f"{names}: the corner ({where}) is not a valid design "
                                 f"at dt={self.config.dt:g} ({reason})")

    def design_error(self, garr: np.ndarray) -> str | None:
        """Why the gain array (NGAIN, 3) is not a valid design (None if it is): the controller's
        :meth:`~exo_gym.control.registry.ControllerSpec.validate`, the check of ``simulate``."""
        spec = self.space.spec
        try:
            spec.validate(spec.gains.from_array(garr), self.config.dt, self.config.irc_method)
        except ValueError as exc:
            return first_line(exc)
        return None

    @cached_property
    def reward(self) -> Objective | None:
        """The env's objective J (objective ``"j"``; its penalty runs Table 3 on first use)."""
        if self.objective_name != "j":
            return None
        if self._reward is not None:
            return self._reward
        return Objective.for_config(self.config, self._weights or Weights())

    @cached_property
    def fail_value(self) -> float:
        """Score of a failed episode (computed on first use: it may run Table 3 episodes)."""
        if self.objective_name == "j":
            return self.reward.penalty
        # the failure rule of J, on Table 3's CI or EN; measured on the tuning seeds
        scales = reference_scales(self.config)
        nominal = sum(scales.chattering_index if self.objective_name == "ci" else scales.control_energy)
        key = "chattering_index" if self.objective_name == "ci" else "control_energy"
        if self.nominal:
            return failure_penalty(nominal)
        return table3_penalty(self.config, self.seeds, lambda m: np.sum(getattr(m, key), axis=1), nominal)

    # --- shape and bounds --------------------------------------------------------
    @property
    def dim(self) -> int:
        return self.space.dim

    @property
    def labels(self) -> tuple[str, ...]:
        return self.space.labels

    @property
    def n_seeds(self) -> int:
        return len(self.seeds)

    @property
    def rmse_max(self) -> np.ndarray:
        return self._rmse_max

    @rmse_max.setter
    def rmse_max(self, value) -> None:
        self._rmse_max = _rmse_bound(value)
        self.reset_tracking()

    @property
    def constraint_ub(self) -> np.ndarray:
        """Upper bounds of :meth:`constraint_fun`: RMSE ratios <= 1, failure rate <= 0."""
        return np.array([1.0, 1.0, 1.0, 0.0])

    # --- evaluation ----------------------------------------------------------------
    def _aggregate(self, x: np.ndarray) -> np.ndarray:
        """Aggregate over the seed axis (axis 1 of (S, n, ...))."""
        return aggregate(x, self.aggregate, axis=1)

    def evaluate_arrays(self, garr: np.ndarray) -> Evaluation:
        """Simulate gain arrays (S, NGAIN, 3) on every tuning seed; no cache, no budget.

        Gains the controller's check refuses (:meth:`design_error`) are not simulated: they get
        ``invalid = 1``, a failure rate of 1 (so they are infeasible), the failure score as
        objective and NaN metrics.
        """
        garr = np.asarray(garr, dtype=float).reshape(-1, NGAIN, 3)
        s, n = garr.shape[0], self.n_seeds
        rows = np.full((s, Evaluation._NCOL), np.nan)
        ok = np.array([self.design_error(g) is None for g in garr], dtype=bool)
        bad = ~ok
        if bad.any():
            rows[bad, 0] = self.fail_value
            rows[bad, 1:4] = 1e6            # as a failed episode's RMSE: finite, far over any bound
            rows[bad, 4] = 1.0
            rows[bad, 14] = 1.0
        idx = np.flatnonzero(ok)
        per_call = max(1, self.batch_episodes() // n)
        for i0 in range(0, len(idx), per_call):
            sel = idx[i0:i0 + per_call]
            rows[sel] = self._run_chunk(garr[sel], self.config, self.seeds).rows()
        return Evaluation.from_rows(rows)

    def batch_episodes(self) -> int:
        """Episodes per :meth:`SimConfig.run_batch` call of :meth:`evaluate_arrays`.

        Locally :attr:`max_batch` (the scenario's arrays of a batch stay under
        ``max_batch_bytes``).  On a remote backend this process allocates no scenario arrays
        (the workers do, block by block), so a population goes as one call, for the backend to
        cut into tasks (:meth:`~exo_gym.sim.backend.Backend.block_for`), split only where
        ``run_batch``'s own size check (:mod:`exo_gym.sim.limits`) would refuse it.
        """
        be = current_backend()
        if be is None or not be.remote:
            return self.max_batch
        most = limits.LIMITS["memory_gib"] * 2**30 // self.config.episode_bytes()
        return max(self.max_batch, int(most))

    def _run_chunk(self, garr: np.ndarray, config: SimConfig, seeds: list) -> Evaluation:
        s, n = garr.shape[0], len(seeds)
        m = config.run_batch(np.repeat(garr, n, axis=0), list(seeds) * s).metrics
        self.batch_calls += 1
        failed = np.asarray(m.failed).reshape(s, n)
        rm, ci, en = (np.asarray(a).reshape(s, n, 3) for a in
                      (m.rmse_deg, m.chattering_index, m.control_energy))
        if self.objective_name == "j":
            per_seed = np.asarray(self.reward.value(rm, ci, en, failed))
        else:
            per_seed = (ci if self.objective_name == "ci" else en).sum(axis=2)
            per_seed = np.where(failed | ~np.isfinite(per_seed), self.fail_value, per_seed)
        # a failed episode's RMSE covers only the steps before failure: keep it finite and
        # let the failure-rate constraint rule the candidate out
        rm_c = np.where(np.isfinite(rm), rm, 1e6)
        return Evaluation(self._aggregate(per_seed), self._aggregate(rm_c), failed.mean(axis=1),
                          rm.mean(axis=1), ci.mean(axis=1), en.mean(axis=1), np.zeros(s))

    def evaluate(self, u) -> Evaluation:
        """Evaluate coordinates ``u`` (dim,) or (S, dim), cached; counts episodes."""
        u = np.atleast_2d(np.asarray(u, dtype=float))
        if u.shape[1] != self.dim:
            raise ValueError(f"expected {self.dim} coordinates ({', '.join(self.labels)}), got {u.shape[1]}")
        keys = [np.ascontiguousarray(r).tobytes() for r in u]
        missing: dict[bytes, int] = {}
        for i, k in enumerate(keys):
            if k not in self._cache and k not in missing:
                missing[k] = i
        if missing:
            n_new = len(missing) * self.n_seeds
            if self.limit is not None and self.evaluations + n_new > self.limit:
                raise BudgetExhausted(f"budget of {self.limit} episodes reached")
            idx = list(missing.values())
            ev = self.evaluate_arrays(self.space.to_array(u[idx]))
            for k, row in zip(missing, ev.rows(), strict=True):
                self._cache[k] = row
            while len(self._cache) > _CACHE_SIZE:
                self._cache.popitem(last=False)
            n_new = int(np.sum(ev.invalid == 0)) * self.n_seeds     # refused designs run no episode
            self.evaluations += n_new
            self.candidates += len(missing)
            if self.on_episodes is not None:
                self.on_episodes(n_new)
        rows = np.array([self._cache[k] for k in keys])
        for k in keys:
            self._cache.move_to_end(k)
        ev = Evaluation.from_rows(rows)
        self._track(u, ev)
        return ev

    # --- feasibility -----------------------------------------------------------------
    def constraint_values(self, ev: Evaluation) -> np.ndarray:
        """(S, 4): RMSE_j / rmse_max_j and failure rate."""
        with np.errstate(invalid="ignore"):
            ratio = np.where(np.isinf(self.rmse_max), 0.0, ev.rmse / self.rmse_max)
        return np.column_stack([ratio, ev.fail_rate])

    def violation(self, ev: Evaluation) -> np.ndarray:
        """(S,) total constraint violation (0 when feasible), as scipy's DE sums it."""
        return np.maximum(self.constraint_values(ev) - self.constraint_ub, 0.0).sum(axis=1)

    def feasible(self, ev: Evaluation) -> np.ndarray:
        """(S,) constraints met and the gains a valid design (as ``simulate`` checks them)."""
        return (self.violation(ev) <= 0.0) & (ev.invalid == 0)

    def reset_tracking(self) -> None:
        """Forget the best point seen (call at the start of a solve)."""
        self._best = None    # (key tuple, u, objective, violation)

    def _track(self, u: np.ndarray, ev: Evaluation) -> None:
        viol = self.violation(ev)
        for i in range(len(u)):
            # feasible points rank by objective; infeasible ones after them, by violation
            key = (0, float(ev.objective[i])) if viol[i] <= 0 else (1, float(viol[i]))
            if self._best is None or key < self._best[0]:
                self._best = (key, u[i].copy())

    def best_seen(self) -> np.ndarray | None:
        """Best point evaluated since :meth:`reset_tracking` (feasible first, then least violation)."""
        return None if self._best is None else self._best[1].copy()

    # --- scipy interfaces (vectorised: x is (dim,) or (dim, S)) -------------------------
    def _as_rows(self, x) -> tuple[np.ndarray, bool]:
        x = np.asarray(x, dtype=float)
        return (x[None, :], True) if x.ndim == 1 else (x.T, False)

    def objective(self, x):
        """Aggregated objective; (dim,) -> float, (dim, S) -> (S,)."""
        u, single = self._as_rows(x)
        if u.shape[0] == 0:
            return np.zeros(0)
        f = self.evaluate(u).objective
        return float(f[0]) if single else f

    def constraint_fun(self, x):
        """Normalised constraints; (dim,) -> (4,), (dim, S) -> (4, S)."""
        u, single = self._as_rows(x)
        if u.shape[0] == 0:
            return np.zeros((4, 0))
        c = self.constraint_values(self.evaluate(u))
        return c[0] if single else c.T

    def nonlinear_constraint(self, jac="2-point", hess=None) -> NonlinearConstraint:
        """``RMSE_j / rmse_max_j <= 1`` and ``failure rate <= 0`` as one scipy constraint."""
        kw = {} if hess is None else {"hess": hess}
        return NonlinearConstraint(self.constraint_fun, -np.inf, self.constraint_ub, jac=jac, **kw)

    # --- reports -------------------------------------------------------------------------

    def constraint_report(self, u) -> dict:
        """Each bound and its value at ``u`` (plain JSON types)."""
        ev = self.evaluate(np.asarray(u, dtype=float))
        rmse = ev.rmse[0]
        ok_rmse = bool(np.all(rmse <= self.rmse_max))
        out = {
            "rmse_deg": {"bound": [None if math.isinf(b) else float(b) for b in self.rmse_max],
                         "value": rmse.tolist(), "aggregate": self._agg_label(), "ok": ok_rmse},
            "failure_rate": {"bound": 0.0, "value": float(ev.fail_rate[0]),
                             "ok": bool(ev.fail_rate[0] <= 0)},
        }
        spec = self.space.spec
        if spec.design_report is not None:
            out.update(spec.design_report(self.space.to_gains(u), self.config.dt, self.config.irc_method))
        return out

    def _agg_label(self) -> str:
        return "mean over seeds" if self.aggregate == "mean" else f"CVaR {CVAR_ALPHA:.0%} over seeds"

    def metrics_dict(self, ev: Evaluation, i: int = 0) -> dict:
        """Metrics of candidate ``i`` on the tuning set (mean over seeds)."""
        return {"rmse_deg": ev.rmse_mean[i].tolist(), "chattering_index": ev.ci_mean[i].tolist(),
                "control_energy": ev.en_mean[i].tolist(), "failure_rate": float(ev.fail_rate[i]),
                "objective": float(ev.objective[i])}

    def held_out_cases(self) -> list[tuple[str, str, SimConfig, list]]:
        """(name, description, config, seeds) of the held-out checks.

        Non-nominal scenarios: the held-out seeds.  The nominal scenario is deterministic, so
        seeds cannot hold anything out: it is checked on two conditions it was not tuned on, a
        different gait period (1.2 s, normal walking; 2 s if tuned at 1.2 s) and the other
        reference (the sine test if tuned on the gait, else the gait).
        """
        if not self.nominal:
            return [("held_out_seeds", f"{len(self.held_out_seeds)} scenario seeds not used in tuning",
                     self.config, self.held_out_seeds)]
        kw = {**self.sim_kwargs, "controller": self.controller, "scenario": self.config.scenario}
        period = 2.0 if math.isclose(self.config.gait_period, 1.2) else 1.2
        other = "fourier" if self.config.ref.name == "sine" else "sine"
        return [(f"gait_period_{period:g}s", f"nominal scenario, gait period {period:g} s "
                 f"(tuned at {self.config.gait_period:g} s)",
                 SimConfig(**{**kw, "gait_period": period}), [None]),
                (f"reference_{other}", f"nominal scenario, {other} reference "
                 f"(tuned on {self.config.ref.name})", SimConfig(**{**kw, "reference": other}), [None])]

    def held_out(self, gains: dict[str, np.ndarray]) -> dict:
        """Metrics of named gain arrays (NGAIN, 3) on the held-out checks, one batch call per check."""
        # a gain set the controller's check refuses is not simulated (the kernel would run it)
        refused = {k: r for k in gains if (r := self.design_error(np.asarray(gains[k], dtype=float)))}
        names = [k for k in gains if k not in refused]
        cases = {}
        if not names:
            return {"note": "no valid gain set to check", "cases": cases, "refused": refused}
        garr = np.stack([np.asarray(gains[k], dtype=float) for k in names])
        for key, desc, cfg, seeds in self.held_out_cases():
            n = len(seeds)
            m = cfg.run_batch(np.repeat(garr, n, axis=0), list(seeds) * len(names)).metrics
            self.batch_calls += 1
            case = {"description": desc, "seeds": [s for s in seeds if s is not None]}
            for i, name in enumerate(names):
                sl = slice(i * n, (i + 1) * n)
                rm_agg = self._aggregate(m.rmse_deg[sl][None])[0]     # as the constraint sees it
                fail = float(np.mean(m.failed[sl]))
                case[name] = {"rmse_deg": m.rmse_deg[sl].mean(axis=0).tolist(),
                              "chattering_index": m.chattering_index[sl].mean(axis=0).tolist(),
                              "control_energy": m.control_energy[sl].mean(axis=0).tolist(),
                              "failure_rate": fail,
                              "meets_constraints": bool(np.all(rm_agg <= self.rmse_max) and fail == 0)}
            if "tuned" in case and "table3" in case:
                case["change_vs_table3"] = _change(case["tuned"], case["table3"])
            cases[key] = case
        out = {"note": ("held-out seeds" if not self.nominal else
                        "the nominal scenario is deterministic: held out are a different gait period "
                        "and the other reference"), "cases": cases}
        if refused:
            out["refused"] = refused
        return out

    def describe(self) -> dict:
        return {**self.config.settings(), **self.space.describe(), "objective": self.objective_name,
                "aggregate": self.aggregate, "cvar_alpha": CVAR_ALPHA if self.aggregate == "cvar" else None,
                "rmse_max_deg": [None if math.isinf(b) else float(b) for b in self.rmse_max],
                "seeds": self.seeds if not self.nominal else [], "held_out_seeds": self.held_out_seeds,
                "selection_seed": self.seed, "scenario_spec": self.config.scenario.to_dict(),
                "joints": list(JOINTS)}


def _change(tuned: dict, base: dict) -> dict:
    """Relative change of the totals and per-joint RMSE, in percent."""
    def pct(a, b):
        return None if b == 0 else 100.0 * (a - b) / b

    return {"ci_total_pct": pct(sum(tuned["chattering_index"]), sum(base["chattering_index"])),
            "energy_total_pct": pct(sum(tuned["control_energy"]), sum(base["control_energy"])),
            "rmse_pct": [pct(a, b) for a, b in zip(tuned["rmse_deg"], base["rmse_deg"], strict=True)]}
