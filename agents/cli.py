"""``exo-gym train`` and ``exo-gym evaluate`` (dispatched from :mod:`exo_gym.cli`)."""

from __future__ import annotations

import shlex

from exo_gym.cli.options import (
    add_backend_options,
    add_out_option,
    add_quiet_option,
    backend_from_args,
    nonnegative_int,
    plugin_args,
    positive_int,
    print_json,
)
from exo_gym.control.registry import CONTROLLERS


def _shipped(key: str) -> str:
    from .run_config import config_default

    return ", ".join(f"{config_default(m, key)} for {m}" for m in ("episodic", "schedule"))


def _eval_seed(text: str) -> int:
    """``evaluate --seed``: a held-out block whose scenario seeds all stay below 2**63."""
    import argparse

    from exo_gym.sim.stats import TEST_BLOCK, TEST_SEED_BASE, block_seeds

    v = nonnegative_int(text)
    try:
        block_seeds(TEST_SEED_BASE, v, 1, TEST_BLOCK)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("seed ")) from None
    return v


def add_arguments(name: str, p) -> None:
    if name == "train":
        p.add_argument("--mode", choices=["episodic", "schedule"], default="episodic",
                       help="episodic: one step = one episode's gains; schedule: gains every decision "
                            "interval (default episodic)")
        p.add_argument("--controller", choices=list(CONTROLLERS), default="smc_irc",
                       help="the controller whose gains the policy sets (default smc_irc)")
        p.add_argument("--scenario", default=None,
                       help="preset name or scenario JSON (default: the config's env_kwargs.scenario: "
                            "nominal for episodic, realistic for schedule)")
        p.add_argument("--timesteps", type=positive_int, default=None, metavar="STEPS",
                       help="env steps to train, all envs together; PPO trains whole rollouts of "
                            "n_steps x n_envs (default: the config's n_timesteps: "
                            f"{_shipped('n_timesteps')})")
        p.add_argument("--n-envs", type=positive_int, default=None, metavar="N",
                       help=f"parallel envs (default: the config's n_envs: {_shipped('n_envs')})")
        p.add_argument("--seed", type=nonnegative_int, default=0,
                       help="PPO seed; env i is reset with seed + i (default 0)")
        p.add_argument("--config", default=None, metavar="FILE",
                       help="hyperparameters, YAML or JSON in rl-zoo3 format "
                            "(default agents/configs/MODE.yaml)")
        p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                       help="override a config value, e.g. --set learning_rate=1e-3 "
                            "--set env_kwargs.duration=2 (seconds); repeatable (default: none)")
        add_out_option(p, "MODE-CONTROLLER-SCENARIO-SEED-TIME")
        p.add_argument("--resume", default=None, metavar="DIR",
                       help="continue the run in DIR from its last checkpoint (default: start a new run)")
        p.add_argument("--trust-pickle", action="store_true",
                       help="with --resume: read an older run's pickled vecnormalize.pkl (arrays only, "
                            "no code is run; default: refuse pickles)")
        p.add_argument("--time-limit", type=float, default=None, metavar="MIN",
                       help="stop (and save) after MIN minutes of training (default: the config's "
                            "exo_gym.time_limit_min, 0 = no limit)")
        add_quiet_option(p)
        p.add_argument("--json", action="store_true", help="print the run summary as JSON (default: text)")
    elif name == "evaluate":
        p.add_argument("--model", required=True, metavar="PATH", action="append",
                       help="run folder (uses best/, else the final model, else checkpoint/) or model.zip "
                            "(required); repeat it, or give a quoted glob ('runs/retrain/seed-*'), for "
                            "several runs: IQM and intervals over training seeds x episodes")
        p.add_argument("--episodes", type=positive_int, default=100, help="held-out seeds (default 100)")
        p.add_argument("--scenario", default=None,
                       help="preset name or scenario JSON (default: the training scenario)")
        p.add_argument("--seed", type=_eval_seed, default=0,
                       help="selects the held-out seed block, an integer in [0, 8796093018111] "
                            "(default 0)")
        p.add_argument("--baseline", default="table3", metavar="LIST",
                       help="comma-separated: table3, tuned:FILE (a tuning result JSON); '' for none "
                            "(default table3)")
        add_out_option(p, None, where="MODEL_FOLDER/evaluate-SCENARIO-SEED-TIME, where MODEL_FOLDER is "
                                      "the folder --model names: the run folder, or the zip's folder; "
                                      "several runs: runs/evaluate-runs-SCENARIO-SEED-TIME")
        p.add_argument("--trust-pickle", action="store_true",
                       help="read an older run's pickled vecnormalize.pkl (arrays only, no code is run; "
                            "default: refuse pickles)")
        p.add_argument("--no-figures", action="store_true", help="write no PNG figures (default: write them)")
        p.add_argument("--json", action="store_true",
                       help="print the result object on stdout (default: the Markdown report)")
        add_backend_options(p)
        p.epilog = ("With --backend ray the policy's rollouts run as Ray tasks that load the model "
                    "from --model's path: a worker on another node needs the model folder (and any "
                    "scenario, reference or gains file of the run) at the same path, e.g. on a shared "
                    "file system.  The report is the same bytes on every backend.")


def run(name: str, args) -> int:
    return {"train": _train, "evaluate": _evaluate}[name](args)


def _command(args) -> str:
    """The train command as given (rebuilt from the parsed options: sys.argv may be someone else's)."""
    parts = ["exo-gym", *plugin_args(args), "train"]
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
        if args.overwrite:
            parts += ["--overwrite"]
    if args.resume is not None and args.timesteps is not None:
        parts += ["--timesteps", str(args.timesteps)]
    if args.resume is not None and args.trust_pickle:
        parts += ["--trust-pickle"]
    if args.time_limit is not None:
        parts += ["--time-limit", f"{args.time_limit:g}"]
    return " ".join(shlex.quote(p) for p in parts)


def _train(args) -> int:
    from .train import train

    if args.resume is not None and (args.config or args.overrides or args.out):
        raise ValueError("--resume takes the run's own config; drop --config/--set/--out")
    if args.resume is not None and args.overwrite:
        raise ValueError("--resume continues a run; --overwrite starts one again: give one of them")
    if args.trust_pickle and args.resume is None:
        raise ValueError("--trust-pickle only applies to --resume (a new run writes no pickle)")
    if args.time_limit is not None and not args.time_limit >= 0:
        raise ValueError(f"--time-limit must be >= 0 minutes, got {args.time_limit}")
    res = train(mode=args.mode, controller=args.controller, scenario=args.scenario, timesteps=args.timesteps,
                n_envs=args.n_envs, seed=args.seed, config=args.config, overrides=args.overrides,
                out=args.out, resume=args.resume, progress=not args.quiet, command=_command(args),
                time_limit_min=args.time_limit, overwrite=args.overwrite, trust_pickle=args.trust_pickle)
    summary = {"run_dir": str(res.run_dir), "timesteps": res.timesteps, "requested_timesteps": res.requested,
               "wall_time_s": round(res.wall_time_s, 1), "best_eval_J": res.best_J,
               "best_step": res.best_step, "interrupted": res.interrupted}
    if args.json:
        print_json(summary)
    else:
        again = shlex.join(["exo-gym", *plugin_args(args)]) + " "
        state = "interrupted (checkpoint saved)" if res.interrupted else "done"
        best = f" (best/: step {res.best_step})" if res.best_step is not None else ""
        print(f"{state}: {res.timesteps} steps ({res.requested} requested) in {res.wall_time_s:.1f} s, "
              f"best held-out J {res.best_J:.4g}{best}; run folder {res.run_dir}")
        if res.interrupted:
            print(f"resume with: {again}train --resume {shlex.quote(str(res.run_dir))}")
        print(f"evaluate with: {again}evaluate --model {shlex.quote(str(res.run_dir))}")
    return 130 if res.interrupted else 0


def _evaluate(args) -> int:
    from .evaluate import evaluate_runs, expand_models
    from .trained_policy import loaded_line

    # the backend is started by evaluate after its checks (model, seeds, size, --out): a refused
    # command starts no Ray
    res = evaluate_runs(expand_models(args.model), episodes=args.episodes, scenario=args.scenario,
                        seed=args.seed, baselines=args.baseline, out=args.out, figures=not args.no_figures,
                        overwrite=args.overwrite, trust_pickle=args.trust_pickle,
                        backend=lambda: backend_from_args(args))
    if args.json:
        print_json({k: v for k, v in res.items() if k != "markdown"})
    else:
        if "loaded" in res:
            print(loaded_line(res["loaded"]))
        print(res["markdown"], end="")
        print(f"written to {res['out']}")
    return 0
