"""``exo-gym robustness``: the command line of :mod:`exo_gym.analysis.robustness`."""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

from exo_gym.cli.options import (
    add_backend_options,
    add_gain_options,
    add_out_option,
    add_quiet_option,
    add_sim_options,
    backend_from_args,
    gains_from_args,
    nonnegative_float,
    positive_int,
    run_dir,
    seed_int,
    sim_config_kwargs,
)
from exo_gym.control.registry import CONTROLLERS, PAPER_CONTROLLERS, all_gain_names
from exo_gym.io import atomic_write_text, dumps_strict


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
                        help="episodes per block: one batch-kernel call locally, one task on Ray; the "
                             "results do not depend on it (default 50)")
    parser.add_argument("--save-episodes", action="store_true",
                        help="also write episodes.csv, one row per controller and episode with its seed "
                             "(default: only the summaries, whatever the number of episodes)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the interrupted run in --out from its checkpoint (same options)")
    parser.add_argument("--checkpoint-every", type=nonnegative_float, default=30.0, metavar="SECONDS",
                        help="save the partial results to --out this often, and on Ctrl-C "
                             "(0: after every block; default 30)")
    parser.add_argument("--no-figures", action="store_true", help="skip the box-plot PNGs")
    add_quiet_option(parser)
    add_sim_options(parser)
    add_gain_options(parser)
    add_backend_options(parser)


def _run_name(spec: str, scenario_name: str) -> str:
    base = Path(spec).stem if spec.endswith(".json") else scenario_name
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", base)


def check_size(cfg, controllers: int, episodes: int, chunk: int) -> None:
    """Refuse a study over the documented limits before it starts.  The work counts every
    episode of every controller; memory counts what the streaming study holds at once: one block's
    scenario draws, the summaries (their CVaR tails grow with the episodes) and the seeds."""
    from exo_gym.analysis.robustness import STAT_METRICS
    from exo_gym.sim import limits
    from exo_gym.sim.stats import RunningSummary

    what = f"{episodes} episodes x {controllers} controller(s)"
    limits.check_work(controllers * episodes, cfg.n_steps, cfg.substeps, what)
    per_block = min(chunk, episodes) * cfg.episode_bytes(record=False, rows=5)
    summaries = controllers * RunningSummary.bytes_needed(3 * len(STAT_METRICS), episodes)
    limits.check_memory(per_block + summaries + 40 * episodes, what)   # a Python int per seed


def run(name: str, args) -> int:
    """Run the study, write its report (and ``timing.json``), print JSON or Markdown."""
    from exo_gym.analysis.robustness import (
        EPISODES_CSV,
        Checkpoint,
        markdown,
        report_files,
        results_json,
        robustness,
        study_options,
        write_report,
    )
    from exo_gym.sim.backend import use_backend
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
    if args.resume and args.overwrite:
        raise ValueError("--resume continues the run in --out and --overwrite starts it again: pass one")
    sc = get_scenario(args.scenario)
    kw = sim_config_kwargs(args)
    check_size(SimConfig(controller=controllers[0], scenario=sc, **kw), len(controllers), args.episodes,
               args.chunk)
    default = f"robustness-{_run_name(args.scenario, sc.name)}-{args.seed}"
    folder = Path(args.out) if args.out else Path("runs") / default
    ckpt = Checkpoint(folder, study_options(controllers, sc, args.episodes, args.seed, kw, gains,
                                            save_episodes=args.save_episodes))
    if args.resume:
        ckpt.read()                                       # refused here, before any work
    elif ckpt.exists() and not args.overwrite:
        raise ValueError(f"{'--out ' if args.out else 'output folder '}{folder} holds the checkpoint of an "
                         "interrupted run: pass --resume to continue it, or --overwrite to start again")
    out = run_dir(args.out, default, args.overwrite or args.resume)   # checked before the study
    if not args.resume:
        ckpt.remove()                                     # a stale one must not be resumed later
        (out / (EPISODES_CSV + ".partial")).unlink(missing_ok=True)
        for old in report_files(out):                     # not this run's: none may outlive an
            old.unlink(missing_ok=True)                   # interrupt beside the new checkpoint
    with use_backend(backend_from_args(args)) as backend:
        try:
            result, raw = robustness(controllers, sc, args.episodes, args.seed, kw, gains=gains,
                                     chunk=args.chunk, progress=not args.quiet,
                                     save_episodes=out / EPISODES_CSV if args.save_episodes else None,
                                     checkpoint_dir=out, checkpoint_every=args.checkpoint_every,
                                     resume=args.resume)
        except KeyboardInterrupt:
            if ckpt.exists():
                done, total = ckpt.progress()
                print(f"robustness: stopped after {done} of {total} episodes; the checkpoint in {out} "
                      "continues with the same options and --resume", file=sys.stderr)
            raise
        where = backend.describe()                        # for timing.json, never for the results
    write_report(result, raw, out, figures=not args.no_figures)
    wall = time.perf_counter() - t0
    timing = {"wall_time_s": wall, "backend": where}
    atomic_write_text(out / "timing.json", dumps_strict(timing, indent=None) + "\n")
    sys.stdout.write(results_json(result) if args.json else markdown(result))
    sys.stdout.flush()
    print(f"robustness: {len(controllers)} controller(s) x {args.episodes} episodes in {wall:.1f} s "
          f"({where['backend']}, {where['workers']} workers); wrote {out}", file=sys.stderr)
    return 0
