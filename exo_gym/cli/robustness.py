"""``exo-gym robustness``: the command line of :mod:`exo_gym.analysis.robustness`."""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

from exo_gym.cli.options import (
    add_gain_options,
    add_out_option,
    add_quiet_option,
    add_sim_options,
    gains_from_args,
    positive_int,
    run_dir,
    seed_int,
    sim_config_kwargs,
)
from exo_gym.control.registry import CONTROLLERS, PAPER_CONTROLLERS, all_gain_names
from exo_gym.io import atomic_write_text


def add_arguments(name: str, parser: argparse.ArgumentParser) -> None:
    """Options of ``exo-gym robustness``."""
    parser.add_argument("--controller", choices=[*CONTROLLERS, "all"], default="all",
                        help="controller(s) to test; all: the paper's three (default all)")
    parser.add_argument("--scenario", default="realistic",
                        help="preset (nominal, realistic, stress) or a scenario JSON file "
                             "(default realistic)")
    parser.add_argument("--episodes", type=positive_int, default=200, help="episodes (default 200)")
    parser.add_argument("--seed", type=seed_int, default=0,
                        help="seed of the episode seeds SeedSequence(S).generate_state(N) (default 0)")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")
    add_out_option(parser, "robustness-<scenario>-<seed>")
    parser.add_argument("--chunk", type=positive_int, default=50,
                        help="episodes per batch-kernel call (default 50)")
    parser.add_argument("--no-figures", action="store_true", help="skip the box-plot PNGs")
    add_quiet_option(parser)
    add_sim_options(parser)
    add_gain_options(parser)


def _run_name(spec: str, scenario_name: str) -> str:
    base = Path(spec).stem if spec.endswith(".json") else scenario_name
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", base)


def run(name: str, args) -> int:
    """Run the study, write its report (and ``timing.json``), print JSON or Markdown."""
    from exo_gym.analysis.robustness import markdown, results_json, robustness, write_report
    from exo_gym.sim.config import SimConfig
    from exo_gym.sim.scenario import get_scenario

    t0 = time.perf_counter()
    controllers = list(PAPER_CONTROLLERS) if args.controller == "all" else [args.controller]
    given = [n for n in (*all_gain_names(), "gains") if getattr(args, n, None) is not None]
    gains = None
    if given:
        if len(controllers) != 1:
            raise ValueError(f"--{given[0]} needs a single --controller (not 'all')")
        gains = gains_from_args(controllers[0], args)
    sc = get_scenario(args.scenario)
    cfg = SimConfig(controller=controllers[0], scenario=sc, **sim_config_kwargs(args))
    cfg.check_size(len(controllers) * args.episodes, what=f"{args.episodes} episodes x {len(controllers)} "
                   "controller(s)")
    default = f"robustness-{_run_name(args.scenario, sc.name)}-{args.seed}"
    out = run_dir(args.out, default, args.overwrite)       # checked before the study, not after
    result, raw = robustness(controllers, sc, args.episodes, args.seed, sim_config_kwargs(args), gains=gains,
                             chunk=args.chunk, progress=not args.quiet)
    write_report(result, raw, out, figures=not args.no_figures)
    wall = time.perf_counter() - t0
    atomic_write_text(out / "timing.json", json.dumps({"wall_time_s": wall}) + "\n")
    sys.stdout.write(results_json(result) if args.json else markdown(result))
    sys.stdout.flush()
    print(f"robustness: {len(controllers)} controller(s) x {args.episodes} episodes in {wall:.1f} s; "
          f"wrote {out}", file=sys.stderr)
    return 0
