"""Speed of the tuner: episodes per second of one differential-evolution generation.

The ``tuning`` section of ``exo-gym bench`` (collected by :mod:`exo_gym.cli.bench` from ``benchmarks/``).
"""

from __future__ import annotations

import time

import numpy as np

from tuning.problem import TuningProblem

__all__ = ["bench_tuning"]


def bench_tuning(quick: bool = True) -> dict:
    """Episodes per second of one DE generation (one batch call).

    ``quick``: the paper's two-gain problem on the nominal scenario (10 s episodes, a
    population of 30).  Otherwise also the 15-gain SMC + IRC problem on 16 realistic seeds
    (population 105 x 16 seeds).
    """
    from tuning.solvers import _plan_de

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
