"""``exo-gym tune`` and ``exo-gym pareto``.

Results go to ``runs/tune-<controller>-<params>-<scenario>-<seed>[-grid|-local][-j|-energy]/``
(``result.json`` with a re-run ``command``, ``convergence.png``, ``heatmap.png`` for a grid) and
``runs/pareto-<controllers>-<scenario>-<seed>/`` (``pareto.json``, ``front.csv``, ``front.png``,
``checkpoint.json``), or ``--out``.  Without ``--json`` the command prints Markdown tables.

Order of a command: parse and validate the options, build the problem(s) and check the total
episodes against :mod:`exo_gym.sim.limits` (no seed drawn yet), check the output folder
(:func:`exo_gym.cli.options.run_dir`: a folder holding files needs ``--overwrite``), then start
the backend (``--backend local|ray``, :mod:`exo_gym.sim.backend`: a refused command starts no Ray),
then work inside it.  Result files are functions of the inputs only (same seeds, same bytes,
whatever the folder, the backend or its workers); wall times, this run's facts, the machine and
the backend go to ``timing.json``.
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
from pathlib import Path

from exo_gym.cli.options import (
    add_backend_options,
    add_out_option,
    add_quiet_option,
    add_sim_options,
    backend_from_args,
    finite_list,
    nonnegative_int,
    plugin_args,
    positive_int,
    print_json,
    run_dir,
    sim_config_kwargs,
)
from exo_gym.control.registry import CONTROLLERS, PAPER_CONTROLLERS, defaults_label, label, load_gains_file
from exo_gym.io import atomic_write_json, read_json
from exo_gym.physics.model import JOINTS

from .problem import AGGREGATES, OBJECTIVES
from .solvers import METHODS, POLISH_METHODS

_SIM_FLAGS = (("reference", "--reference"), ("duration", "--duration"), ("dt", "--dt"),
              ("substeps", "--substeps"), ("gait_period", "--gait-period"), ("irc_method", "--irc-method"),
              ("hf_cutoff", "--hf-cutoff"))


def _bounds_arg(text: str) -> tuple[str, tuple[str, str]]:
    name, sep, rng = text.partition("=")
    lo, sep2, hi = rng.partition(":")
    if not (sep and sep2 and name.strip()):
        raise argparse.ArgumentTypeError(f"--bounds takes NAME=LOW:HIGH, got {text!r}")
    return name.strip(), (lo, hi)


def _rmse_arg(text: str):
    if text.lower() == "none":
        return None
    try:
        vals = finite_list(text, "--rmse-max")
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"takes DEG or HIP,KNEE,ANKLE, finite and > 0, or none (no bound), got {text!r}") from None
    if len(vals) not in (1, 3):
        raise argparse.ArgumentTypeError(f"--rmse-max takes 1 or 3 values, got {len(vals)}")
    if any(v <= 0 for v in vals):
        raise argparse.ArgumentTypeError(f"must be > 0 deg (or none: no bound), got {text!r}")
    return vals[0] if len(vals) == 1 else tuple(vals)


def _weights_arg(text: str):
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--weights takes W_RMSE,W_CI,W_EN, got {text!r}") from None
    if len(vals) != 3:
        raise argparse.ArgumentTypeError(f"--weights takes 3 values (W_RMSE,W_CI,W_EN), got {len(vals)}")
    return tuple(vals)


def _common(p: argparse.ArgumentParser, name: str) -> None:
    p.add_argument("--scenario", default="nominal",
                   help="preset (nominal, realistic, stress) or a scenario JSON file (default nominal)")
    p.add_argument("--seeds", type=positive_int, default=None, metavar="K",
                   help="tuning seeds: scenario draws each candidate is run on "
                        "(default 1 for nominal, which is deterministic, 16 otherwise)")
    p.add_argument("--held-out-seeds", type=positive_int, default=16, metavar="H",
                   help="scenario seeds of the held-out check, disjoint from the tuning seeds "
                        "(non-nominal scenarios; default 16)")
    p.add_argument("--aggregate", choices=AGGREGATES, default="mean",
                   help="how the objective and each joint's RMSE combine over the seeds: mean, or cvar "
                        "(CVaR 90 %%: mean of the worst 10 %%) (default mean)")
    p.add_argument("--polish", choices=list(POLISH_METHODS), default="slsqp",
                   help="local method after differential evolution"
                        + (" and of --method local" if name == "tune" else "") + " (default slsqp)")
    p.add_argument("--seed", type=nonnegative_int, default=0,
                   help="seed of differential evolution and of the choice of scenario seeds (default 0)")
    if name == "tune":
        p.add_argument("--budget", type=positive_int, default=None, metavar="N",
                       help="maximum episodes (candidates x seeds) of the search (default: seeds x "
                            "min(2500, 500 + 150 x free coordinates); grid: seeds x 441)")
    else:
        p.add_argument("--budget", type=positive_int, default=None, metavar="N",
                       help="maximum episodes (candidates x seeds) per Pareto point (default: seeds x "
                            "min(2500, 500 + 150 x free coordinates))")
    p.add_argument("--per-joint", action="store_true",
                   help="one coordinate per joint and gain (default: one value shared by the joints, "
                        "keeping Table 3's joint ratios; --params all is per joint)")
    p.add_argument("--json", action="store_true", help="print the result object on stdout")
    add_out_option(p, "tune-<controller>-<params>-<scenario>-<seed>[-grid|-local][-j|-energy]"
                   if name == "tune" else "pareto-<controllers>-<scenario>-<seed>")
    add_quiet_option(p)
    add_sim_options(p)
    add_backend_options(p)


def add_arguments(name: str, p: argparse.ArgumentParser) -> None:
    if name == "tune":
        p.add_argument("--controller", choices=list(CONTROLLERS), default="smc_irc",
                       help="controller whose gains are tuned (default smc_irc)")
        p.add_argument("--params", default=None,
                       help="free gains: NAME,NAME or all (every gain, one coordinate per joint) "
                            "(default: wn,zeta for smc_irc, the paper's problem; every gain otherwise)")
        p.add_argument("--bounds", type=_bounds_arg, action="append", default=[], metavar="NAME=LOW:HIGH",
                       help="box of a free gain, in the gain's unit (repeatable; default: the "
                            "controller's box, e.g. wn 10:600 rad/s, zeta 0.3:10; docs/tuning.md)")
        p.add_argument("--objective", choices=OBJECTIVES, default="ci",
                       help="ci: total chattering index (Nm, the paper's), j: the env's J (no unit), "
                            "energy: total control energy (Nm s) (default ci)")
        p.add_argument("--weights", type=_weights_arg, default=None, metavar="W_RMSE,W_CI,W_EN",
                       help="weights of J, objective j only (default 1,1,0)")
        p.add_argument("--rmse-max", type=_rmse_arg, default=1.0, metavar="DEG",
                       help="per-joint RMSE bound in deg: DEG, HIP,KNEE,ANKLE or none (default 1)")
        p.add_argument("--method", choices=list(METHODS), default="de",
                       help="de: differential evolution then --polish; grid: an n x n grid over two "
                            "gains; local: --polish from Table 3 (default de)")
    else:
        p.add_argument("--controller", default="all",
                       help=f"all (the paper's three) or a comma-separated list of {', '.join(CONTROLLERS)} "
                            "(default all)")
        p.add_argument("--eps", default=",".join(f"{e:g}" for e in _default_eps()), metavar="DEG,DEG",
                       help="RMSE bounds of the sweep in deg, comma-separated (default "
                            + ",".join(f"{e:g}" for e in _default_eps()) + ")")
        p.add_argument("--params", default=None,
                       help="free gains of every controller (default: all its gains, shared by the joints)")
        p.add_argument("--tuned", nargs="*", default=[], metavar="FILE",
                       help="tune result files (result.json) to draw on the figure (default none)")
        p.add_argument("--resume", action="store_true",
                       help="continue the interrupted sweep in --out from its checkpoint.json (same "
                            "options); --overwrite starts it again instead")
    _common(p, name)


def _default_eps():
    from .pareto import DEFAULT_EPS

    return DEFAULT_EPS


def run(name: str, args) -> int:
    return _tune(args) if name == "tune" else _pareto(args)


# --- helpers ------------------------------------------------------------------------------------


def _scenario_label(spec: str) -> str:
    return Path(spec).stem if spec.endswith(".json") else spec


def _progress(total: int, quiet: bool, desc: str):
    from exo_gym.progress import bar

    # on a terminal only; leave: the closed bar stays, at 100 % (the solver's budget is the total)
    return bar(total, desc, unit="ep", disable=quiet, leave=True)


def _sim_flags(args) -> list[str]:
    out = []
    for attr, flag in _SIM_FLAGS:
        out += [flag, str(getattr(args, attr))]
    return out


def _fmt(v, nd=4) -> str:
    if v is None:
        return "-"
    return f"{v:.{nd}g}"


def _metric_rows(label: str, m: dict) -> str:
    rm, ci = m["rmse_deg"], m["chattering_index"]
    return (f"| {label} | " + " | ".join(_fmt(v) for v in rm) + f" | {_fmt(sum(ci), 5)} | "
            + " | ".join(_fmt(v) for v in ci) + f" | {_fmt(sum(m['control_energy']))} | "
            + f"{m.get('failure_rate', 0):.2f} |")


_HEADER = ("| gains | RMSE hip (deg) | RMSE knee | RMSE ankle | CI total (Nm) | CI hip | CI knee | CI ankle "
           "| EN total (Nm s) | failure rate |\n|---|---|---|---|---|---|---|---|---|---|")


def _gains_text(g: dict) -> str:
    def one(v):
        return _fmt(v) if not isinstance(v, list) else "/".join(_fmt(x) for x in v)

    return ", ".join(f"{k} = {one(v)}" for k, v in g.items())


def _held_out_md(held: dict, controller: str) -> list[str]:
    t3 = defaults_label(controller)
    lines = [f"Held-out check ({held['note']}):", ""]
    lines += [f"not run for the {k} gains: {why}" for k, why in held.get("refused", {}).items()]
    for case in held["cases"].values():
        rows = [_metric_rows(lab, case[k]) for k, lab in (("table3", t3), ("tuned", "tuned"))
                if k in case]
        lines += [f"*{case['description']}*", "", _HEADER, *rows]
        if "change_vs_table3" not in case:
            lines.append("")
            continue
        ch = case["change_vs_table3"]
        ok = {k: "yes" if case[k]["meets_constraints"] else "NO" for k in ("tuned", "table3")}
        lines += ["", f"tuned vs {t3}: CI total {_fmt(ch['ci_total_pct'], 3)} %, RMSE "
                  + ", ".join(f"{j} {_fmt(v, 3)} %" for j, v in zip(JOINTS, ch["rmse_pct"], strict=True))
                  + f"; constraints met here: tuned {ok['tuned']}, {t3} {ok['table3']}", ""]
    return lines


# --- tune -----------------------------------------------------------------------------------------


def _bounds(args) -> dict:
    bounds = {}
    for name, (lo, hi) in args.bounds:
        if name in bounds:
            raise ValueError(f"--bounds {name} given twice")
        try:
            bounds[name] = (float(lo), float(hi))
        except ValueError:
            raise ValueError(f"bounds[{name}] must be numbers LOW:HIGH, got {lo}:{hi}") from None
    return bounds


def _timing(wall: float, **facts) -> dict:
    """timing.json: what is not a function of the inputs (wall time, this run's facts, the machine)."""
    import os
    import platform

    import numba
    import numpy
    import scipy

    return {"wall_time_s": wall, **facts,
            "machine": {"python": platform.python_version(), "platform": platform.platform(),
                        "cpus": os.cpu_count(), "numba_threads": numba.get_num_threads(),
                        "numpy": numpy.__version__, "scipy": scipy.__version__}}


def _finish_bar(bar) -> None:
    """Close a finished bar at 100 %: solvers may stop before their budget (convergence, cache)."""
    if bar.n:
        bar.total = bar.n        # close() draws the bar once more, now at 100 %
    bar.close()


def _solve(args, problem, budget: int):
    """The search of ``--method``, with its progress bar: (TuneResult, GridResult or None)."""
    from . import solvers

    bar = _progress(budget, args.quiet, f"tune {args.controller}")
    problem.on_episodes = bar.update

    def on_gen(rec):
        if rec["best"] is not None:
            bar.set_postfix_str(f"best {args.objective} {rec['best']:.4g}", refresh=False)

    grid = None
    try:
        if args.method == "de":
            res = solvers.solve_de(problem, budget, seed=args.seed, polish_method=args.polish,
                                   progress=on_gen)
        elif args.method == "local":
            res = solvers.solve_local(problem, budget,
                                      method="slsqp" if args.polish == "none" else args.polish)
        else:
            grid = solvers.grid_scan(problem, budget)
            res = grid.result
    except BaseException:
        bar.close()
        raise
    _finish_bar(bar)
    return res, grid


def _tune(args) -> int:
    import time

    from exo_gym.sim.backend import use_backend

    from . import solvers
    from .problem import TuningProblem

    t0 = time.perf_counter()
    bounds = _bounds(args)
    weights = None
    if args.weights is not None:
        from exo_gym.sim.objective import Weights

        weights = Weights(*args.weights)
    chosen = {}

    def reserve(dim: int, n_seeds: int) -> int:
        # the budget is checked (minimum, limits) before the problem draws a seed
        b = args.budget or solvers.budget_for(dim, n_seeds, args.method)
        chosen["budget"] = solvers.check_budget(b, n_seeds, solvers.min_candidates(dim, args.method),
                                                name="--budget")
        return chosen["budget"]

    problem = TuningProblem(args.controller, args.params, per_joint=True if args.per_joint else None,
                            bounds=bounds or None, scenario=args.scenario, n_seeds=args.seeds, seed=args.seed,
                            n_held_out=args.held_out_seeds,
                            objective=args.objective, weights=weights, rmse_max=args.rmse_max,
                            aggregate=args.aggregate, reserve=reserve, **sim_config_kwargs(args))
    if args.method == "grid" and problem.dim != 2:
        raise ValueError(f"params: the grid scans exactly two free coordinates, got {problem.dim} "
                         f"({', '.join(problem.labels)})")
    budget = chosen["budget"]
    params_label = "all" if args.params == "all" else "_".join(problem.space.params)
    method = "" if args.method == "de" else f"-{args.method}"
    objective = "" if args.objective == "ci" else f"-{args.objective}"   # runs of other objectives
    out = run_dir(args.out, f"tune-{args.controller}-{params_label}-"  # must not overwrite each other
                            f"{_scenario_label(args.scenario)}-{args.seed}{method}{objective}",
                  args.overwrite)
    # every check done: start the backend (a refused command starts no Ray); every episode of the
    # search, Table 3 and the held-out check runs on it
    with use_backend(backend_from_args(args)) as backend:
        res, grid = _solve(args, problem, budget)
        d = solvers.result_dict(res)
        where = backend.describe()
    cmd = ["exo-gym", *plugin_args(args), "tune", "--controller", args.controller]
    if args.params is not None:
        cmd += ["--params", args.params]
    for name, (lo, hi) in bounds.items():
        cmd += ["--bounds", f"{name}={lo!r}:{hi!r}"]     # repr: the exact float
    rm = args.rmse_max
    rm_text = "none" if rm is None else ",".join(repr(v) for v in (rm if isinstance(rm, tuple) else [rm]))
    cmd += ["--objective", args.objective, "--rmse-max", rm_text]
    if weights is not None:
        cmd += ["--weights", ",".join(repr(w) for w in args.weights)]
    cmd += ["--aggregate", args.aggregate, "--scenario", args.scenario, "--seeds", str(problem.n_seeds),
            "--held-out-seeds", str(args.held_out_seeds),
            "--method", args.method, "--polish", args.polish, "--seed", str(args.seed),
            "--budget", str(budget)]
    if args.per_joint:
        cmd.append("--per-joint")
    # no --out: the result must not depend on the folder it was written to (add --out DIR to re-run)
    cmd += _sim_flags(args)
    d["command"] = shlex.join(cmd)
    d["settings"].update(method=args.method, polish=args.polish, budget=budget, solver_seed=args.seed)
    files = {"result": "result.json"}            # names in the output folder
    if res.history:
        solvers.plot_history(res, out / "convergence.png", d["objective"]["table3_value"])
        files["convergence"] = "convergence.png"
    if grid is not None:
        solvers.plot_grid(grid, out / "heatmap.png")
        files["heatmap"] = "heatmap.png"
    files["timing"] = "timing.json"
    d["files"] = files
    atomic_write_json(out / "result.json", d)
    timing = _timing(time.perf_counter() - t0, solver_wall_time_s=res.wall_time_s,
                     episodes=d["evaluations"], out=str(out), backend=where)
    atomic_write_json(out / "timing.json", timing)
    if not d["feasible"]:
        print(f"exo-gym tune: warning: {d['message']}", file=sys.stderr)
    if args.json:
        print_json(d)
        return 0
    print("\n".join(_tune_md(d, timing, out)))
    return 0


def _status(feasible: bool, message: str) -> str:
    """``**feasible**: every constraint met`` (the message without its own feasible/infeasible tag)."""
    head, sep, rest = message.partition(": ")
    if sep and head in ("feasible", "infeasible"):
        message = rest
    return f"**{'feasible' if feasible else 'INFEASIBLE'}**: {message}"


def _rmse_limit_text(bound: list) -> str:
    if all(b is None for b in bound):
        return "no RMSE limit"
    if len(set(bound)) == 1:
        return f"RMSE <= {_fmt(bound[0])} deg per joint"
    return f"RMSE <= {'/'.join('none' if b is None else _fmt(b) for b in bound)} deg (hip/knee/ankle)"


def _tune_md(d: dict, timing: dict, out: Path) -> list[str]:
    s = d["settings"]
    bound = d["constraints"]["rmse_deg"]["bound"]
    free = ", ".join(d["free"]) if len(d["free"]) <= 6 else \
        f"{len(d['free'])} coordinates ({', '.join(s['params'])} per joint)"
    lines = [f"## tune {d['controller']}: {free} on {s['scenario']} "
             f"({s['duration']:g} s, {s['reference']['kind']}), objective {d['objective']['name']} "
             f"({d['objective']['aggregate']} over {max(1, len(s['seeds']))} seed(s)), "
             f"{_rmse_limit_text(bound)}",
             "", _status(d["feasible"], d["message"]), "",
             f"tuned gains: {_gains_text(d['gains'])}"
             + (f" (on the box boundary: {', '.join(d['at_bounds'])})" if d["at_bounds"] else ""), "",
             "On the tuning set (mean over seeds):", "", _HEADER,
             _metric_rows(defaults_label(d["controller"]), d["table3_metrics"]),
             _metric_rows("tuned", d["metrics"]), ""]
    lines += _held_out_md(d["held_out"], d["controller"])
    wall = timing["solver_wall_time_s"]
    rate = d["evaluations"] / wall if wall > 0 else math.nan
    lines += [f"{d['evaluations']} episodes in {wall:.1f} s ({rate:.0f} episodes/s); "
              f"result: {out / d['files']['result']}", f"re-run: `{d['command']}`"]
    return lines


# --- pareto --------------------------------------------------------------------------------------

#: Facts of one invocation of the sweep, not of its result: they go to timing.json.
_RUN_FACTS = ("new_evaluations", "resumed_points", "checkpoint_discarded")


def _pareto_folder(args, ctrls, eps, per, kw) -> Path:
    """The sweep's folder, checked before any work: an interrupted sweep's (a checkpoint.json, no
    pareto.json) is continued by ``--resume`` and started again by ``--overwrite``, which removes
    the old sweep's files first; a finished sweep's is replaced by ``--overwrite`` only."""
    from . import pareto

    default = (f"pareto-{'all' if args.controller == 'all' else '_'.join(ctrls)}-"
               f"{_scenario_label(args.scenario)}-{args.seed}")
    folder = Path(args.out) if args.out else Path("runs") / default
    where = f"--out {folder}" if args.out else f"output folder {folder}"
    ckpt = folder / "checkpoint.json"
    if args.resume and args.overwrite:
        raise ValueError("--resume continues the sweep in --out and --overwrite starts it again: pass one")
    if args.resume:
        if (folder / "pareto.json").is_file():
            raise ValueError(f"--resume: {where} holds a finished sweep (pareto.json), nothing to resume; "
                             "pass --overwrite to run it again")
        pareto.check_resume(ckpt, ctrls, eps, per, polish_method=args.polish, **kw)
    elif ckpt.is_file() and not (folder / "pareto.json").is_file() and not args.overwrite:
        raise ValueError(f"{where} holds the checkpoint of an interrupted sweep: pass --resume to continue "
                         "it, or --overwrite to start again")
    out = run_dir(args.out, default, args.overwrite or args.resume)
    if args.overwrite:
        for name in pareto.OUTPUTS:          # the old sweep's: none may be resumed or outlive an interrupt
            (out / name).unlink(missing_ok=True)
    return out


def _pareto(args) -> int:
    import time

    from exo_gym.sim.backend import use_backend

    from . import pareto

    t0 = time.perf_counter()
    ctrls = (list(PAPER_CONTROLLERS) if args.controller == "all"
             else [c.strip() for c in args.controller.split(",")])
    for c in ctrls:
        if c not in CONTROLLERS:
            raise ValueError(f"--controller: unknown controller {c!r} "
                             f"(choose all or from {', '.join(CONTROLLERS)})")
    if len(set(ctrls)) != len(ctrls):
        raise ValueError(f"--controller: a controller is listed twice in {args.controller!r}")
    eps = finite_list(args.eps, "--eps")
    try:
        pareto.sweep_levels(eps)
    except ValueError as exc:
        raise ValueError(f"--eps: {exc}") from None
    tuned = [_tuned_point(f, args) for f in args.tuned]
    tuned = [t for t in tuned if t is not None]
    sim = sim_config_kwargs(args)
    kw = dict(scenario=args.scenario, budget=args.budget, seed=args.seed, n_seeds=args.seeds,
              n_held_out=args.held_out_seeds, aggregate=args.aggregate, params=args.params,
              per_joint=args.per_joint, **sim)
    # every problem built and the sweep's size checked before the folder is made or any work done
    _, per = pareto.sweep_problems(ctrls, eps, **kw)
    out = _pareto_folder(args, ctrls, eps, per, kw)
    levels = len(set(eps)) + 1
    # every check done: start the backend (a refused command starts no Ray); every point's solve
    # and held-out check runs on it
    with use_backend(backend_from_args(args)) as backend:
        bar = _progress(sum(per[c] * levels for c in ctrls), args.quiet, "pareto")

        def on_point(ctrl, point):
            # a point that converged (or was served from the cache) early: skip the rest of its budget
            bar.update(max(0, per[ctrl] - point["evaluations"]))

        try:
            result = pareto.run_sweep(ctrls, eps, polish_method=args.polish,
                                      checkpoint=out / "checkpoint.json", on_episodes=bar.update,
                                      on_point=on_point, **kw)
        except BaseException:
            bar.close()
            raise
        _finish_bar(bar)
        where = backend.describe()
    run_facts = {k: result.pop(k) for k in _RUN_FACTS}
    cmd = ["exo-gym", *plugin_args(args), "pareto", "--controller", args.controller,
           "--scenario", args.scenario,
           "--eps", ",".join(repr(e) for e in eps), "--aggregate", args.aggregate, "--polish", args.polish,
           "--seed", str(args.seed), "--held-out-seeds", str(args.held_out_seeds)]
    if args.seeds:
        cmd += ["--seeds", str(args.seeds)]
    if args.params:
        cmd += ["--params", args.params]
    if args.budget:
        cmd += ["--budget", str(args.budget)]
    if args.per_joint:
        cmd.append("--per-joint")
    if args.tuned:
        cmd += ["--tuned", *args.tuned]
    # no --out: the result must not depend on the folder it was written to (add --out DIR to re-run)
    result["command"] = shlex.join(cmd + _sim_flags(args))
    result["tuned"] = tuned
    title = (f"CI-RMSE fronts on {args.scenario}, {args.duration:g} s {args.reference} "
             f"(rings: least CI at {_defaults_of(ctrls)} RMSE)")
    result["files"] = {**pareto.write_outputs(result, out, tuned, title), "checkpoint": "checkpoint.json",
                       "timing": "timing.json"}
    atomic_write_json(out / "pareto.json", result)
    timing = _timing(time.perf_counter() - t0, **run_facts, out=str(out), backend=where)
    atomic_write_json(out / "timing.json", timing)
    if args.json:
        print_json(result)
        return 0
    print("\n".join(_pareto_md(result, timing, out)))
    return 0


def _tuned_point(path: str, args) -> dict | None:
    """The point of a ``--tuned`` tune result; None (with a note) if it is for another setting."""
    d = read_json(path, "--tuned file")
    if not isinstance(d, dict):
        raise ValueError(f"--tuned file {path} must hold a JSON object (a tune result.json), "
                         f"got {type(d).__name__}")
    load_gains_file(path)                # the gains must be valid for its controller
    for key in ("controller", "settings", "metrics"):
        if key not in d:
            raise ValueError(f"--tuned file {path} is not a tune result: no key {key!r}")
    s, m = d["settings"], d["metrics"]
    for name, v in (("settings", s), ("metrics", m)):
        if not isinstance(v, dict):
            raise ValueError(f"--tuned file {path}: {name!r} must be an object, got {type(v).__name__}")
    for key in ("rmse_deg", "chattering_index"):
        if key not in m:
            raise ValueError(f"--tuned file {path} is not a tune result: no key 'metrics.{key}'")
        v = m[key]
        if not (isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float))
                                                            and not isinstance(x, bool) for x in v)):
            raise ValueError(f"--tuned file {path}: 'metrics.{key}' must be 3 numbers (hip, knee, ankle)")
    from exo_gym.sim.scenario import get_scenario

    if s.get("scenario") != get_scenario(args.scenario).name or s.get("duration") != args.duration:
        print(f"exo-gym pareto: skipping {path} (not a tune result for scenario {args.scenario}, "
              f"{args.duration:g} s)", file=sys.stderr)
        return None
    return {"controller": d["controller"], "label": Path(path).parent.name, "file": path,
            "ci_total": sum(m["chattering_index"]), "rmse_max_deg": max(m["rmse_deg"]),
            "rmse_deg": m["rmse_deg"]}


def _defaults_of(controllers) -> str:
    """Whose RMSE the pareto figure's rings mark: Table 3's for the paper's controllers."""
    return "Table 3's" if all(c in PAPER_CONTROLLERS for c in controllers) else "the default gains'"


def _pareto_md(r: dict, timing: dict, out: Path) -> list[str]:

    lines = [f"## pareto on {r['settings']['scenario']}: minimise total CI subject to RMSE_j <= eps", ""]
    for c, d in r["controllers"].items():
        t3, t3_label = d["table3"], defaults_label(c)
        lines += [f"### {label(c)} (free: {', '.join(d['free'])})", "",
                  "| eps (deg) | feasible | CI total (Nm) | max RMSE (deg) | RMSE hip/knee/ankle (deg) "
                  "| on front |",
                  "|---|---|---|---|---|---|",
                  f"| {t3_label} | - | {_fmt(t3['ci_total'], 5)} | {_fmt(t3['rmse_max_deg'])} | "
                  + "/".join(_fmt(v) for v in t3["rmse_deg"]) + " | - |"]
        for p in d["points"]:
            tag = f" ({t3_label}'s RMSE)" if p["kind"] == "iso_table3" else ""
            lines.append(f"| {_fmt(p['eps_deg'])}{tag} | {'yes' if p['feasible'] else 'no'} | "
                         f"{_fmt(p['ci_total'], 5)} | {_fmt(p['rmse_max_deg'])} | "
                         + "/".join(_fmt(v) for v in p["rmse_deg"])
                         + f" | {'yes' if p['non_dominated'] else ''} |")
        iso = d["iso_table3"]
        lines += ["", f"Least CI at {t3_label}'s RMSE ({_fmt(iso['eps_deg'])} deg): "
                  f"{'feasible' if iso['feasible'] else 'INFEASIBLE'}; gains {_gains_text(iso['gains'])}", ""]
        lines += _held_out_md(iso["held_out"], c)
    wall = timing["wall_time_s"]
    rate = timing["new_evaluations"] / wall if wall > 0 else math.nan
    resumed = (f" ({timing['resumed_points']} points resumed from the checkpoint)"
               if timing["resumed_points"] else "")
    files = ", ".join(str(out / f) for f in r["files"].values())
    lines += [f"{r['evaluations']} episodes in all; {timing['new_evaluations']} run now "
              f"in {wall:.1f} s "
              f"({rate:.0f} episodes/s){resumed}; files: {files}",
              f"re-run: `{r['command']}`"]
    return lines
