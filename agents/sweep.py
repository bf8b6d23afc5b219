"""``exo-gym sweep``: PPO hyperparameter sweeps, each trial an ``exo-gym train`` run, on Ray Tune.

A sweep config (YAML, read with ``yaml.safe_load``; every field is documented in docs/sweep.md)
names the base ``train`` run of every trial, a search space over ``--set`` keys (PPO
hyperparameters, the policy's size, the env's gain set) and the PPO seed, the scheduler (ASHA,
population-based training or FIFO), the number of samples and the final held-out evaluation.

A sweep folder ``runs/sweep-<name>/`` (or ``--out DIR``) holds::

    sweep.yaml            the config file as given
    sweep_config.json     the config resolved (paths absolute) and checked: what --resume reads
    trials/trial-NNNNN/   each trial's train run folder (config.json, tb/, checkpoint/, best/, ...),
                          selection/: exo-gym evaluate's report on the selection pool (the top_k),
                          test/: the pick's report on the test pool
    retrain/seed-S/       the pick's configuration re-trained on fresh PPO seed S, and its test/ report
    tune/                 Ray Tune's experiment (its state for --resume, each trial's result.json)
    sweep.json            trials ranked on the selection pool; the test pool's result: IQM, intervals,
                          probability of improvement, the target, the budgets
    leaderboard.md/.csv   the same as tables
    timing.json           wall times (kept out of the result files)

Seeds fall in three disjoint pools (:mod:`agents.episodes`): training, selection, test.  Every
trial reports each evaluation of the training callback (mean J on its ``eval_episodes``
callback seeds, selection pool) to Tune as ``eval_J`` at ``timesteps``; ASHA stops the worse
trials at its rungs, PBT replaces them by perturbed copies of the better ones (from the
checkpoint reported with each evaluation).  When the trials are done (or the time budget is
spent), the ``top_k`` trials by their best ``eval_J`` are evaluated by :func:`agents.evaluate.evaluate`
on a block of the selection pool beside the baseline fixed gains and ranked by that mean J
(:mod:`agents.sweep_ranking`); the first, the pick, is evaluated on the test pool and its
configuration re-trained on ``evaluation.retrain_seeds`` fresh seeds, each evaluated on the test
pool (:mod:`agents.sweep_final`): only these test numbers are results.  The config and its
checks are :mod:`agents.sweep_config`.
"""

from __future__ import annotations

import json
import logging
import math
import os
import shlex
import shutil
import sys
import time
import warnings
from pathlib import Path

from exo_gym.io import atomic_write_json, atomic_write_text, read_json

from .sweep_config import (  # noqa: F401  (DISTRIBUTIONS ... re-exported)
    DISTRIBUTIONS,
    METRIC,
    PBT_MUTABLE,
    SCHEDULERS,
    SWEEP_FILES,
    TIME_ATTR,
    _search,
    load_sweep_config,
    total_trials,
)
from .sweep_ranking import leaderboard_markdown, rank_trials
from .sweep_trial import run_trial, trial_name

__all__ = ["load_sweep_config", "sweep", "SweepResult", "DISTRIBUTIONS", "SCHEDULERS", "PBT_MUTABLE",
           "METRIC", "add_arguments", "run"]


# --- Ray and Tune -------------------------------------------------------------------

_PBT_KEEP = 10
_DRIVER: dict = {}    # the driver's live progress state (Tune pickles its callbacks; this stays out)


def _progress_callback():
    from ray import tune

    class Progress(tune.Callback):
        """One tqdm bar of trials and a line per finished trial (state in the module's _DRIVER)."""

        def on_step_begin(self, iteration, trials, **info):
            bar = _DRIVER.get("bar")
            if bar is not None and not _DRIVER.get("counted"):
                _DRIVER["counted"] = True
                done = sum(t.status in ("TERMINATED", "ERROR") for t in trials)
                _DRIVER["finished"] = {t.trial_id for t in trials if t.status in ("TERMINATED", "ERROR")}
                bar.update(done)

        def on_trial_start(self, iteration, trials, trial, **info):
            _DRIVER.setdefault("running", set()).add(trial_name(trial))

        def on_trial_result(self, iteration, trials, trial, result, **info):
            _DRIVER.setdefault("running", set()).add(trial_name(trial))
            j = result.get(METRIC)
            if j is not None and j < _DRIVER.get("best", math.inf):
                _DRIVER["best"] = j
                if _DRIVER.get("bar") is not None:
                    _DRIVER["bar"].set_postfix_str(f"best eval J {j:.4g}")

        def _finished(self, trial, what: str):
            if trial.trial_id in _DRIVER.setdefault("finished", set()):
                return
            _DRIVER["finished"].add(trial.trial_id)
            _DRIVER.setdefault("running", set()).discard(trial_name(trial))
            if _DRIVER.get("t_budget") is not None and time.time() >= _DRIVER["t_budget"]:
                _DRIVER.setdefault("budget_stopped", set()).add(trial_name(trial))
            bar = _DRIVER.get("bar")
            if bar is None:
                return
            last = trial.last_result or {}
            j = last.get(METRIC)
            line = (f"{trial_name(trial)} {what} at step {last.get(TIME_ATTR, 0)}"
                    + (f", eval J {j:.4g}" if j is not None else ""))
            bar.update(1)
            bar.write(line, file=sys.stderr)

        def on_trial_complete(self, iteration, trials, trial, **info):
            self._finished(trial, "ended")

        def on_trial_error(self, iteration, trials, trial, **info):
            self._finished(trial, "failed")

    return Progress()


def _start_ray(address: str | None, workers: int | None) -> bool:
    """Start a private local Ray (or join ``address``); False if one is already connected.  A
    failure to start or join is one line naming ``--address`` (or ``--workers``)."""
    import ray

    if ray.is_initialized():
        return False
    os.environ.setdefault("EXO_GYM_QUIET_COMPILE", "1")
    os.environ.setdefault("MPLBACKEND", "Agg")
    kw = dict(logging_level=logging.WARNING, log_to_driver=False)
    try:
        if address is not None:
            ray.init(address=address, **kw)
        else:
            ray.init(address="local", num_cpus=workers or os.cpu_count(), include_dashboard=False, **kw)
    except Exception as exc:      # a version mismatch, a cluster gone since the check, ...
        from exo_gym.io import first_line

        where = f"--address {address}" if address is not None else "a local Ray (--workers)"
        raise ValueError(f"{where}: Ray did not start: {first_line(exc)}") from None
    return True


def _node_cpus() -> int:
    """CPUs of the largest live node of the Ray cluster this process is connected to: a trial's
    one bundle of ``resources.cpu`` must fit on one node."""
    import ray

    cpus = [n.get("Resources", {}).get("CPU", 0) for n in ray.nodes() if n.get("Alive")]
    return int(max(cpus, default=ray.cluster_resources().get("CPU", 0)))


def _quiet_tune() -> None:
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")    # the classic reporter: silent at verbose=0
    os.environ.setdefault("TUNE_DISABLE_AUTO_CALLBACK_LOGGERS", "0")
    # a failed trial is reported by the progress line and the leaderboard; not as Tune's tracebacks
    for name in ("ray.tune", "ray.train", "ray.air"):
        logging.getLogger(name).setLevel(logging.CRITICAL)
    warnings.filterwarnings("ignore", module=r"ray\.")


def _domain(kind: str, args):
    from ray import tune

    return {"uniform": lambda: tune.uniform(*args), "loguniform": lambda: tune.loguniform(*args),
            "randint": lambda: tune.randint(args[0], args[1] + 1), "choice": lambda: tune.choice(args),
            "grid": lambda: tune.grid_search(args)}[kind]()


def _scheduler(spec: dict):
    from ray.tune.schedulers import ASHAScheduler, FIFOScheduler, PopulationBasedTraining

    s = spec["scheduler"]
    if s["type"] == "asha":
        return ASHAScheduler(time_attr=TIME_ATTR, max_t=s["max_t"], grace_period=s["grace_period"],
                             reduction_factor=s["reduction_factor"])
    if s["type"] == "pbt":
        search = _search(spec)
        return PopulationBasedTraining(time_attr=TIME_ATTR, perturbation_interval=s["perturbation_interval"],
                                       hyperparam_mutations={k: _domain(*search[k]) for k in s["mutate"]},
                                       quantile_fraction=s["quantile_fraction"],
                                       resample_probability=s["resample_probability"])
    return FIFOScheduler()


def _trainable(spec: dict, sweep_dir: Path):
    from ray import tune

    return tune.with_resources(tune.with_parameters(run_trial, sweep_dir=str(sweep_dir)),
                               {"cpu": spec["resources"]["cpu"]})


def _new_tuner(spec: dict, sweep_dir: Path):
    from ray import tune
    from ray.tune.search import BasicVariantGenerator

    param_space = {k: _domain(kind, args) for k, (kind, args) in _search(spec).items()}
    pbt = spec["scheduler"]["type"] == "pbt"
    return tune.Tuner(
        _trainable(spec, sweep_dir), param_space=param_space,
        tune_config=tune.TuneConfig(
            metric=METRIC, mode="min", scheduler=_scheduler(spec), num_samples=spec["num_samples"],
            search_alg=BasicVariantGenerator(random_state=spec["seed"]),
            max_concurrent_trials=spec["max_concurrent"], time_budget_s=spec["time_budget_s"],
            trial_name_creator=trial_name, trial_dirname_creator=trial_name),
        run_config=tune.RunConfig(
            name="tune", storage_path=str(sweep_dir.resolve()), verbose=0,
            callbacks=[_progress_callback()],
            failure_config=tune.FailureConfig(max_failures=spec["max_failures"]),
            # PBT clones other trials' checkpoints: keep enough that none is deleted under it
            checkpoint_config=tune.CheckpointConfig(num_to_keep=_PBT_KEEP) if pbt else None))


# --- the sweep ----------------------------------------------------------------------

class SweepResult(dict):
    """``sweep.json``'s content, plus ``dir`` (the sweep folder) and ``interrupted``."""


def _local_cpus(address: str | None, workers: int | None) -> int | None:
    """CPUs of the Ray instance this command starts: ``--workers``, at most this machine's CPUs
    (as the ray backend, :mod:`exo_gym.sim.ray_backend`); None with ``--address`` (the cluster's)."""
    if address is not None:
        return None
    most = os.cpu_count() or 1
    if workers is not None and workers > most:
        raise ValueError(f"--workers must be <= {most} (this machine's CPUs) without --address, "
                         f"got {workers}")
    return workers or most


def _check_resources(spec: dict, cpus: int | None, src: str, where: str | None = None) -> None:
    """A trial's ``resources.cpu`` within the CPUs of the Ray instance (else no trial could ever
    start, and Tune would wait for them forever)."""
    need = spec["resources"]["cpu"]
    where = where or ("the Ray instance started here (--workers, default this machine's CPUs)")
    if cpus is not None and need > cpus:
        raise ValueError(f"{src}: resources.cpu: {need} CPUs per trial, more than the {cpus} of "
                         f"{where}: no trial could start")


def _resumed_spec(resume, config, out, overwrite: bool, time_budget_s) -> tuple[Path, dict]:
    """(folder, resolved config) of ``--resume DIR``: an unfinished sweep."""
    if config is not None or out is not None or overwrite:
        raise ValueError("--resume takes the sweep's own config; drop --config/--out/--overwrite")
    if time_budget_s is not None:
        raise ValueError("--time-budget-s: a resumed sweep keeps its own time budget (Ray Tune "
                         "restores it with the experiment)")
    sweep_dir = Path(resume)
    if not (sweep_dir / "sweep_config.json").is_file():
        raise ValueError(f"--resume: {sweep_dir} is not a sweep folder (no sweep_config.json)")
    if not (sweep_dir / "tune").is_dir():
        raise ValueError(f"--resume: {sweep_dir} has no tune/ experiment to resume")
    spec = read_json(sweep_dir / "sweep_config.json", "sweep config")
    if not isinstance(spec, dict) or spec.get("format") != "exo-gym sweep config":
        raise ValueError(f"--resume: {sweep_dir / 'sweep_config.json'} is not an exo-gym sweep config")
    if (sweep_dir / "sweep.json").is_file():
        raise ValueError(f"--resume: the sweep in {sweep_dir} has finished (its sweep.json is written); "
                         "nothing to resume")
    from exo_gym.control.plugins import load_files

    load_files(spec.get("plugins", []), option=f"--resume {sweep_dir}: plug-in")
    return sweep_dir, spec


def _new_spec(config, out, overwrite: bool, time_budget_s, cpus: int | None) -> tuple[Path, dict]:
    """(folder, resolved config) of a new sweep, both checked in full; nothing is made yet."""
    from exo_gym.cli.options import check_run_dir

    if config is None:
        raise ValueError("--config FILE is required (or --resume DIR)")
    spec = load_sweep_config(config, time_budget_s)
    _check_resources(spec, cpus, str(config))
    name = f"sweep-{spec['name']}"
    return check_run_dir(out if out else str(Path("runs") / name), name, overwrite), spec


def _new_sweep(config, out, overwrite: bool, spec: dict, command) -> Path:
    """The folder of a new sweep, made (an earlier sweep's files removed with ``overwrite``),
    with the config written into it."""
    from exo_gym.cli.options import run_dir

    name = f"sweep-{spec['name']}"
    sweep_dir = run_dir(out if out else str(Path("runs") / name), name, overwrite)
    if overwrite:
        for f in SWEEP_FILES:
            (sweep_dir / f).unlink(missing_ok=True)
        for d in ("tune", "trials"):
            if (sweep_dir / d).is_dir():
                shutil.rmtree(sweep_dir / d)
    atomic_write_text(sweep_dir / "sweep.yaml", Path(config).read_text())
    spec["commands"] = [command] if command else []
    from exo_gym.control.plugins import loaded_files

    spec["plugins"] = list(loaded_files())      # every trial's worker loads them (sweep_trial.py)
    atomic_write_json(sweep_dir / "sweep_config.json", spec)
    return sweep_dir


def _fit(spec: dict, sweep_dir: Path, resume, progress: bool, t0: float) -> tuple[dict, int, bool]:
    """Run the trials on Tune: (Tune's view of each trial, the trials owed, whether the time
    budget ended them)."""
    from ray import tune

    total = total_trials(spec)
    _DRIVER.clear()
    if spec["time_budget_s"] is not None and resume is None:
        _DRIVER["t_budget"] = t0 + spec["time_budget_s"]
    if progress:
        from tqdm import tqdm

        _DRIVER["bar"] = tqdm(total=total, desc=f"sweep {spec['name']}", unit="trial", file=sys.stderr,
                              dynamic_ncols=True, mininterval=0.5 if sys.stderr.isatty() else 30.0)
    if resume is not None:
        tuner = tune.Tuner.restore(str(sweep_dir / "tune"), _trainable(spec, sweep_dir),
                                   resume_errored=True)
    else:
        tuner = _new_tuner(spec, sweep_dir)
    grid = tuner.fit()
    if _DRIVER.get("bar") is not None:
        _DRIVER["bar"].close()
    trials = _tune_trials(grid)
    budget_hit = spec.get("budget_spent", False) or (
        _DRIVER.get("t_budget") is not None and time.time() >= _DRIVER["t_budget"])
    if budget_hit:
        # Tune ends the trials running at the budget without a completion event: they are these
        _DRIVER.setdefault("budget_stopped", set()).update(_DRIVER.get("running", ()))
    if budget_hit and not spec.get("budget_spent"):
        # the budget ended the trials: a --resume (after a Ctrl-C in the ranking) only ranks
        spec["budget_spent"] = True
        atomic_write_json(sweep_dir / "sweep_config.json", spec)
    return trials, total, budget_hit


def _write_timing(sweep_dir: Path, wall: float, t_fit: float, trials: dict) -> None:
    """``timing.json``: wall times of this session (and of the earlier ones of a resumed sweep)."""
    timing = {"wall_time_s": round(wall, 1), "trials_and_tuning_s": round(t_fit, 1),
              "final_evaluation_s": round(wall - t_fit, 1),
              "trials": {n: t.get("wall_time_s") for n, t in sorted(trials.items())}}
    tf = sweep_dir / "timing.json"
    if tf.is_file():   # a resumed sweep: keep the earlier sessions' times
        try:
            old = read_json(tf, "timing")
            timing["earlier_sessions"] = [*old.pop("earlier_sessions", []), old]
        except (ValueError, OSError):
            pass
    atomic_write_json(tf, timing)


def sweep(config=None, out=None, overwrite: bool = False, resume=None, time_budget_s: float | None = None,
          address: str | None = None, workers: int | None = None, progress: bool = True,
          command: str | None = None, connect_timeout: float | None = None) -> SweepResult:
    """Run (or ``resume``) a sweep; see the module docstring for the sweep folder."""
    t0 = time.time()
    if address is not None:      # refused before a sweep folder exists (ray.init retries for minutes)
        from exo_gym.sim.backend import CONNECT_TIMEOUT_S, check_address

        address = check_address(address, CONNECT_TIMEOUT_S if connect_timeout is None else connect_timeout)
    cpus = _local_cpus(address, workers)
    if resume is not None:
        sweep_dir, spec = _resumed_spec(resume, config, out, overwrite, time_budget_s)
        src = str(Path(resume) / "sweep_config.json")
        _check_resources(spec, cpus, src)
    else:
        sweep_dir, spec = _new_spec(config, out, overwrite, time_budget_s, cpus)
        src = str(config)

    # Ray first, then the folder: a cluster that will not take us, or a trial larger than every one of
    # its nodes, is refused before anything is written (a refused resume changes no file)
    _quiet_tune()
    started = _start_ray(address, workers)
    try:
        if address is not None:
            _check_resources(spec, _node_cpus(), src,
                             f"the largest node of the cluster at --address {address}")
        if resume is None:
            sweep_dir = _new_sweep(config, out, overwrite, spec, command)
        elif command:
            spec.setdefault("commands", []).append(command)
            atomic_write_json(sweep_dir / "sweep_config.json", spec)
    except BaseException:
        if started:
            import ray

            ray.shutdown()
        raise
    sweep_dir = sweep_dir.resolve()
    try:
        trials, total, budget_hit = _fit(spec, sweep_dir, resume, progress, t0)
        t_fit = time.time() - t0
        if _interrupted(sweep_dir / "tune", total, budget_hit):
            return SweepResult(dir=sweep_dir, interrupted=True)
        result = rank_trials(spec, sweep_dir, trials, progress, _DRIVER.get("budget_stopped", set()))
    finally:
        _DRIVER.pop("bar", None)
        if started:
            import ray

            ray.shutdown()
    _write_timing(sweep_dir, time.time() - t0, t_fit, trials)
    res = SweepResult(result)
    res["dir"], res["interrupted"] = sweep_dir, False
    return res


def _interrupted(tune_dir: Path, total: int, budget_hit: bool) -> bool:
    """Whether Tune stopped before every trial ended (Ctrl-C, a lost driver): read from the
    experiment state Tune saved last, since ``fit()`` returns the trials of an interrupted run
    as terminated."""
    if budget_hit:          # the budget ended the sweep: trials never started are not owed
        return False
    # the newest by the session time in the name: a restore touches the older files too, so
    # their mtimes do not tell the sessions apart
    files = sorted(tune_dir.glob("experiment_state-*.json"), key=lambda p: p.name)
    if not files:
        return True
    data = json.loads(files[-1].read_text())     # Tune's own file: NaN allowed
    statuses = []
    for entry in data.get("trial_data", []):
        t = entry[0] if isinstance(entry, (list, tuple)) else entry
        t = json.loads(t) if isinstance(t, str) else t
        statuses.append(t.get("status") if isinstance(t, dict) else None)
    if any(s not in ("TERMINATED", "ERROR") for s in statuses):
        return True
    return len(statuses) < total     # trials not started yet


def _tune_trials(grid) -> dict:
    """Tune's view of each trial: name -> status, parameters, last metrics, error."""
    out = {}
    analysis = grid._experiment_analysis      # the one place the trials' statuses are
    for t in analysis.trials:
        last = t.last_result or {}
        out[trial_name(t)] = {"tune_status": t.status, "config": dict(t.config),
                              "last_timesteps": last.get(TIME_ATTR),
                              "error": _trial_error(t) if t.status == "ERROR" else None,
                              "wall_time_s": round(float(last.get("time_total_s", 0.0)), 1) or None}
    return out


def _trial_error(trial) -> str:
    """The last line of a failed trial's traceback (Tune's error file), else a pointer to it."""
    try:
        text = Path(trial.error_file if hasattr(trial, "error_file") else "").read_text()
        lines = [ln for ln in text.strip().splitlines() if ln.strip()]
        return lines[-1][:300] if lines else "failed"
    except (OSError, TypeError):
        return "failed (see the trial's error.txt under tune/)"


# --- the command --------------------------------------------------------------------

def add_arguments(name: str, p) -> None:
    from exo_gym.cli.options import (
        add_address_options,
        add_out_option,
        add_quiet_option,
        positive_float,
        positive_int,
    )

    p.add_argument("--config", default=None, metavar="FILE",
                   help="the sweep config, YAML (docs: Sweeps); required unless --resume (no default)")
    p.add_argument("--resume", default=None, metavar="DIR",
                   help="continue the interrupted sweep in DIR: finished trials are kept, unfinished ones "
                        "resume from their checkpoints (default: start a new sweep)")
    add_out_option(p, "sweep-NAME", where="runs/sweep-NAME, NAME the config's name (else the file's stem)")
    p.add_argument("--time-budget-s", type=positive_float, default=None, metavar="S",
                   help="stop the trials after S seconds of wall time, then rank what they reached "
                        "(Ray Tune's time_budget_s; default: the config's time_budget_s, else none)")
    g = p.add_argument_group("where the trials run")
    add_address_options(g, "start one on this machine")
    g.add_argument("--workers", type=positive_int, default=None, metavar="N",
                   help="CPUs of the Ray instance started on this machine (default: all its cores); "
                        "trials at once = N / resources.cpu unless max_concurrent says fewer")
    add_quiet_option(p)
    p.add_argument("--json", action="store_true",
                   help="print sweep.json on stdout (default: the leaderboard)")


def _command(args) -> str:
    from exo_gym.cli.options import plugin_args

    parts = ["exo-gym", *plugin_args(args), "sweep"]
    for flag, v in (("--config", args.config), ("--resume", args.resume), ("--out", args.out),
                    ("--time-budget-s", args.time_budget_s), ("--address", args.address),
                    ("--connect-timeout", args.connect_timeout),
                    ("--workers", args.workers)):
        if v is not None:
            parts += [flag, f"{v:g}" if isinstance(v, float) else str(v)]
    if args.overwrite:
        parts.append("--overwrite")
    return " ".join(shlex.quote(p) for p in parts)


def run(name: str, args) -> int:
    if args.address is not None and args.workers is not None:
        raise ValueError("--workers sizes the Ray instance started here; with --address the cluster's "
                         "own CPUs count: give one of them")
    res = sweep(config=args.config, out=args.out, overwrite=args.overwrite, resume=args.resume,
                time_budget_s=args.time_budget_s, address=args.address, workers=args.workers,
                progress=not args.quiet, command=_command(args), connect_timeout=args.connect_timeout)
    d = res["dir"]
    if res["interrupted"]:
        from exo_gym.cli.options import plugin_args

        print(f"interrupted: resume with: "
              f"{shlex.join(['exo-gym', *plugin_args(args), 'sweep', '--resume', str(d)])}", file=sys.stderr)
        return 130
    if args.json:
        from exo_gym.cli.options import print_json

        print_json({k: v for k, v in res.items() if k not in ("dir", "interrupted")})
    else:
        print(leaderboard_markdown(res), end="")
        print(f"written to {d} (sweep.json, leaderboard.md, leaderboard.csv)")
    if not any(r["selection"] for r in res["trials"]) and res["evaluation"]["top_k"] > 0:
        print(f"exo-gym sweep: no trial left a model to evaluate; see {d / 'tune'}", file=sys.stderr)
        return 1
    return 0
