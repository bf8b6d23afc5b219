"""Solvers of a :class:`~tuning.problem.TuningProblem`: differential evolution, local polish, grid scan.

* :func:`solve_de` runs :func:`scipy.optimize.differential_evolution` on ``u in [-1, 1]^dim`` with
  ``vectorized=True`` and ``updating="deferred"``: scipy hands a whole generation to the
  constraint function as one ``(dim, S)`` array, which is ONE batch call of ``S x seeds``
  episodes; the objective call that follows for the feasible trials is served from the
  problem's cache.  The constraints (RMSE per joint, failure rate) go to scipy as a vectorised
  :class:`~scipy.optimize.NonlinearConstraint` (scipy's DE combines constraints with
  ``vectorized``: Lampinen's rules, feasible beats infeasible, no penalty), Table 3 (``u = 0``)
  seeds the initial population (``x0``), and the rest of the budget goes to a local polish.
* :func:`polish` runs :func:`scipy.optimize.minimize` (SLSQP, trust-constr or COBYLA) with
  the RMSE :class:`~scipy.optimize.NonlinearConstraint`.  SLSQP and trust-constr get
  forward-difference gradients computed as one batch call of ``dim + 1`` candidates.
* :func:`grid_scan` evaluates a grid over two free gains in one batch call.

The answer of every solver is the best point it evaluated: the feasible one with the lowest
objective, or, when no point met the constraints, the least-violating one with
``feasible = False`` (never a silent best effort).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import BFGS, NonlinearConstraint, differential_evolution, minimize

from exo_gym import _libm as libm
from exo_gym.sim.limits import check, check_count

from .problem import BudgetExhausted, Evaluation, TuningProblem

__all__ = ["TuneResult", "GridResult", "solve_de", "solve_local", "polish", "grid_scan",
           "default_budget", "budget_for", "check_budget", "min_candidates", "POLISH_METHODS",
           "METHODS", "result_dict"]

METHODS = ("de", "grid", "local")

POLISH_METHODS = ("slsqp", "trust-constr", "cobyla", "none")
POLISH_SHARE = 0.2      # share of the budget kept for the local polish after DE
FD_STEP = 1e-2          # forward-difference step in u (about 1-2 % of a gain on a log scale)
DE_TOL = 1e-3           # DE stops early once the population's spread is 0.1 % of its mean


@dataclass
class TuneResult:
    """Outcome of a solver: the chosen point, its evaluation and how it was found."""

    problem: TuningProblem
    u: np.ndarray
    method: str
    history: list = field(default_factory=list)
    evaluations: int = 0
    wall_time_s: float = 0.0
    message: str = ""
    details: dict = field(default_factory=dict)

    @property
    def evaluation(self) -> Evaluation:
        return self.problem.evaluate(self.u)

    @property
    def gains(self):
        return self.problem.space.to_gains(self.u)

    @property
    def gains_array(self) -> np.ndarray:
        return self.problem.space.to_array(self.u)

    @property
    def feasible(self) -> bool:
        return bool(self.problem.feasible(self.evaluation)[0])

    @property
    def objective(self) -> float:
        return float(self.evaluation.objective[0])


def budget_for(dim: int, n_seeds: int, method: str = "de") -> int:
    """Default budget in episodes: ``seeds x min(2500, 500 + 150 dim)`` (DE, local) or
    ``seeds x 21^2`` (grid)."""
    per_seed = 21 * 21 if method == "grid" else min(2500, 500 + 150 * dim)
    return n_seeds * per_seed


def default_budget(problem: TuningProblem, method: str = "de") -> int:
    """:func:`budget_for` of ``problem``'s size."""
    return budget_for(problem.dim, problem.n_seeds, method)


def min_candidates(dim: int, method: str = "de") -> int:
    """Fewest candidates (gain sets) a solver can work with: 10 (DE), ``dim + 2`` (local), 9 (grid)."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {list(METHODS)}, got {method!r}")
    return {"de": 10, "local": dim + 2, "grid": 9}[method]


def check_budget(budget, n_seeds: int, minimum: int, name: str = "budget") -> int:
    """``budget`` (episodes) as an int, refused unless it covers ``minimum`` candidates x ``n_seeds``."""
    budget = check_count(budget, name, 1)
    if budget < minimum * n_seeds:
        raise ValueError(f"{name}: {budget} episodes is too small; this problem needs at least "
                         f"{minimum * n_seeds} ({minimum} candidates x {n_seeds} seeds)")
    return budget


def _plan_de(dim: int, candidates: int) -> tuple[int, int]:
    """(popsize multiplier, maxiter) so that ``S (maxiter + 1) <= candidates``, S = popsize dim."""
    target = min(15 * dim, max(5, candidates // 25))
    popsize = max(1, round(target / dim))
    if max(5, popsize * dim) * 2 > candidates:
        popsize = max(1, candidates // (2 * dim))
    s = max(5, popsize * dim)
    return popsize, max(1, candidates // s - 1)


def _check_budget(problem: TuningProblem, budget, minimum: int) -> int:
    return check_budget(budget, problem.n_seeds, minimum)


def solve_de(problem: TuningProblem, budget: int | None = None, seed: int = 0, polish_method: str = "slsqp",
             popsize: int | None = None, x0=None, progress=None) -> TuneResult:
    """Differential evolution then a local polish, within ``budget`` episodes.

    Parameters
    ----------
    problem : TuningProblem
    budget : int, optional
        Maximum number of episodes (candidates x seeds); default :func:`default_budget`.
        DE gets ``1 - POLISH_SHARE`` of it (``maxiter`` and ``popsize`` follow), the polish the rest.
    seed : int
        Seeds DE's generator (``rng=numpy.random.default_rng(seed)``).
    polish_method : {"slsqp", "trust-constr", "cobyla", "none"}
    popsize : int, optional
        DE's population multiplier (population ``popsize x dim``); default from the budget.
    x0 : array, optional
        A point put into the initial population (default ``u = 0``, Table 3).
    progress : callable, optional
        Called with a dict after each generation (for a progress bar).
    """
    if polish_method not in POLISH_METHODS:
        raise ValueError(f"polish must be one of {list(POLISH_METHODS)}, got {polish_method!r}")
    budget = _check_budget(problem, default_budget(problem) if budget is None else budget, 10)
    t0 = time.perf_counter()
    start = problem.evaluations
    problem.reset_tracking()
    cands = budget // problem.n_seeds
    de_cands = cands if polish_method == "none" else int(cands * (1 - POLISH_SHARE))
    if popsize is None:
        popsize, maxiter = _plan_de(problem.dim, de_cands)
    else:
        popsize = check_count(popsize, "popsize", 1, max(1, de_cands // max(1, problem.dim)))
        maxiter = max(1, de_cands // max(5, popsize * problem.dim) - 1)
    x0 = np.zeros(problem.dim) if x0 is None else np.clip(np.asarray(x0, dtype=float), -1, 1)
    history: list[dict] = []

    def callback(intermediate_result):
        fun = float(intermediate_result.fun)
        ev = problem.evaluate(intermediate_result.x)
        rec = {"generation": len(history) + 1, "evaluations": problem.evaluations - start,
               "best": fun if math.isfinite(fun) else None,
               "feasible": bool(problem.feasible(ev)[0]), "violation": float(problem.violation(ev)[0])}
        history.append(rec)
        if progress is not None:
            progress(rec)

    res = differential_evolution(
        problem.objective, [(-1.0, 1.0)] * problem.dim, strategy="best1bin", maxiter=maxiter,
        popsize=popsize, tol=DE_TOL, mutation=(0.5, 1.0), recombination=0.7,
        rng=np.random.default_rng(seed), callback=callback, polish=False, init="latinhypercube",
        updating="deferred", constraints=(problem.nonlinear_constraint(),), x0=x0, vectorized=True)
    details = {"de": {"popsize": popsize, "population": max(5, popsize * problem.dim), "maxiter": maxiter,
                      "generations": int(res.nit), "message": str(res.message),
                      "evaluations": problem.evaluations - start, "x": res.x.tolist()}}
    u_de = problem.best_seen()
    if polish_method != "none":
        left = budget - (problem.evaluations - start)
        details["polish"] = polish(problem, u_de, polish_method, left, history=history, start=start)
    u = problem.best_seen()
    return TuneResult(problem, u, "de", history, problem.evaluations - start, time.perf_counter() - t0,
                      _message(problem, u), details)


def solve_local(problem: TuningProblem, budget: int | None = None, method: str = "slsqp",
                x0=None) -> TuneResult:
    """A local search from ``x0`` (default Table 3, ``u = 0``) within ``budget`` episodes."""
    if method == "none" or method not in POLISH_METHODS:
        raise ValueError(f"local method must be one of {list(POLISH_METHODS[:-1])}, got {method!r}")
    budget = _check_budget(problem, default_budget(problem) if budget is None else budget,
                           problem.dim + 2)
    t0 = time.perf_counter()
    start = problem.evaluations
    problem.reset_tracking()
    x0 = np.zeros(problem.dim) if x0 is None else np.asarray(x0, dtype=float)
    history: list[dict] = []
    details = {"polish": polish(problem, x0, method, budget, history=history, start=start)}
    u = problem.best_seen()
    return TuneResult(problem, u, "local", history, problem.evaluations - start, time.perf_counter() - t0,
                      _message(problem, u), details)


def _message(problem: TuningProblem, u) -> str:
    ev = problem.evaluate(u)
    if problem.feasible(ev)[0]:
        return "feasible: every constraint met"
    if ev.invalid[0]:
        reason = problem.design_error(problem.space.to_array(u))
        return f"infeasible: no evaluated gains were a valid design; least violation: {reason}"
    c = problem.constraint_values(ev)[0]
    parts = [f"RMSE {ev.rmse[0, j]:.4g} > {problem.rmse_max[j]:.4g} deg ({n})"
             for j, n in enumerate(("hip", "knee", "ankle")) if c[j] > 1]
    if c[3] > 0:
        parts.append(f"failure rate {c[3]:.2f} > 0")
    return "infeasible: no evaluated gains met the constraints; least violation: " + "; ".join(parts)


class _BatchedGradient:
    """Forward differences of the scaled objective and the RMSE constraints, one batch call per point."""

    def __init__(self, problem: TuningProblem, fscale: float, step: float = FD_STEP) -> None:
        self.p, self.fscale, self.step = problem, fscale, step
        self._key = None

    def _compute(self, u: np.ndarray) -> None:
        key = np.ascontiguousarray(u, dtype=float).tobytes()
        if key == self._key:
            return
        u = np.asarray(u, dtype=float)
        h = np.where(u + self.step <= 1.0, self.step, -self.step)   # step into the box
        pts = np.vstack([u, u + np.diag(h)])
        ev = self.p.evaluate(pts)
        f = ev.objective / self.fscale
        c = self.p.constraint_values(ev)[:, :3]
        self.g = (f[1:] - f[0]) / h
        self.jc = ((c[1:] - c[0]) / h[:, None]).T
        self._key = key

    def grad(self, u):
        self._compute(u)
        return self.g

    def cjac(self, u):
        self._compute(u)
        return self.jc


def polish(problem: TuningProblem, u0, method: str = "slsqp", max_episodes: int | None = None,
           history: list | None = None, start: int | None = None) -> dict:
    """Local search from ``u0`` with :func:`scipy.optimize.minimize`; returns a summary dict.

    SLSQP and trust-constr see the RMSE constraints (``RMSE_j / rmse_max_j <= 1``) with batched
    forward-difference Jacobians; failures have no useful gradient, so they are left to the final
    choice (:meth:`TuningProblem.best_seen` only accepts failure-free points).  COBYLA is
    derivative-free and sees all four constraints.  The search stops at ``max_episodes``.
    """
    u0 = np.clip(np.asarray(u0, dtype=float), -1.0, 1.0)
    start = problem.evaluations if start is None else start
    before = problem.evaluations
    n = problem.n_seeds
    if max_episodes is not None and max_episodes < (problem.dim + 2) * n:
        return {"method": method, "skipped": "budget left is smaller than one gradient", "evaluations": 0}
    f0 = problem.objective(u0)
    fscale = abs(f0) if f0 != 0 and math.isfinite(f0) else 1.0
    left = None if max_episodes is None else max_episodes - (problem.evaluations - before)
    problem.limit = None if left is None else problem.evaluations + left
    cands = 10_000 if left is None else max(1, left // n)
    bounds = [(-1.0, 1.0)] * problem.dim
    it = [0]

    def fun(u):
        return problem.objective(u) / fscale

    def cb(*_args, **_kw):
        it[0] += 1
        if history is not None:
            b = problem.best_seen()
            ev = problem.evaluate(b)
            feas = bool(problem.feasible(ev)[0])
            history.append({"polish_iteration": it[0], "evaluations": problem.evaluations - start,
                            "best": float(ev.objective[0]) if feas else None, "feasible": feas,
                            "violation": float(problem.violation(ev)[0])})

    ub3 = problem.constraint_ub[:3]
    out = {"method": method}
    try:
        if method == "cobyla":
            r = minimize(fun, u0, method="COBYLA", bounds=bounds, callback=cb,
                         constraints=[problem.nonlinear_constraint()],
                         options={"maxiter": cands, "rhobeg": 0.2, "tol": 1e-4})
        else:
            gr = _BatchedGradient(problem, fscale)
            rmse = NonlinearConstraint(lambda u: problem.constraint_fun(u)[:3], -np.inf, ub3, jac=gr.cjac,
                                       **({"hess": BFGS()} if method == "trust-constr" else {}))
            if method == "slsqp":
                r = minimize(fun, u0, method="SLSQP", jac=gr.grad, bounds=bounds, constraints=[rmse],
                             callback=cb, options={"maxiter": max(1, cands // (problem.dim + 2)),
                                                   "ftol": 1e-7})
            else:
                r = minimize(fun, u0, method="trust-constr", jac=gr.grad, hess=BFGS(), bounds=bounds,
                             constraints=[rmse], callback=cb,
                             options={"maxiter": max(1, cands // (problem.dim + 2)), "gtol": 1e-6,
                                      "xtol": 1e-6})
        out.update(success=bool(r.success), message=str(r.message), x=np.asarray(r.x).tolist())
    except BudgetExhausted as exc:
        out.update(success=False, message=str(exc))
    finally:
        problem.limit = None
    out["evaluations"] = problem.evaluations - before
    return out


@dataclass
class GridResult:
    """A two-gain grid scan: axes, the evaluation of every cell and the chosen point."""

    result: TuneResult
    u_axes: tuple[np.ndarray, np.ndarray]
    values: tuple[np.ndarray, np.ndarray]     #: gain value along each axis (geometric mean of its joints)
    evaluation: Evaluation                    #: cells in row-major order, axis 0 slowest
    feasible: np.ndarray                      #: (n0, n1)


def slot_value(problem: TuningProblem, i: int, u_axis: np.ndarray) -> np.ndarray:
    """Value of free coordinate ``i`` along ``u_axis`` (others at 0): the geometric mean of its joints."""
    s = problem.space.slots[i]
    pts = np.zeros((len(u_axis), problem.dim))
    pts[:, i] = u_axis
    arr = problem.space.to_array(pts)[:, problem.space.spec.gains.row(s.name)][:, list(s.joints)]
    return libm.exp(libm.log(arr).mean(axis=1))


def grid_scan(problem: TuningProblem, budget: int | None = None, n: int | None = None) -> GridResult:
    """Evaluate an ``n x n`` grid (odd ``n``, so Table 3's ``u = 0`` is a node) over two free gains.

    The grid is uniform in ``u``, i.e. geometric in the gain on each side of Table 3.
    ``n`` defaults to the largest odd number with ``n^2 x seeds <= budget``.
    """
    if problem.dim != 2:
        raise ValueError(f"params: the grid scans exactly two free coordinates, got {problem.dim} "
                         f"({', '.join(problem.labels)})")
    if n is None:
        budget = _check_budget(problem, default_budget(problem, "grid") if budget is None else budget, 9)
        n = int(math.isqrt(budget // problem.n_seeds))
        n -= 1 - n % 2
    else:
        n = check_count(n, "grid points per axis", 3)
        check(n * n * problem.n_seeds, "episodes", f"a {n} x {n} grid on {problem.n_seeds} seed(s)")
    if n < 3:
        raise ValueError(f"grid: need at least 3 points per axis, got {n}")
    t0 = time.perf_counter()
    start = problem.evaluations
    problem.reset_tracking()
    ax = np.linspace(-1.0, 1.0, n)
    if n % 2:
        ax[n // 2] = 0.0     # exactly Table 3
    g0, g1 = np.meshgrid(ax, ax, indexing="ij")
    pts = np.column_stack([g0.ravel(), g1.ravel()])
    ev = problem.evaluate(pts)
    feas = problem.feasible(ev).reshape(n, n)
    u = problem.best_seen()
    res = TuneResult(problem, u, "grid", [], problem.evaluations - start, time.perf_counter() - t0,
                     _message(problem, u), {"grid": {"n": n, "feasible_cells": int(feas.sum())}})
    return GridResult(res, (ax, ax), (slot_value(problem, 0, ax), slot_value(problem, 1, ax)), ev, feas)


def result_dict(result: TuneResult, held_out: bool = True) -> dict:
    """The JSON form of a tuning result (everything but the re-run command)."""
    p = result.problem
    ev = result.evaluation
    t3 = p.evaluate_arrays(p.table3_array)
    out = {
        "controller": p.controller,
        "gains": result.gains.to_dict(),
        "free": list(p.labels),
        "u": result.u.tolist(),
        "method": result.method,
        "objective": {"name": p.objective_name, "aggregate": p.aggregate, "value": float(ev.objective[0]),
                      "table3_value": float(t3.objective[0])},
        "metrics": p.metrics_dict(ev),
        "table3_metrics": p.metrics_dict(t3),
        "constraints": p.constraint_report(result.u),
        "feasible": result.feasible,
        "message": result.message,
        "at_bounds": [f"{lab} ({'low' if x < 0 else 'high'})"
                      for lab, x in zip(p.labels, result.u, strict=True) if abs(x) >= 1.0 - 1e-9],
    }
    if held_out:
        out["held_out"] = p.held_out({"tuned": result.gains_array, "table3": p.table3_array})
    # the wall time is not a function of the inputs: it goes to the command's timing.json, so that
    # the same settings and seeds give byte-identical result files
    out.update(history=result.history, evaluations=result.evaluations,
               details=result.details, settings=p.describe())
    return out


# --- figures -----------------------------------------------------------------------------


def plot_history(result: TuneResult, path, table3_value: float | None = None) -> None:
    """Best feasible objective against episodes used (DE generations, then polish iterations),
    and the default gains' value (labelled "Table 3" for the paper's controllers)."""
    from exo_gym.analysis.figures import new_figure
    from exo_gym.control.registry import defaults_label
    from exo_gym.io import atomic_savefig

    fig, ax = new_figure(figsize=(6.5, 4))
    for kind, mk, lab in (("generation", "o-", "differential evolution"),
                          ("polish_iteration", "s-", "polish")):
        pts = [(h["evaluations"], h["best"]) for h in result.history if kind in h and h["best"] is not None]
        if pts:
            ax.plot(*zip(*pts, strict=True), mk, ms=3, label=lab)
    if table3_value is not None:
        ax.axhline(table3_value, color="k", ls="--", lw=1,
                   label=defaults_label(result.problem.space.spec.name))
    p = result.problem
    ax.set_xlabel("episodes")
    ax.set_ylabel(f"best feasible {p.objective_name} ({p.aggregate} over seeds)")
    ax.set_yscale("log")
    ax.set_title(f"{p.controller}: {', '.join(p.labels)} on {p.config.scenario.name}", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=120)


def plot_grid(grid: GridResult, path) -> None:
    """CI and RMSE heat maps of a grid scan: infeasible cells hatched, Table 3 and the best point drawn."""
    from matplotlib.colors import LogNorm

    from exo_gym.analysis.figures import new_figure
    from exo_gym.control.registry import defaults_label
    from exo_gym.io import atomic_savefig

    p = grid.result.problem
    x, y = grid.values
    n0, n1 = len(x), len(y)
    ev = grid.evaluation
    failed = (ev.fail_rate > 0).reshape(n0, n1)
    maps = [(np.ma.masked_where(failed, ev.ci_mean.sum(axis=1).reshape(n0, n1)), "total CI (Nm)"),
            (np.ma.masked_where(failed, ev.rmse.max(axis=1).reshape(n0, n1)),
             f"max over joints of RMSE (deg, {p.aggregate} over seeds)")]
    t3 = [float(libm.exp(libm.log(p.table3_array[p.space.spec.gains.row(s.name)][list(s.joints)]).mean()))
          for s in p.space.slots]
    best = [float(slot_value(p, i, grid.result.u[i:i + 1])[0]) for i in range(2)]
    limited = [b for b in dict.fromkeys(p.rmse_max.tolist()) if math.isfinite(b)]
    hatched = f"RMSE > {', '.join(f'{b:g}' for b in limited)} deg or failed" if limited else "failed"
    fig, axes = new_figure(1, 2, figsize=(12, 4.8))
    for ax, (z, title) in zip(axes, maps, strict=True):
        pos = z.compressed()
        ok = pos.size and pos.max() > 0
        norm = LogNorm(vmin=max(pos[pos > 0].min(), 1e-12), vmax=pos.max()) if ok else None
        pcm = ax.pcolormesh(x, y, z.T, shading="nearest", norm=norm, cmap="viridis")
        fig.colorbar(pcm, ax=ax, label=title)
        infeas = (~grid.feasible).astype(float).T
        if infeas.any():
            ax.contourf(x, y, infeas, levels=[0.5, 1.5], hatches=["///"], colors="none")
        if infeas.any() and not infeas.all():
            ax.contour(x, y, infeas, levels=[0.5], colors="w", linewidths=1.5)
        ax.plot(*t3, "*", ms=16, mfc="w", mec="k", label=defaults_label(p.space.spec.name))
        if grid.result.feasible:
            ax.plot(*best, "o", ms=9, mfc="r", mec="w", label="best feasible")
        for s, setter in zip(p.space.slots, (ax.set_xscale, ax.set_yscale), strict=True):
            if s.log:
                setter("log")
        ax.set_xlabel(p.labels[0])
        ax.set_ylabel(p.labels[1])
        ax.set_title(f"{title}; hatched: {hatched}", fontsize=8)
        ax.legend(fontsize=7, loc="upper right")
    fig.suptitle(f"{p.controller} grid scan on {p.config.scenario.name} ({p.config.duration:g} s)",
                 fontsize=10)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=120)
