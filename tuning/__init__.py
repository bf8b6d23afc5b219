"""Gain tuning with scipy: the paper's minimum-chattering problem, every gain of every controller,
robust variants over scenario seeds, and CI-RMSE Pareto fronts (epsilon-constraint method).

>>> from tuning import TuningProblem, solve_de
>>> p = TuningProblem("smc_irc", "wn,zeta", rmse_max=1.0, duration=2.0)
>>> r = solve_de(p, budget=200, seed=0)
>>> r.feasible
True
"""

from __future__ import annotations

import time

import numpy as np

from .problem import AGGREGATES, OBJECTIVES, TuningProblem, scenario_seeds
from .solvers import grid_scan, polish, result_dict, solve_de, solve_local

__all__ = ["TuningProblem", "solve_de", "solve_local", "polish", "grid_scan", "result_dict",
           "scenario_seeds", "OBJECTIVES", "AGGREGATES", "bench_tuning"]


def bench_tuning(quick: bool = True) -> dict:
    """Episodes per second of one DE generation (one batch call).

    ``quick``: the paper's two-gain problem on the nominal scenario (10 s episodes, a
    population of 30).  Otherwise also the 15-gain SMC + IRC problem on 16 realistic seeds
    (population 105 x 16 seeds).
    """
    from .solvers import _plan_de

    out = {}
    cases = [("nominal_2gain", dict(params="wn,zeta", scenario="nominal"), 30)]
    if not quick:
        cases.append(("realistic_15gain_16seeds", dict(params="all", scenario="realistic", n_seeds=16),
                      max(5, _plan_de(15, 2000)[0] * 15)))
    for name, kw, pop in cases:
        p = TuningProblem("smc_irc", **kw)
        rng = np.random.default_rng(0)
        p.evaluate_arrays(p.table3_array)          # compile / warm the draw cache
        u = rng.uniform(-1, 1, (pop, p.dim))
        t0 = time.perf_counter()
        p.evaluate(u)
        wall = time.perf_counter() - t0
        out[f"{name}_evaluations_per_s"] = p.evaluations / wall
        out[f"{name}_generation_s"] = wall
    out["evaluations_per_s"] = out["nominal_2gain_evaluations_per_s"]
    return out
