"""``exo-gym tune`` and ``exo-gym pareto``.

Results go to ``runs/tune-<controller>-<params>-<scenario>-<seed>[-grid|-local][-j|-energy]/``
(``result.json`` with a re-run ``command``, ``convergence.png``, ``heatmap.png`` for a grid) and
``runs/pareto-<controllers>-<scenario>-<seed>/`` (``pareto.json``, ``front.csv``, ``front.png``,
``checkpoint.json``), or ``--out``.  Without ``--json`` the command prints Markdown tables.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
from pathlib import Path

from exo_gym.cli.options import add_sim_options, positive_int, print_json, run_dir, sim_config_kwargs
from exo_gym.control.registry import CONTROLLERS, get_controller, label
from exo_gym.io import atomic_write_json
from exo_gym.physics.model import JOINTS

from .problem import AGGREGATES, OBJECTIVES

_SIM_FLAGS = (("reference", "--reference"), ("duration", "--duration"), ("dt", "--dt"),
              ("substeps", "--substeps"), ("gait_period", "--gait-period"), ("irc_method", "--irc-method"))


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
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--rmse-max takes DEG, HIP,KNEE,ANKLE or none, got {text!r}") from None
    if len(vals) not in (1, 3):
        raise argparse.ArgumentTypeError(f"--rmse-max takes 1 or 3 values, got {len(vals)}")
    return vals[0] if len(vals) == 1 else tuple(vals)


def _weights_arg(text: str):
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--weights takes W_RMSE,W_CI,W_EN, got {text!r}") from None
    if len(vals) != 3:
        raise argparse.ArgumentTypeError(f"--weights takes 3 values (W_RMSE,W_CI,W_EN), got {len(vals)}")
    return tuple(vals)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="nominal", help="preset name or JSON file (default nominal)")
    p.add_argument("--seeds", type=positive_int, default=None, metavar="K",
                   help="tuning seeds (default 1 for nominal, 16 otherwise)")
    p.add_argument("--held-out-seeds", type=positive_int, default=16, metavar="H",
                   help="held-out seeds for the check (non-nominal scenarios; default 16)")
    p.add_argument("--aggregate", choices=AGGREGATES, default="mean", help="over seeds: mean or CVaR 90%%")
    p.add_argument("--polish", choices=["slsqp", "trust-constr", "cobyla", "none"], default="slsqp",
                   help="local method after DE (default slsqp)")
    p.add_argument("--seed", type=int, default=0, help="seeds DE and the choice of scenario seeds")
    p.add_argument("--budget", type=positive_int, default=None, metavar="N",
                   help="maximum number of episodes (per Pareto point for pareto)")
    p.add_argument("--per-joint", action="store_true", help="one coordinate per joint and gain")
    p.add_argument("--json", action="store_true", help="print the result object on stdout")
    p.add_argument("--out", default=None, help="output folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_sim_options(p)


def add_arguments(name: str, p: argparse.ArgumentParser) -> None:
    if name == "tune":
        p.add_argument("--controller", choices=list(CONTROLLERS), default="smc_irc")
        p.add_argument("--params", default=None,
                       help="free gains: wn,zeta (default for smc_irc), all (per joint) or NAME,NAME")
        p.add_argument("--bounds", type=_bounds_arg, action="append", default=[], metavar="NAME=LOW:HIGH",
                       help="bounds of a free gain (repeatable)")
        p.add_argument("--objective", choices=OBJECTIVES, default="ci", help="ci (paper), j (env) or energy")
        p.add_argument("--weights", type=_weights_arg, default=None, help="W_RMSE,W_CI,W_EN of J")
        p.add_argument("--rmse-max", type=_rmse_arg, default=1.0, metavar="DEG",
                       help="per-joint RMSE bound: DEG, HIP,KNEE,ANKLE or none (default 1)")
        p.add_argument("--method", choices=["de", "grid", "local"], default="de")
        _common(p)
    else:
        p.add_argument("--controller", default="all", help="all or a comma-separated list")
        p.add_argument("--eps", default=",".join(f"{e:g}" for e in _default_eps()),
                       help="RMSE bounds of the sweep (deg, comma-separated)")
        p.add_argument("--params", default=None,
                       help="free gains of every controller (default: all its gains, shared by the joints)")
        p.add_argument("--tuned", nargs="*", default=[], metavar="FILE",
                       help="tune result files to draw on the figure")
        _common(p)


def _default_eps():
    from .pareto import DEFAULT_EPS

    return DEFAULT_EPS


def run(name: str, args) -> int:
    return _tune(args) if name == "tune" else _pareto(args)


# --- helpers ------------------------------------------------------------------------------------


def _scenario_label(spec: str) -> str:
    return Path(spec).stem if spec.endswith(".json") else spec


def _progress(total: int, quiet: bool, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, unit="ep", desc=desc, file=sys.stderr, disable=quiet, mininterval=0.5,
                dynamic_ncols=True)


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


def _held_out_md(held: dict) -> list[str]:
    lines = [f"Held-out check ({held['note']}):", ""]
    for case in held["cases"].values():
        lines += [f"*{case['description']}*", "", _HEADER,
                  _metric_rows("Table 3", case["table3"]), _metric_rows("tuned", case["tuned"])]
        ch = case["change_vs_table3"]
        ok = {k: "yes" if case[k]["meets_constraints"] else "NO" for k in ("tuned", "table3")}
        lines += ["", f"tuned vs Table 3: CI total {_fmt(ch['ci_total_pct'], 3)} %, RMSE "
                  + ", ".join(f"{j} {_fmt(v, 3)} %" for j, v in zip(JOINTS, ch["rmse_pct"], strict=True))
                  + f"; constraints met here: tuned {ok['tuned']}, Table 3 {ok['table3']}", ""]
    return lines


# --- tune -----------------------------------------------------------------------------------------


def _tune(args) -> int:
    from . import solvers
    from .problem import TuningProblem

    bounds = {}
    for name, (lo, hi) in args.bounds:
        try:
            bounds[name] = (float(lo), float(hi))
        except ValueError:
            raise ValueError(f"bounds[{name}] must be numbers LOW:HIGH, got {lo}:{hi}") from None
    weights = None
    if args.weights is not None:
        from exo_gym.sim.objective import Weights

        weights = Weights(*args.weights)
    problem = TuningProblem(args.controller, args.params, per_joint=True if args.per_joint else None,
                            bounds=bounds or None, scenario=args.scenario, n_seeds=args.seeds, seed=args.seed,
                            n_held_out=args.held_out_seeds,
                            objective=args.objective, weights=weights, rmse_max=args.rmse_max,
                            aggregate=args.aggregate, **sim_config_kwargs(args))
    budget = args.budget or solvers.default_budget(problem, args.method)
    params_label = "all" if args.params == "all" else "_".join(problem.space.params)
    method = "" if args.method == "de" else f"-{args.method}"
    objective = "" if args.objective == "ci" else f"-{args.objective}"   # runs of other objectives
    out = run_dir(args.out, f"tune-{args.controller}-{params_label}-"  # must not overwrite each other
                            f"{_scenario_label(args.scenario)}-{args.seed}{method}{objective}")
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
    finally:
        bar.total = bar.n     # DE may converge before the budget is spent
        bar.close()
    d = solvers.result_dict(res)
    cmd = ["exo-gym", "tune", "--controller", args.controller]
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
    if args.out:
        cmd += ["--out", args.out]
    cmd += _sim_flags(args)
    d["command"] = shlex.join(cmd)
    d["settings"].update(method=args.method, polish=args.polish, budget=budget, solver_seed=args.seed)
    files = {"result": str(out / "result.json")}
    if res.history:
        solvers.plot_history(res, out / "convergence.png", d["objective"]["table3_value"])
        files["convergence"] = str(out / "convergence.png")
    if grid is not None:
        solvers.plot_grid(grid, out / "heatmap.png")
        files["heatmap"] = str(out / "heatmap.png")
    d["files"] = files
    atomic_write_json(out / "result.json", d)
    if not d["feasible"]:
        print(f"exo-gym tune: warning: {d['message']}", file=sys.stderr)
    if args.json:
        print_json(d)
        return 0
    print("\n".join(_tune_md(d)))
    return 0


def _tune_md(d: dict) -> list[str]:
    s = d["settings"]
    bound = d["constraints"]["rmse_deg"]["bound"]
    free = ", ".join(d["free"]) if len(d["free"]) <= 6 else \
        f"{len(d['free'])} coordinates ({', '.join(s['params'])} per joint)"
    lines = [f"## tune {d['controller']}: {free} on {s['scenario']} "
             f"({s['duration']:g} s, {s['reference']['kind']}), objective {d['objective']['name']} "
             f"({d['objective']['aggregate']} over {max(1, len(s['seeds']))} seed(s)), "
             f"RMSE <= {'/'.join(_fmt(b) for b in bound)} deg per joint",
             "", f"**{'feasible' if d['feasible'] else 'INFEASIBLE'}**: {d['message']}", "",
             f"tuned gains: {_gains_text(d['gains'])}"
             + (f" (on the box boundary: {', '.join(d['at_bounds'])})" if d["at_bounds"] else ""), "",
             "On the tuning set (mean over seeds):", "", _HEADER,
             _metric_rows("Table 3", d["table3_metrics"]), _metric_rows("tuned", d["metrics"]), ""]
    lines += _held_out_md(d["held_out"])
    rate = d["evaluations"] / d["wall_time_s"] if d["wall_time_s"] > 0 else math.nan
    lines += [f"{d['evaluations']} episodes in {d['wall_time_s']:.1f} s ({rate:.0f} episodes/s); "
              f"result: {d['files']['result']}", f"re-run: `{d['command']}`"]
    return lines


# --- pareto --------------------------------------------------------------------------------------


def _pareto(args) -> int:
    from . import pareto
    from .solvers import default_budget

    ctrls = list(CONTROLLERS) if args.controller == "all" else [c.strip() for c in args.controller.split(",")]
    for c in ctrls:
        if c not in CONTROLLERS:
            raise ValueError(f"--controller: unknown controller {c!r} "
                             f"(choose all or from {', '.join(CONTROLLERS)})")
    try:
        eps = [float(e) for e in args.eps.split(",") if e.strip()]
    except ValueError:
        raise ValueError(f"--eps takes comma-separated numbers (deg), got {args.eps!r}") from None
    tuned = [_tuned_point(f, args) for f in args.tuned]
    tuned = [t for t in tuned if t is not None]
    out = run_dir(args.out, f"pareto-{'all' if args.controller == 'all' else '_'.join(ctrls)}-"
                            f"{_scenario_label(args.scenario)}-{args.seed}")
    sim = sim_config_kwargs(args)
    # the bar's total: points x budget per point (the default budget depends on each problem's size)
    from .problem import TuningProblem

    per = {}
    for c in ctrls:
        free = args.params or ",".join(get_controller(c).gain_names)
        p = TuningProblem(c, free, per_joint=args.per_joint, scenario=args.scenario,
                          n_seeds=args.seeds, seed=args.seed, rmse_max=None, **sim)
        per[c] = args.budget or default_budget(p)
    total = sum(per[c] * (len(set(eps)) + 1) for c in ctrls)
    bar = _progress(total, args.quiet, "pareto")
    import time

    t0 = time.perf_counter()
    try:
        result = pareto.run_sweep(ctrls, eps, scenario=args.scenario, budget=per, seed=args.seed,
                                  n_seeds=args.seeds, n_held_out=args.held_out_seeds,
                                  aggregate=args.aggregate, params=args.params,
                                  per_joint=args.per_joint,
                                  polish_method=args.polish, checkpoint=out / "checkpoint.json",
                                  on_episodes=bar.update, **sim)
    finally:
        bar.close()
    result["wall_time_s"] = time.perf_counter() - t0
    cmd = ["exo-gym", "pareto", "--controller", args.controller, "--scenario", args.scenario,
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
    if args.out:
        cmd += ["--out", args.out]
    result["command"] = shlex.join(cmd + _sim_flags(args))
    result["tuned"] = tuned
    title = (f"CI-RMSE fronts on {args.scenario}, {args.duration:g} s {args.reference} "
             f"(rings: least CI at Table 3's RMSE)")
    result["files"] = pareto.write_outputs(result, out, tuned, title)
    atomic_write_json(out / "pareto.json", result)
    if args.json:
        print_json(result)
        return 0
    print("\n".join(_pareto_md(result)))
    return 0


def _tuned_point(path: str, args) -> dict | None:
    d = json.loads(Path(path).read_text()) if Path(path).exists() else None
    if d is None:
        raise FileNotFoundError(f"--tuned: no such file {path}")
    s = d.get("settings", {})
    from exo_gym.sim.scenario import get_scenario

    if "metrics" not in d or s.get("scenario") != get_scenario(args.scenario).name \
            or s.get("duration") != args.duration:
        print(f"exo-gym pareto: skipping {path} (not a tune result for scenario {args.scenario}, "
              f"{args.duration:g} s)", file=sys.stderr)
        return None
    m = d["metrics"]
    return {"controller": d["controller"], "label": Path(path).parent.name, "file": path,
            "ci_total": sum(m["chattering_index"]), "rmse_max_deg": max(m["rmse_deg"]),
            "rmse_deg": m["rmse_deg"]}


def _pareto_md(r: dict) -> list[str]:

    lines = [f"## pareto on {r['settings']['scenario']}: minimise total CI subject to RMSE_j <= eps", ""]
    for c, d in r["controllers"].items():
        t3 = d["table3"]
        lines += [f"### {label(c)} (free: {', '.join(d['free'])})", "",
                  "| eps (deg) | feasible | CI total (Nm) | max RMSE (deg) | RMSE hip/knee/ankle (deg) "
                  "| on front |",
                  "|---|---|---|---|---|---|",
                  f"| Table 3 | - | {_fmt(t3['ci_total'], 5)} | {_fmt(t3['rmse_max_deg'])} | "
                  + "/".join(_fmt(v) for v in t3["rmse_deg"]) + " | - |"]
        for p in d["points"]:
            tag = " (Table 3's RMSE)" if p["kind"] == "iso_table3" else ""
            lines.append(f"| {_fmt(p['eps_deg'])}{tag} | {'yes' if p['feasible'] else 'no'} | "
                         f"{_fmt(p['ci_total'], 5)} | {_fmt(p['rmse_max_deg'])} | "
                         + "/".join(_fmt(v) for v in p["rmse_deg"])
                         + f" | {'yes' if p['non_dominated'] else ''} |")
        iso = d["iso_table3"]
        lines += ["", f"Least CI at Table 3's RMSE ({_fmt(iso['eps_deg'])} deg): "
                  f"{'feasible' if iso['feasible'] else 'INFEASIBLE'}; gains {_gains_text(iso['gains'])}", ""]
        lines += _held_out_md(iso["held_out"])
    rate = r["new_evaluations"] / r["wall_time_s"] if r["wall_time_s"] > 0 else math.nan
    resumed = f" ({r['resumed_points']} points resumed from the checkpoint)" if r["resumed_points"] else ""
    lines += [f"{r['evaluations']} episodes in all; {r['new_evaluations']} run now "
              f"in {r['wall_time_s']:.1f} s "
              f"({rate:.0f} episodes/s){resumed}; files: {', '.join(r['files'].values())}",
              f"re-run: `{r['command']}`"]
    return lines
