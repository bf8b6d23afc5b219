"""``exo-gym train`` and ``exo-gym evaluate`` (dispatched from exo_gym/cli.py)."""

from __future__ import annotations

import shlex

from exo_gym.cli.options import positive_int, print_json
from exo_gym.control.registry import CONTROLLERS


def add_arguments(name: str, p) -> None:
    if name == "train":
        p.add_argument("--mode", choices=["episodic", "schedule"], default="episodic")
        p.add_argument("--controller", choices=list(CONTROLLERS), default="smc_irc")
        p.add_argument("--scenario", default=None,
                       help="preset name or scenario JSON (default: the config's, nominal/realistic)")
        p.add_argument("--timesteps", type=int, default=None, help="total env steps (default: the config's)")
        p.add_argument("--n-envs", type=int, default=None, help="parallel envs (default: the config's)")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--config", default=None, metavar="FILE",
                       help="hyperparameters, YAML or JSON in rl-zoo3 format "
                            "(default agents/configs/MODE.yaml)")
        p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                       help="override a config value, e.g. --set learning_rate=1e-3 "
                            "--set env_kwargs.duration=2 (repeatable)")
        p.add_argument("--out", default=None,
                       help="run folder (default runs/MODE-CONTROLLER-SCENARIO-SEED-TIME)")
        p.add_argument("--resume", default=None, metavar="DIR",
                       help="continue a run from its last checkpoint")
        p.add_argument("--time-limit", type=float, default=None, metavar="MIN",
                       help="stop (and save) after MIN minutes of training (exo_gym.time_limit_min)")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")
        p.add_argument("--json", action="store_true", help="print the run summary as JSON")
    elif name == "evaluate":
        p.add_argument("--model", required=True, help="run folder or model.zip")
        p.add_argument("--episodes", type=positive_int, default=100, help="held-out seeds (default 100)")
        p.add_argument("--scenario", default=None, help="default: the training scenario")
        p.add_argument("--seed", type=int, default=0, help="selects the held-out seed block (default 0)")
        p.add_argument("--baseline", default="table3", metavar="LIST",
                       help="comma-separated: table3, tuned:FILE (a tuning result JSON); '' for none")
        p.add_argument("--out", default=None,
                       help="output folder (default RUN_DIR/evaluate-SCENARIO-SEED-TIME)")
        p.add_argument("--no-figures", action="store_true")
        p.add_argument("--json", action="store_true", help="print the result object on stdout")


def run(name: str, args) -> int:
    return {"train": _train, "evaluate": _evaluate}[name](args)


def _command(args) -> str:
    """The train command as given (rebuilt from the parsed options: sys.argv may be someone else's)."""
    parts = ["exo-gym", "train"]
    if args.resume is not None:
        parts += ["--resume", args.resume]
    else:
        parts += ["--mode", args.mode, "--controller", args.controller]
        for flag, v in (("--scenario", args.scenario), ("--timesteps", args.timesteps),
                        ("--n-envs", args.n_envs), ("--seed", args.seed), ("--config", args.config),
                        ("--out", args.out)):
            if v is not None:
                parts += [flag, str(v)]
        for item in args.overrides:
            parts += ["--set", item]
    if args.resume is not None and args.timesteps is not None:
        parts += ["--timesteps", str(args.timesteps)]
    if args.time_limit is not None:
        parts += ["--time-limit", f"{args.time_limit:g}"]
    return " ".join(shlex.quote(p) for p in parts)


def _train(args) -> int:
    from .train import train

    if args.timesteps is not None and args.timesteps <= 0:
        raise ValueError(f"--timesteps must be > 0, got {args.timesteps}")
    if args.n_envs is not None and args.n_envs <= 0:
        raise ValueError(f"--n-envs must be > 0, got {args.n_envs}")
    if args.resume is not None and (args.config or args.overrides or args.out):
        raise ValueError("--resume takes the run's own config; drop --config/--set/--out")
    if args.time_limit is not None and not args.time_limit >= 0:
        raise ValueError(f"--time-limit must be >= 0 minutes, got {args.time_limit}")
    res = train(mode=args.mode, controller=args.controller, scenario=args.scenario, timesteps=args.timesteps,
                n_envs=args.n_envs, seed=args.seed, config=args.config, overrides=args.overrides,
                out=args.out, resume=args.resume, progress=not args.no_progress, command=_command(args),
                time_limit_min=args.time_limit)
    summary = {"run_dir": str(res.run_dir), "timesteps": res.timesteps,
               "wall_time_s": round(res.wall_time_s, 1), "best_eval_J": res.best_J,
               "interrupted": res.interrupted}
    if args.json:
        print_json(summary)
    else:
        state = "interrupted (checkpoint saved)" if res.interrupted else "done"
        print(f"{state}: {res.timesteps} steps in {res.wall_time_s:.1f} s, best held-out J "
              f"{res.best_J:.4g}; run folder {res.run_dir}")
        if res.interrupted:
            print(f"resume with: exo-gym train --resume {res.run_dir}")
    return 130 if res.interrupted else 0


def _evaluate(args) -> int:
    from .evaluate import evaluate

    res = evaluate(args.model, episodes=args.episodes, scenario=args.scenario, seed=args.seed,
                   baselines=args.baseline, out=args.out, figures=not args.no_figures)
    if args.json:
        print_json({k: v for k, v in res.items() if k != "markdown"})
    else:
        print(res["markdown"], end="")
        print(f"written to {res['out']}")
    return 0
