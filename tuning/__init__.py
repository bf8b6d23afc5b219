"""Gain tuning with scipy: the paper's minimum-chattering problem, every gain of every controller,
robust variants over scenario seeds, and CI-RMSE Pareto fronts (epsilon-constraint method).

>>> from tuning import TuningProblem, solve_de
>>> p = TuningProblem("smc_irc", "wn,zeta", rmse_max=1.0, duration=2.0)
>>> r = solve_de(p, budget=200, seed=0)
>>> r.feasible
True
"""

from __future__ import annotations

from .problem import AGGREGATES, OBJECTIVES, TuningProblem, scenario_seeds
from .solvers import grid_scan, polish, result_dict, solve_de, solve_local

__all__ = ["TuningProblem", "solve_de", "solve_local", "polish", "grid_scan", "result_dict",
           "scenario_seeds", "OBJECTIVES", "AGGREGATES"]
