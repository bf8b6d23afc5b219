"""``exo-gym benchmark``: every controller tuned the same way, ranked on a test pool of seeds.

Writes to ``runs/benchmark-<scenario>-<seed>/`` (or ``--out``): ``leaderboard.md``,
``leaderboard.csv``, ``benchmark.json`` (settings, the objective and its scales, each
controller's runs (one per tuner seed), the test pool's J of each, IQMs, intervals and summaries),
``gains/<controller>.json`` (the gains of the tuner seed the selection pool picked, readable by
``exo-gym simulate --gains``), ``scatter.png`` (CI against RMSE,
tuned and default points, Pareto fronts from ``--pareto``), ``bode_<controller>.png`` for each
filter or inner loop (python-control), and ``timing.json`` (wall times and the backend).

Order: load plug-ins (``exo-gym --plugin FILE.py benchmark``, or ``--plugin`` after the command as
before: :mod:`exo_gym.cli`), parse and validate, resolve the controllers, check the total episodes
against :mod:`exo_gym.sim.limits`, check the output folder, start the backend (``--backend
local|ray``, :mod:`exo_gym.sim.backend`; a refused command starts no Ray), then work inside it:
the scales, every controller's tuning and its held-out leaderboard episodes run on the backend,
and the result files are the same bytes on every backend.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import numpy as np

from exo_gym.cli.options import (
    add_backend_options,
    add_out_option,
    add_quiet_option,
    add_sim_options,
    backend_from_args,
    nonnegative_int,
    plugin_args,
    positive_int,
    print_json,
    run_dir,
    seed_int,
    sim_config_kwargs,
)
from exo_gym.io import atomic_write_json, atomic_write_text, read_json

from . import benchmark as bm

SCENARIOS = ("nominal", "realistic", "stress")


def add_arguments(name: str, p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", choices=SCENARIOS, default="nominal",
                   help="scenario preset the controllers are tuned and evaluated on (default nominal)")
    p.add_argument("--controllers", default="all", metavar="all|LIST",
                   help="all registered controllers (with plug-in ones) or a comma-separated list "
                        "(default all)")
    d, f = bm.SIZES["default"], bm.SIZES["full"]
    p.add_argument("--full", action="store_true",
                   help=f"the full-size run ({f['candidates']['other']} candidates per tuning seed, "
                        f"{f['n_seeds']} tuning, {f['n_select']} selection and {f['n_held_out']} test seeds, "
                        f"{f['tuner_seeds']} tuner seeds; hours); default: the size that runs --scenario "
                        f"realistic in about 10 min on 2 cores ({d['candidates']['other']} candidates per "
                        f"tuning seed, {d['candidates']['nominal']} on nominal; {d['n_seeds']} tuning, "
                        f"{d['n_select']} selection and {d['n_held_out']} test seeds, {d['tuner_seeds']} "
                        "tuner seeds)")
    p.add_argument("--budget", type=positive_int, default=None, metavar="N",
                   help="tuning episodes per controller and tuner seed, candidates x tuning seeds (default: "
                        "the candidates of --full or not x tuning seeds)")
    p.add_argument("--tuner-seeds", type=positive_int, default=None, metavar="N",
                   help="tuning runs per controller, each with its own differential-evolution seed and the "
                        f"same scenario pools; the interval is over them (default {d['tuner_seeds']}, at "
                        "least 2)")
    p.add_argument("--seeds", type=positive_int, default=None, metavar="N",
                   help="tuning pool: scenario seeds of DE's objective (default 1 for nominal, which is "
                        f"deterministic, {d['n_seeds']} otherwise; --full {f['n_seeds']})")
    p.add_argument("--select", type=nonnegative_int, default=None, metavar="N",
                   help="selection pool: scenario seeds that pick which tuner seed's gains are written "
                        f"(default 0 for nominal, {d['n_select']} otherwise; --full {f['n_select']})")
    p.add_argument("--held-out", type=nonnegative_int, default=None, metavar="N",
                   help="test pool: the seeds every reported number comes from, disjoint from the tuning "
                        "and selection pools (default 0 for nominal, whose one episode is the evaluation; "
                        f"{d['n_held_out']} otherwise; --full {f['n_held_out']})")
    p.add_argument("--seed", type=seed_int, default=0,
                   help="selects the scenario pools and the tuner seeds' DE seeds (default 0)")
    p.add_argument("--pareto", default=None, metavar="FILE",
                   help="pareto.json of exo-gym pareto whose fronts the scatter plot shows (default: none)")
    p.add_argument("--no-figures", action="store_true", help="write no figures (default: write them)")
    p.add_argument("--json", action="store_true",
                   help="print the result object on stdout (default: the Markdown leaderboard)")
    add_out_option(p, "benchmark-<scenario>-<seed>")
    add_quiet_option(p)
    add_sim_options(p)
    add_backend_options(p)


def resolve_controllers(text: str) -> list[str]:
    from exo_gym.control.registry import controller_names

    names = list(controller_names())
    if text.strip() == "all":
        return names
    out = [c.strip() for c in text.split(",") if c.strip()]
    if not out:
        raise ValueError("--controllers: give all or a comma-separated list of controllers")
    for c in out:
        if c not in names:
            raise ValueError(f"--controllers: unknown controller {c!r} "
                             f"(choose all or from {', '.join(names)})")
    if len(set(out)) != len(out):
        raise ValueError(f"--controllers: a controller is listed twice in {text!r}")
    return out


def _command(args) -> str:
    parts = ["exo-gym", *plugin_args(args), "benchmark", "--scenario", args.scenario,
             "--seed", str(args.seed)]
    if args.full:
        parts.append("--full")
    for flag, val in (("--controllers", args.controllers if args.controllers != "all" else None),
                      ("--budget", args.budget), ("--tuner-seeds", args.tuner_seeds), ("--seeds", args.seeds),
                      ("--select", args.select), ("--held-out", args.held_out),
                      ("--duration", args.duration if args.duration != 10.0 else None)):
        if val is not None:
            parts += [flag, str(val)]
    return shlex.join(parts)


def write_outputs(result: dict, timing: dict, out: Path, pareto: dict | None, figures: bool) -> list[str]:
    from exo_gym.analysis import benchmark as ab

    files = ["leaderboard.md", "leaderboard.csv", "benchmark.json"]
    atomic_write_text(out / "leaderboard.md", ab.leaderboard_markdown(result))
    atomic_write_text(out / "leaderboard.csv", ab.leaderboard_csv(result))
    (out / "gains").mkdir(exist_ok=True)
    for ctrl, d in result["controllers"].items():
        atomic_write_json(out / "gains" / f"{ctrl}.json", {"controller": ctrl, **d["tuned_gains"]})
        files.append(f"gains/{ctrl}.json")
    if figures:
        ab.scatter_figure(result, out / "scatter.png", pareto)
        files.append("scatter.png")
        omega = np.geomspace(2 * np.pi * 0.1, 2 * np.pi * 250.0, 400)
        for ctrl, d in result["controllers"].items():
            if ctrl not in ab.HAS_BODE:
                continue
            resp = {k: ab.frequency_responses(ctrl, d[f"{k}_gains"], omega) for k in ("default", "tuned")}
            if resp["default"] is None:
                result.setdefault("notes", []).append(
                    "Bode figures need python-control (pip install control)")
                break
            if ctrl == "irc":
                d["inner_loop_margins"] = {k: [j["margins"] for j in r["joints"]] for k, r in resp.items()}
            ab.bode_figure(ctrl, resp, out / f"bode_{ctrl}.png")
            files.append(f"bode_{ctrl}.png")
    result["files"] = sorted(files)
    atomic_write_json(out / "benchmark.json", result)
    atomic_write_json(out / "timing.json", timing)
    return files


def run(name: str, args) -> int:
    controllers = resolve_controllers(args.controllers)
    pareto = None
    if args.pareto is not None:
        pareto = read_json(args.pareto, "--pareto file")
        if not isinstance(pareto, dict) or not isinstance(pareto.get("controllers"), dict):
            raise ValueError(f"--pareto {args.pareto}: not a pareto.json of exo-gym pareto")
    sim = sim_config_kwargs(args)
    kind = args.scenario
    sizes = bm.resolve_sizes(kind, full=args.full, budget=args.budget, n_seeds=args.seeds,
                             n_held_out=args.held_out, n_select=args.select, tuner_seeds=args.tuner_seeds)
    plan = (len(controllers), sizes["budget"], sizes["n_seeds"], sizes["n_held_out"], sizes["tuner_seeds"],
            sizes["n_select"])
    bm.check_settings(controllers, kind, *plan[1:4], sizes["tuner_seeds"], sizes["n_select"])
    # the size check before the output folder and before any seed or episode
    from exo_gym.sim.config import SimConfig

    bm.check_size(SimConfig(controller=controllers[0], scenario=args.scenario, **sim), *plan)
    out = run_dir(args.out, f"benchmark-{args.scenario}-{args.seed}", args.overwrite)

    from exo_gym.progress import bar

    # a bar of the episodes run (minutes pass between controllers), on a terminal only; its total
    # shrinks by what a tuner that stopped early left unspent, so it ends exact and the ETA holds
    episodes = bar(bm.plan_episodes(*plan), "benchmark", unit="ep", disable=args.quiet)

    def say(line: str) -> None:
        if not args.quiet:
            episodes.write(f"exo-gym benchmark: {line}", file=sys.stderr)

    def ticks(n: int, stage: str, skipped: int = 0) -> None:
        if skipped:
            episodes.total -= skipped
        episodes.set_postfix_str(stage, refresh=False)
        episodes.update(n)

    from exo_gym.sim.backend import use_backend

    with use_backend(backend_from_args(args)) as backend, episodes:
        result, timing = bm.run_benchmark(controllers, args.scenario, budget=sizes["budget"],
                                          n_seeds=sizes["n_seeds"], n_held_out=sizes["n_held_out"],
                                          n_select=sizes["n_select"], tuner_seeds=sizes["tuner_seeds"],
                                          seed=args.seed, progress=say, ticks=ticks, **sim)
        timing["backend"] = backend.describe()
    result["command"] = _command(args)
    write_outputs(result, timing, out, pareto, not args.no_figures)
    if args.json:
        print_json(result)
    else:
        from exo_gym.analysis.benchmark import leaderboard_markdown

        print(leaderboard_markdown(result), end="")
        print(f"wrote {out}/ ({', '.join(result['files'])})")
    return 0
