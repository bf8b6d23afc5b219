"""The chattering-reduction benchmark: every controller tuned the same way, ranked on a test pool.

For each controller (the registry's, plus plug-ins): every gain, one coordinate per joint
(:class:`~exo_gym.control.gainspace.GainSpace` ``params="all"``), is tuned by
:func:`tuning.solvers.solve_de` (differential evolution, then SLSQP) with the same episode budget
and one objective, once per **tuner seed** (DE's seed varied, the scenario pools fixed), then
evaluated, with its default gains beside, on scenario seeds it never saw.

Three disjoint pools of scenario seeds (:func:`~exo_gym.sim.stats.scenario_seeds`,
:func:`~tuning.problem.selection_seeds`):

* **tuning**: DE's objective and the polish (the tuner picks its best point on these);
* **selection**: the one choice made after tuning, which tuner seed's gains are written to
  ``gains/<controller>.json``;
* **test**: every reported number; nothing is chosen on it.

Each row's score is the interquartile mean of J over (tuner seeds x test episodes) with its 95 %
stratified-bootstrap interval (:func:`~exo_gym.sim.stats.interval_estimate`, rliable's
definition: the tuner seeds are the runs, the test episodes the tasks), beside the spread (min
and max over tuner seeds of their mean test J); rows whose intervals overlap tie
(:func:`~exo_gym.sim.stats.intervals_overlap`).

The objective is one J for every controller::

    J = sum_j RMSE_j / RMSE0_j + sum_j CI_j / CI0_j          (w_rmse = 1, w_ci = 1, w_en = 0)

with the scales ``RMSE0, CI0`` (and EN0) of **classical SMC at Table 3 gains on this scenario's
tuning seeds** (mean over its completed episodes), so that J is comparable across controllers
and SMC at Table 3 scores about 6 there (3 joints x 2 terms).  A failed episode scores
:func:`exo_gym.sim.objective.failure_penalty` (10 x the larger of 6 and SMC's mean J there).
No RMSE bound is imposed (J carries the tracking); failed episodes make a candidate infeasible.

The nominal scenario is deterministic: its one episode is the tuning, selection and test
episode alike, so there the interval is over tuner seeds only and the pick of the written gains
is by tuning J.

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
from exo_gym.sim.stats import (
    BOOTSTRAP_REPS,
    CVAR_ALPHA,
    interval_estimate,
    iqm,
    probability_of_improvement,
    scenario_seeds,
)

from .problem import TuningProblem, selection_seeds
from .solvers import check_budget, min_candidates, solve_de

__all__ = ["WEIGHTS", "SIZES", "default_sizes", "default_seeds", "default_held_out", "tuner_seed_values",
           "BenchmarkObjective", "benchmark_objective", "plan_episodes", "check_size", "check_settings",
           "run_benchmark"]

#: Weights of J in the benchmark (RMSE and CI, equally; energy not scored).
WEIGHTS = Weights(w_rmse=1.0, w_ci=1.0, w_en=0.0)
#: The two sizes: the default one (sized so that ``--scenario realistic`` runs in about 10 min on
#: 2 cores) and ``--full``.  ``candidates`` are gain sets per tuning seed and tuner seed (the
#: budget is candidates x tuning seeds); the nominal scenario has 1 tuning seed and no pools.
SIZES = {
    "default": {"candidates": {"nominal": 1000, "other": 300}, "n_seeds": 4, "n_select": 8,
                "n_held_out": 32, "tuner_seeds": 3},
    "full": {"candidates": {"nominal": 2000, "other": 2000}, "n_seeds": 8, "n_select": 16,
             "n_held_out": 32, "tuner_seeds": 3},
}


def default_sizes(scenario_name: str, full: bool = False) -> dict:
    """``n_seeds, n_select, n_held_out, tuner_seeds, budget`` of a benchmark on ``scenario_name``
    (the default size, or ``full``): on nominal 1 tuning seed and no selection or test pool."""
    size = SIZES["full" if full else "default"]
    nominal = scenario_name == "nominal"
    n_seeds = 1 if nominal else size["n_seeds"]
    return {"n_seeds": n_seeds, "n_select": 0 if nominal else size["n_select"],
            "n_held_out": 0 if nominal else size["n_held_out"], "tuner_seeds": size["tuner_seeds"],
            "budget": size["candidates"]["nominal" if nominal else "other"] * n_seeds}


def default_seeds(scenario_name: str, full: bool = False) -> int:
    """Tuning seeds: 1 on the deterministic nominal scenario, else :data:`SIZES`'s."""
    return default_sizes(scenario_name, full)["n_seeds"]


def default_held_out(scenario_name: str, full: bool = False) -> int:
    """Test seeds: none on nominal (its one episode is the evaluation), else :data:`SIZES`'s."""
    return default_sizes(scenario_name, full)["n_held_out"]


def tuner_seed_values(seed: int, n: int) -> list[int]:
    """DE's seeds of the ``n`` tuner seeds of ``--seed seed``: a fourth stream of
    ``SeedSequence(seed)`` (the scenario pools take the first three), so they never move a pool."""
    return [int(v) for v in np.random.SeedSequence(seed).spawn(4)[3].generate_state(n)]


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


def plan_episodes(n_controllers: int, budget: int, n_seeds: int, n_held: int, tuner_seeds: int = 1,
                  n_select: int = 0) -> int:
    """Every episode the benchmark runs at most: the scales (SMC at Table 3 on the tuning seeds),
    per controller and tuner seed its tuning budget, per controller its default gains on the
    tuning seeds, every tuner seed's gains on the selection pool, and those and the default gains
    on the test pool (the nominal episode).  A tuner that stops under its budget runs fewer: the
    benchmark's ``ticks`` then says how many fewer (``skipped``), so the bar's total ends exact."""
    test = max(1, n_held)
    return n_seeds + n_controllers * (tuner_seeds * budget + n_seeds + tuner_seeds * n_select
                                      + (tuner_seeds + 1) * test)


def check_size(cfg: SimConfig, n_controllers: int, budget: int, n_seeds: int, n_held: int,
               tuner_seeds: int = 1, n_select: int = 0) -> None:
    """Refuse, before any seed or episode, a benchmark over the limits of :mod:`exo_gym.sim.limits`:
    the RK4 steps of every episode it runs (:func:`plan_episodes`), and the arrays of its largest
    single batch (the episodes run one after another do not hold memory together; the tuner's
    populations are split by :class:`~tuning.problem.TuningProblem` into batches it checks)."""
    what = (f"the benchmark ({n_controllers} controllers x {tuner_seeds} tuner seeds x {budget} tuning "
            "episodes)")
    limits.check_work(plan_episodes(n_controllers, budget, n_seeds, n_held, tuner_seeds, n_select),
                      cfg.n_steps, cfg.substeps, what)
    cfg.check_size(max(n_seeds, tuner_seeds * n_select, (tuner_seeds + 1) * max(1, n_held)),
                   what=f"{what}, its largest batch")


def check_settings(controllers, scenario_name: str, budget: int, n_seeds: int, n_held: int,
                   tuner_seeds: int = 3, n_select: int = 0) -> None:
    """Refuse settings that cannot run (one line naming the option)."""
    if not controllers:
        raise ValueError("--controllers: no controller to benchmark")
    if scenario_name == "nominal" and n_seeds != 1:
        raise ValueError(f"--seeds: the nominal scenario is deterministic; tune it on 1 seed, got {n_seeds}")
    if scenario_name == "nominal" and n_held:
        raise ValueError(f"--held-out: the nominal scenario is deterministic (its one episode is the "
                         f"evaluation); give 0, got {n_held}")
    if scenario_name == "nominal" and n_select:
        raise ValueError(f"--select: the nominal scenario is deterministic (its one episode is the "
                         f"selection); give 0, got {n_select}")
    if scenario_name != "nominal" and n_held < 1:
        raise ValueError("--held-out: give at least 1 held-out seed")
    if scenario_name != "nominal" and n_select < 1:
        raise ValueError("--select: give at least 1 selection seed")
    limits.check_count(tuner_seeds, "--tuner-seeds (the interval is over tuner seeds)", 2, 1000)
    check_budget(budget, n_seeds, min_candidates(1, "de"), "--budget")


def _evaluate(cfg: SimConfig, objective: Objective, garrs: dict, seeds: list,
              pooled: int = 0) -> tuple[dict, dict]:
    """Summaries and per-episode J of named gain arrays on ``seeds`` (one batch call); with
    ``pooled`` > 0, also ``"pooled"``: the summary over the episodes of the first ``pooled`` sets."""
    from exo_gym.analysis.benchmark import episode_summary

    names = list(garrs)
    n = len(seeds)
    stack = np.concatenate([np.repeat(np.asarray(garrs[k], dtype=float)[None], n, axis=0) for k in names])
    m = cfg.run_batch(stack, list(seeds) * len(names)).metrics
    j = np.asarray(objective.value_of(m), dtype=float)
    sl = {k: slice(i * n, (i + 1) * n) for i, k in enumerate(names)}
    out = {k: episode_summary(m[sl[k]], j[sl[k]]) for k in names}
    if pooled:
        out["pooled"] = episode_summary(m[:pooled * n], j[:pooled * n])
    return out, {k: j[sl[k]] for k in names}


def estimate(scores, seed: int) -> dict:
    """IQM of J over a (runs, episodes) matrix, its 95 % stratified-bootstrap interval, and the
    spread (min and max over runs of each run's own IQM over the episodes)."""
    scores = np.atleast_2d(np.asarray(scores, dtype=float))
    point, low, high = interval_estimate(iqm, scores, reps=BOOTSTRAP_REPS, seed=seed)
    per_run = np.array([float(iqm(row[None])) for row in scores])
    return {"iqm": point, "low": low, "high": high, "run_iqms": per_run.tolist(),
            "spread": [float(per_run.min()), float(per_run.max())], "runs": int(scores.shape[0]),
            "episodes": int(scores.shape[1])}


def _tune_controller(ctrl, scenario, pools: dict, sizes: dict, seed: int, bench, sim, tick) -> dict:
    """One controller: tuned once per tuner seed, the pick on the selection pool, every tuner
    seed's gains and the default ones on the test pool."""
    budget, n_seeds, n_held = sizes["budget"], sizes["n_seeds"], sizes["n_held_out"]
    runs, problem = [], None
    t0 = time.perf_counter()
    for k, de_seed in enumerate(pools["de_seeds"]):
        # a fresh problem per tuner seed: independent runs (no cache shared), the same pools
        problem = _problem(ctrl, scenario, budget, n_seeds, n_held, seed, bench, sim)
        drawn = (problem.seeds, problem.held_out_seeds)
        if not problem.nominal and drawn != (pools["tune"], pools["test"]):
            raise RuntimeError("tuning problem drew other seeds than the benchmark")   # one rule for both
        ran = [0]       # episodes of this run reported so far
        stage = f"{ctrl} {k + 1}/{len(pools['de_seeds'])}"

        def on_generation(rec, stage=stage, ran=ran):
            best = "" if rec["best"] is None else f": best J {rec['best']:.4g}"
            tick(rec["evaluations"] - ran[0], f"{stage}{best}")
            ran[0] = rec["evaluations"]

        tick(0, f"{stage}: tuning")
        res = solve_de(problem, budget=budget, seed=de_seed, progress=on_generation)
        tick(res.evaluations - ran[0], f"{stage}: best J {res.objective:.4g}", budget - res.evaluations)
        runs.append({"de_seed": de_seed, "result": res})
    t_tune = time.perf_counter() - t0
    default_arr = make_gains(ctrl).to_array()
    default_ev = problem.evaluate_arrays(default_arr[None])
    tick(n_seeds, f"{ctrl}: selection and test")
    t1 = time.perf_counter()
    tuned = {f"tuned_{k}": r["result"].gains_array for k, r in enumerate(runs)}
    if pools["select"]:
        _, j_sel = _evaluate(problem.config, bench.objective, tuned, pools["select"])
        sel_j = [float(np.mean(j_sel[f"tuned_{k}"])) for k in range(len(runs))]
        tick(len(runs) * len(pools["select"]), f"{ctrl}: test")
    else:       # nominal: the one episode is the tuning episode too
        sel_j = [float(r["result"].objective) for r in runs]
    pick = int(np.argmin(sel_j))
    test_sets = {**tuned, "default": default_arr}
    summaries, j_test = _evaluate(problem.config, bench.objective, test_sets, pools["test"], len(runs))
    tick(len(test_sets) * len(pools["test"]), f"{ctrl}: done")
    tuned_scores = np.stack([j_test[f"tuned_{k}"] for k in range(len(runs))])
    default_scores = j_test["default"][None]
    est_seed = int(tuner_seed_values(seed, 1)[0])
    p_imp = interval_estimate(lambda x, y: probability_of_improvement(x, y, better="lower"),
                              tuned_scores, default_scores, reps=BOOTSTRAP_REPS, seed=est_seed)
    cfg = problem.config
    res_pick = runs[pick]["result"]
    spec = get_controller(ctrl)
    return {
        "label": spec.label, "free": list(problem.labels),
        "bounds": {k: list(v) for k, v in problem.space.bounds.items()},
        "tuned_gains": res_pick.gains.to_dict(), "default_gains": make_gains(ctrl).to_dict(),
        "selected_run": pick,
        "runs": [{"de_seed": r["de_seed"], "evaluations": r["result"].evaluations,
                  "feasible": r["result"].feasible, "J_tuning": float(r["result"].objective),
                  "J_selection": sel_j[k], "J_test_mean": float(np.mean(j_test[f"tuned_{k}"])),
                  "generations": r["result"].details.get("de", {}).get("generations"),
                  "message": r["result"].message, "gains": r["result"].gains.to_dict(),
                  "test": summaries[f"tuned_{k}"]} for k, r in enumerate(runs)],
        "tuning": {"evaluations": sum(r["result"].evaluations for r in runs),
                   "J_tuned": float(res_pick.objective), "J_default": float(default_ev.objective[0]),
                   "failure_rate_tuned": float(res_pick.evaluation.fail_rate[0]),
                   "failure_rate_default": float(default_ev.fail_rate[0])},
        "design": (spec.design_report(res_pick.gains, cfg.dt, cfg.irc_method)
                   if spec.design_report is not None else {}),
        "held_out": {"tuned": summaries["pooled"],
                     "selected": summaries[f"tuned_{pick}"], "default": summaries["default"]},
        "test_J": {"tuned": tuned_scores.tolist(), "default": default_scores.tolist()},
        "estimate": {"tuned": estimate(tuned_scores, est_seed),
                     "default": estimate(default_scores, est_seed)},
        "probability_of_improvement": {"point": p_imp[0], "low": p_imp[1], "high": p_imp[2]},
        "_timing": {"tune_s": t_tune, "evaluate_s": time.perf_counter() - t1,
                    "tuning_episodes": sum(r["result"].evaluations for r in runs)}}


def resolve_sizes(scenario_name: str, *, full: bool = False, budget=None, n_seeds=None, n_held_out=None,
                  n_select=None, tuner_seeds=None) -> dict:
    """The sizes of a run: the given ones over :func:`default_sizes` (``full`` or not); the budget's
    default follows the tuning seeds (candidates x seeds)."""
    d = default_sizes(scenario_name, full)
    given = {"n_seeds": n_seeds, "n_held_out": n_held_out, "n_select": n_select, "tuner_seeds": tuner_seeds}
    out = {k: d[k] if v is None else v for k, v in given.items()}
    per_seed = d["budget"] // d["n_seeds"]
    out["budget"] = per_seed * out["n_seeds"] if budget is None else budget
    return out


def _settings(sc_name, nominal, controllers, sizes, seed, pools, bench, base_cfg, total) -> dict:
    t, sel, test = sizes["tuner_seeds"], len(pools["select"]), sizes["n_held_out"]
    return {
        "scenario": sc_name, "controllers": controllers, "budget": sizes["budget"],
        "n_seeds": sizes["n_seeds"],
        "n_held_out": test, "n_select": sizes["n_select"], "tuner_seeds": t, "de_seeds": pools["de_seeds"],
        "seed": seed, "tuning_seeds": [s for s in pools["tune"] if s is not None],
        "selection_seeds": list(pools["select"]),
        "held_out_seeds": [s for s in pools["test"] if s is not None],
        "tuning_seeds_text": "the nominal episode" if nominal else f"{sizes['n_seeds']} tuning seeds",
        "evaluation": ("the nominal scenario's one episode (deterministic: nothing to hold out)" if nominal
                       else f"a test pool of {test} seeds, disjoint from the {sizes['n_seeds']} tuning and "
                            f"{sel} selection seeds"),
        "budget_per_side": {"per_controller_and_tuner_seed": sizes["budget"],
                            "per_controller": t * sizes["budget"],
                            "all_controllers": len(controllers) * t * sizes["budget"]},
        "objective": bench.describe(), "cvar_alpha": CVAR_ALPHA, "params": "all (per joint)",
        "solver": "differential evolution + SLSQP polish (tuning.solvers.solve_de), Table 3 / default "
                  "gains in the initial population",
        "interval": f"IQM over (tuner seeds x test episodes), 95 % stratified bootstrap over tuner seeds "
                    f"({BOOTSTRAP_REPS} resamples); rows tie when their intervals overlap",
        "sim": {**base_cfg.settings(), "controller": None}, "hf_cutoff_hz": base_cfg.hf_cutoff_hz,
        "planned_episodes": total}


def run_benchmark(controllers, scenario="nominal", *, budget: int | None = None, n_seeds: int | None = None,
                  n_held_out: int | None = None, n_select: int | None = None, tuner_seeds: int | None = None,
                  full: bool = False, seed: int = 0, progress: Callable[[str], None] | None = None,
                  ticks: Callable[..., None] | None = None, **sim) -> tuple[dict, dict]:
    """Tune and evaluate ``controllers`` on ``scenario``.

    Parameters
    ----------
    controllers : sequence of str
        Registered controller names.
    scenario : preset name, JSON path or Scenario
    budget : int, optional
        Tuning episodes per controller and tuner seed (candidates x tuning seeds).
    n_seeds, n_select, n_held_out : int, optional
        Tuning, selection and test (held-out) pool sizes.
    tuner_seeds : int, optional
        Tuning runs per controller, DE seeded differently (:func:`tuner_seed_values`), same pools.
    full : bool
        Take the unset sizes from :data:`SIZES` ``"full"`` instead of ``"default"``.
    seed : int
        Selects the scenario pools and DE's seeds (the same for every controller).
    progress : callable, optional
        Called with a line of text after each stage.
    ticks : callable, optional
        Called as ``ticks(n, stage, skipped=0)`` with the episodes run since its last call (of the
        :func:`plan_episodes` total), what runs now (with the best J so far), and the planned
        episodes a tuner that stopped early will not run (subtract them from the total).
    **sim
        :class:`~exo_gym.sim.config.SimConfig` settings (duration, dt, ...).

    Returns
    -------
    result, timing : dict
        The JSON-ready result (a function of the inputs only) and the wall times.
    """
    say = progress or (lambda _line: None)
    tick = ticks or (lambda _n, _stage, _skipped=0: None)
    controllers = list(controllers)
    for c in controllers:
        get_controller(c)
    base_cfg = SimConfig(controller=controllers[0], scenario=scenario, **sim)
    nominal = base_cfg.scenario.is_nominal
    sc_name = base_cfg.scenario.name
    kind = "nominal" if nominal else sc_name
    sizes = resolve_sizes(kind, full=full, budget=budget, n_seeds=n_seeds, n_held_out=n_held_out,
                          n_select=n_select, tuner_seeds=tuner_seeds)
    check_settings(controllers, kind, sizes["budget"], sizes["n_seeds"], sizes["n_held_out"],
                   sizes["tuner_seeds"], sizes["n_select"])
    seed = limits.check_seed(seed, "--seed")
    plan = (len(controllers), sizes["budget"], sizes["n_seeds"], sizes["n_held_out"], sizes["tuner_seeds"],
            sizes["n_select"])
    total = plan_episodes(*plan)
    check_size(base_cfg, *plan)
    t_start = time.perf_counter()
    timing: dict = {"controllers": {}}
    if nominal:
        pools = {"tune": [None], "select": [], "test": [None]}
    else:
        tune, test = scenario_seeds(seed, sizes["n_seeds"], sizes["n_held_out"])
        pools = {"tune": tune, "test": test, "select": selection_seeds(seed, sizes["n_select"], tune + test)}
    pools["de_seeds"] = tuner_seed_values(seed, sizes["tuner_seeds"])

    tick(0, "J scales")
    bench = benchmark_objective(scenario, pools["tune"], **sim)
    tick(len(pools["tune"]), "J scales")
    timing["scales_s"] = time.perf_counter() - t_start
    say(f"J scales: SMC at Table 3 on {len(pools['tune'])} tuning seed(s); failure score "
        f"{bench.objective.penalty:.4g}")
    out_ctrl = {}
    for ctrl in controllers:
        d = _tune_controller(ctrl, scenario, pools, sizes, seed, bench, sim, tick)
        timing["controllers"][ctrl] = d.pop("_timing")
        out_ctrl[ctrl] = d
        e = d["estimate"]
        say(f"{ctrl}: test IQM J {e['tuned']['iqm']:.4g} [{e['tuned']['low']:.4g}, {e['tuned']['high']:.4g}] "
            f"over {sizes['tuner_seeds']} tuner seeds (default {e['default']['iqm']:.4g}); "
            f"{d['tuning']['evaluations']} tuning episodes, {timing['controllers'][ctrl]['tune_s']:.0f} s")
    timing["total_s"] = time.perf_counter() - t_start
    settings = _settings(sc_name, nominal, controllers, sizes, seed, pools, bench, base_cfg, total)
    return {"settings": settings, "controllers": out_ctrl}, timing
