"""The chattering-reduction benchmark: every controller tuned the same way, evaluated held out.

For each controller (the registry's, plus plug-ins): every gain, one coordinate per joint
(:class:`~exo_gym.control.gainspace.GainSpace` ``params="all"``), is tuned by
:func:`tuning.solvers.solve_de` (differential evolution, then SLSQP) with the same episode budget
and one objective, then evaluated, with its tuned and its default gains, on held-out scenario
seeds it never saw.

The objective is one J for every controller::

    J = sum_j RMSE_j / RMSE0_j + sum_j CI_j / CI0_j          (w_rmse = 1, w_ci = 1, w_en = 0)

with the scales ``RMSE0, CI0`` (and EN0) of **classical SMC at Table 3 gains on this scenario's
tuning seeds** (mean over its completed episodes), so that J is comparable across controllers
and SMC at Table 3 scores about 6 there (3 joints x 2 terms).  A failed episode scores
:func:`exo_gym.sim.objective.failure_penalty` (10 x the larger of 6 and SMC's mean J there).
No RMSE bound is imposed (J carries the tracking); failed episodes make a candidate infeasible.

The nominal scenario is deterministic: it is tuned and evaluated on its one episode.

:func:`run_benchmark` returns a JSON-ready dict; :mod:`exo_gym.analysis.benchmark` writes its
leaderboard and figures.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from exo_gym.control.registry import get_controller, make_gains
from exo_gym.sim import limits
from exo_gym.sim.config import SimConfig
from exo_gym.sim.objective import FAIL_FACTOR, Objective, Scales, Weights, failure_penalty
from exo_gym.sim.stats import CVAR_ALPHA, scenario_seeds

from .problem import TuningProblem
from .solvers import check_budget, min_candidates, solve_de

__all__ = ["WEIGHTS", "DEFAULT_BUDGET", "default_seeds", "default_held_out", "BenchmarkObjective",
           "benchmark_objective", "plan_episodes", "check_size", "check_settings", "run_benchmark"]

#: Weights of J in the benchmark (RMSE and CI, equally; energy not scored).
WEIGHTS = Weights(w_rmse=1.0, w_ci=1.0, w_en=0.0)
#: Default tuning budget per controller, in episodes (candidates x tuning seeds), for 1 seed.
DEFAULT_BUDGET = 2000


def default_seeds(scenario_name: str) -> int:
    """Tuning seeds: 1 on the deterministic nominal scenario, 8 otherwise."""
    return 1 if scenario_name == "nominal" else 8


def default_held_out(scenario_name: str) -> int:
    """Held-out seeds: none on nominal (its one episode is the evaluation), 32 otherwise."""
    return 0 if scenario_name == "nominal" else 32


class BenchmarkObjective:
    """J with the benchmark's common scales, and the tuning problem that uses it."""

    def __init__(self, objective: Objective, smc_table3: dict) -> None:
        self.objective = objective
        self.smc_table3 = smc_table3

    def describe(self) -> dict:
        sc = self.objective.scales
        return {"definition": "sum_j RMSE_j / RMSE0_j + sum_j CI_j / CI0_j (w_rmse 1, w_ci 1, w_en 0); "
                              "RMSE0, CI0: classical SMC at Table 3 gains on the tuning seeds",
                "weights": {"w_rmse": WEIGHTS.w_rmse, "w_ci": WEIGHTS.w_ci, "w_en": WEIGHTS.w_en},
                "scales": {"rmse_deg": list(sc.rmse_deg), "chattering_index": list(sc.chattering_index),
                           "control_energy": list(sc.control_energy)},
                "failure_score": self.objective.penalty, "fail_factor": FAIL_FACTOR,
                "smc_table3_tuning_seeds": self.smc_table3}


def benchmark_objective(scenario, seeds: list, **sim) -> BenchmarkObjective:
    """The common J: scales and failure score from SMC at Table 3 on the tuning ``seeds``."""
    cfg = SimConfig(controller="smc", scenario=scenario, **sim)
    _, garr = cfg.gains_array(None)
    m = cfg.run_batch(np.broadcast_to(garr, (len(seeds), *garr.shape)), list(seeds)).metrics
    ok = ~np.asarray(m.failed, dtype=bool)
    if not ok.any():
        raise ValueError(f"SMC at Table 3 fails on every tuning seed of {cfg.scenario.name}: no scales "
                         "for J (use more --seeds)")
    scales = Scales(tuple(m.rmse_deg[ok].mean(axis=0).tolist()),
                    tuple(m.chattering_index[ok].mean(axis=0).tolist()),
                    tuple(m.control_energy[ok].mean(axis=0).tolist()), cfg.n_steps)
    obj = Objective(scales, WEIGHTS)
    per = obj.terms(m.rmse_deg, m.chattering_index, m.control_energy) @ np.array(
        [WEIGHTS.w_rmse, WEIGHTS.w_ci, WEIGHTS.w_en])
    penalty = failure_penalty(WEIGHTS.table3_value, per, m.failed)
    obj = Objective(scales, WEIGHTS, penalty)
    info = {"episodes": len(seeds), "failure_rate": float(np.mean(m.failed)),
            "J_mean_completed": float(np.mean(per[ok]))}
    return BenchmarkObjective(obj, info)


def _problem(ctrl: str, scenario, budget: int, n_seeds: int, n_held: int, seed: int, bench,
             sim) -> TuningProblem:
    """The controller's tuning problem with the benchmark's J (scales common to every controller)."""
    return TuningProblem(ctrl, "all", scenario=scenario, n_seeds=n_seeds, seed=seed,
                         n_held_out=max(1, n_held), objective="j", weights=WEIGHTS, rmse_max=None,
                         reserve=budget, reward=bench.objective, **sim)


def plan_episodes(n_controllers: int, budget: int, n_seeds: int, n_held: int) -> int:
    """Every episode the benchmark runs: the scales (SMC at Table 3 on the tuning seeds), per
    controller its tuning budget, its default gains on the tuning seeds and both gain sets on
    the evaluation seeds (the held-out ones, or the nominal episode)."""
    evaluation = max(1, n_held)
    return n_seeds + n_controllers * (budget + 2 * n_seeds + 2 * evaluation)


def check_size(cfg: SimConfig, n_controllers: int, budget: int, n_seeds: int, n_held: int) -> None:
    """Refuse, before any seed or episode, a benchmark over the limits of :mod:`exo_gym.sim.limits`:
    the RK4 steps of every episode it runs (:func:`plan_episodes`), and the arrays of its largest
    single batch (the episodes run one after another do not hold memory together; the tuner's
    populations are split by :class:`~tuning.problem.TuningProblem` into batches it checks)."""
    what = f"the benchmark ({n_controllers} controllers x {budget} tuning episodes)"
    limits.check_work(plan_episodes(n_controllers, budget, n_seeds, n_held), cfg.n_steps, cfg.substeps, what)
    cfg.check_size(max(n_seeds, 2 * max(1, n_held)), what=f"{what}, its largest batch")


def check_settings(controllers, scenario_name: str, budget: int, n_seeds: int, n_held: int) -> None:
    """Refuse settings that cannot run (one line naming the option)."""
    if not controllers:
        raise ValueError("--controllers: no controller to benchmark")
    if scenario_name == "nominal" and n_seeds != 1:
        raise ValueError(f"--seeds: the nominal scenario is deterministic; tune it on 1 seed, got {n_seeds}")
    if scenario_name == "nominal" and n_held:
        raise ValueError(f"--held-out: the nominal scenario is deterministic (its one episode is the "
                         f"evaluation); give 0, got {n_held}")
    if scenario_name != "nominal" and n_held < 1:
        raise ValueError("--held-out: give at least 1 held-out seed")
    check_budget(budget, n_seeds, min_candidates(1, "de"), "--budget")


def _evaluate(cfg: SimConfig, objective: Objective, garrs: dict, seeds: list) -> dict:
    """Held-out summaries of named gain arrays on ``seeds`` (one batch call)."""
    from exo_gym.analysis.benchmark import episode_summary

    names = list(garrs)
    n = len(seeds)
    stack = np.concatenate([np.repeat(np.asarray(garrs[k], dtype=float)[None], n, axis=0) for k in names])
    m = cfg.run_batch(stack, list(seeds) * len(names)).metrics
    j = np.asarray(objective.value_of(m), dtype=float)
    return {k: episode_summary(m[i * n:(i + 1) * n], j[i * n:(i + 1) * n]) for i, k in enumerate(names)}


def run_benchmark(controllers, scenario="nominal", *, budget: int | None = None, n_seeds: int | None = None,
                  n_held_out: int | None = None, seed: int = 0, progress: Callable[[str], None] | None = None,
                  ticks: Callable[[int, str], None] | None = None, **sim) -> tuple[dict, dict]:
    """Tune and evaluate ``controllers`` on ``scenario``.

    Parameters
    ----------
    controllers : sequence of str
        Registered controller names.
    scenario : preset name, JSON path or Scenario
    budget : int, optional
        Tuning episodes per controller (candidates x tuning seeds); default
        :data:`DEFAULT_BUDGET` x tuning seeds.
    n_seeds, n_held_out : int, optional
        Tuning and held-out seeds (:func:`default_seeds`, :func:`default_held_out`).
    seed : int
        Selects the scenario seeds and seeds differential evolution (the same for every controller).
    progress : callable, optional
        Called with a line of text after each stage.
    ticks : callable, optional
        Called as ``ticks(n, stage)`` with the episodes run since its last call (of the
        :func:`plan_episodes` total) and what runs now, after every generation of the tuner
        (for a progress bar).
    **sim
        :class:`~exo_gym.sim.config.SimConfig` settings (duration, dt, ...).

    Returns
    -------
    result, timing : dict
        The JSON-ready result (a function of the inputs only) and the wall times.
    """
    say = progress or (lambda _line: None)
    tick = ticks or (lambda _n, _stage: None)
    controllers = list(controllers)
    for c in controllers:
        get_controller(c)
    base_cfg = SimConfig(controller=controllers[0], scenario=scenario, **sim)
    sc_name = base_cfg.scenario.name
    nominal = base_cfg.scenario.is_nominal
    n_seeds = default_seeds("nominal" if nominal else sc_name) if n_seeds is None else n_seeds
    n_held = (default_held_out("nominal" if nominal else sc_name) if n_held_out is None else n_held_out)
    budget = DEFAULT_BUDGET * n_seeds if budget is None else budget
    check_settings(controllers, "nominal" if nominal else sc_name, budget, n_seeds, n_held)
    seed = limits.check_seed(seed, "--seed")
    total = plan_episodes(len(controllers), budget, n_seeds, n_held)
    check_size(base_cfg, len(controllers), budget, n_seeds, n_held)
    t_start = time.perf_counter()
    timing: dict = {"controllers": {}}
    if nominal:
        tune_seeds, held = [None], [None]
    else:
        tune_seeds, held = scenario_seeds(seed, n_seeds, n_held)
    tick(0, "J scales")
    bench = benchmark_objective(scenario, tune_seeds, **sim)
    tick(len(tune_seeds), "J scales")
    timing["scales_s"] = time.perf_counter() - t_start
    say(f"J scales: SMC at Table 3 on {len(tune_seeds)} tuning seed(s); failure score "
        f"{bench.objective.penalty:.4g}")
    out_ctrl = {}
    for ctrl in controllers:
        t0 = time.perf_counter()
        problem = _problem(ctrl, scenario, budget, n_seeds, n_held, seed, bench, sim)
        if not nominal and (problem.seeds != tune_seeds or problem.held_out_seeds != held):
            raise RuntimeError("tuning problem drew other seeds than the benchmark")   # one rule for both
        ran = [0]       # episodes of this controller's tuning reported so far

        def on_generation(rec, ctrl=ctrl, ran=ran):
            tick(rec["evaluations"] - ran[0], f"{ctrl}: tuning")
            ran[0] = rec["evaluations"]

        tick(0, f"{ctrl}: tuning")
        res = solve_de(problem, budget=budget, seed=seed, progress=on_generation)
        tick(res.evaluations - ran[0], f"{ctrl}: held-out evaluation")
        t_tune = time.perf_counter() - t0
        default_arr = make_gains(ctrl).to_array()
        default_ev = problem.evaluate_arrays(default_arr[None])
        tuned = res.gains
        t1 = time.perf_counter()
        held_ev = _evaluate(problem.config, bench.objective,
                            {"tuned": res.gains_array, "default": default_arr}, held)
        t_eval = time.perf_counter() - t1
        tick(2 * n_seeds + 2 * max(1, n_held), f"{ctrl}: done")
        out_ctrl[ctrl] = {
            "label": get_controller(ctrl).label, "free": list(problem.labels),
            "bounds": {k: list(v) for k, v in problem.space.bounds.items()},
            "tuned_gains": tuned.to_dict(), "default_gains": make_gains(ctrl).to_dict(),
            "tuning": {"evaluations": res.evaluations, "feasible": res.feasible,
                       "J_tuned": res.objective, "J_default": float(default_ev.objective[0]),
                       "failure_rate_tuned": float(res.evaluation.fail_rate[0]),
                       "failure_rate_default": float(default_ev.fail_rate[0]),
                       "generations": res.details.get("de", {}).get("generations"),
                       "message": res.message},
            "design": (get_controller(ctrl).design_report(tuned, problem.config.dt, problem.config.irc_method)
                       if get_controller(ctrl).design_report is not None else {}),
            "held_out": held_ev}
        timing["controllers"][ctrl] = {"tune_s": t_tune, "evaluate_s": t_eval,
                                       "tuning_episodes": res.evaluations}
        jt, jd = held_ev["tuned"]["J"]["mean"], held_ev["default"]["J"]["mean"]
        say(f"{ctrl}: tuned J {res.objective:.4g} (default {default_ev.objective[0]:.4g}) on the tuning set; "
            f"held out {jt:.4g} (default {jd:.4g}); {res.evaluations} episodes, {t_tune:.0f} s")
    timing["total_s"] = time.perf_counter() - t_start
    settings = {
        "scenario": sc_name, "controllers": controllers, "budget": budget, "n_seeds": n_seeds,
        "n_held_out": n_held, "seed": seed, "tuning_seeds": [s for s in tune_seeds if s is not None],
        "held_out_seeds": [s for s in held if s is not None],
        "tuning_seeds_text": "the nominal episode" if nominal else f"{n_seeds} tuning seeds",
        "evaluation": ("the nominal scenario's one episode (deterministic: nothing to hold out)" if nominal
                       else f"{n_held} held-out seeds never used in tuning"),
        "objective": bench.describe(), "cvar_alpha": CVAR_ALPHA, "params": "all (per joint)",
        "solver": "differential evolution + SLSQP polish (tuning.solvers.solve_de), Table 3 / default "
                  "gains in the initial population",
        "sim": {**base_cfg.settings(), "controller": None}, "hf_cutoff_hz": base_cfg.hf_cutoff_hz,
        "planned_episodes": total}
    return {"settings": settings, "controllers": out_ctrl}, timing
