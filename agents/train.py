"""Train a PPO gain tuner on ``ExoLeg-v0`` with stable-baselines3.

:func:`train` is what ``exo-gym train`` runs.  The whole configuration (every ``--set`` key and
value, the env arguments, the size of the work against :mod:`exo_gym.sim.limits`) is checked
before the run folder (:mod:`agents.run_folder`) is created.  A new run saves a checkpoint at
step 0 before it trains, so a run that crashes or is killed can always be resumed (``--resume
DIR``: ``DIR/checkpoint``, ``reset_num_timesteps=False``) or started again in the same folder
(``--overwrite``).  Ctrl-C or SIGTERM save a checkpoint first.

The configuration is :mod:`agents.run_config`, the checks of the work's size
:mod:`agents.budget`, the callbacks :mod:`agents.callbacks`, the training VecEnvs :mod:`agents.vec`.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

from exo_gym.io import first_line

from .callbacks import (
    CheckpointCallback,
    ExoMetricsCallback,
    HeldOutEvalCallback,
    ProgressBarCallback,
    TimeLimitCallback,
)
from .checks import number
from .episodes import callback_seeds, env_objective, make_predict, open_env, rollout, summary_row
from .files import load_model, read_model_info, restore_vecnormalize
from .run_config import HYPERPARAM_DEFAULTS, eval_every
from .run_folder import RunFolder, new_folder, open_resume, resolve
from .run_readme import write_readme
from .vec import PREFERRED_BACKEND, NativeVecEnv, dummy_vec_env
from .zoo_format import normalize_kwargs, ppo_policy_kwargs, schedule

__all__ = ["train", "TrainResult", "make_venv"]


@dataclass
class TrainResult:
    """What :func:`train` returns: the run folder, the steps trained and the best held-out J."""

    run_dir: Path
    timesteps: int
    wall_time_s: float
    best_J: float
    interrupted: bool = False
    best_step: int | None = None
    requested: int | None = None


# --- the pieces of a run ----------------------------------------------------------------

def make_venv(env_kwargs: dict, n_envs: int, seed: int, backend: str = "auto"):
    """Training VecEnv: the native vector env behind :class:`agents.vec.NativeVecEnv`, or
    SB3's ``make_vec_env`` (DummyVecEnv of Monitor-wrapped envs); ``auto`` is the faster one
    (measured by ``python -m benchmarks.agents_speed`` in a source checkout).  The native one
    unbatches the infos of the envs whose episode ended only (``infos="ended"``): nothing in
    training reads the others."""
    from stable_baselines3.common.vec_env import VecMonitor

    if backend == "auto":
        backend = PREFERRED_BACKEND
    if backend == "native":
        return VecMonitor(NativeVecEnv(env_kwargs, n_envs, seed=seed, infos="ended"))
    return dummy_vec_env(env_kwargs, n_envs, seed=seed)


@contextlib.contextmanager
def _thread_settings(ex: dict):
    """torch's threads and the batch kernel's numba threads (numba.config.NUMBA_NUM_THREADS at most)
    for the run, and the caller's back afterwards (a training run inside a process, such as
    ``exo-gym bench``'s agents section, must not leave it on other thread counts)."""
    import numba
    import torch

    before = torch.get_num_threads(), numba.get_num_threads()
    torch.set_num_threads(int(ex["torch_threads"]))
    if ex.get("numba_threads", 0) > 0:
        numba.set_num_threads(min(int(ex["numba_threads"]), numba.config.NUMBA_NUM_THREADS))
    try:
        yield
    finally:
        torch.set_num_threads(before[0])
        numba.set_num_threads(before[1])


def _training_venv(conf: dict, stats, run: RunFolder):
    """The training VecEnv, under VecNormalize (restored from ``stats``, a resumed checkpoint's
    ``(path, statistics)``) if configured."""
    from stable_baselines3.common.vec_env import VecNormalize

    hp = conf["hyperparams"]
    venv = make_venv(conf["env_kwargs"], conf["n_envs"], conf["seed"], conf["exo_gym"]["vec_env"])
    nk = normalize_kwargs(hp.get("normalize"))
    if nk is not None:
        try:
            if stats is not None:
                venv = restore_vecnormalize(venv, stats[1], stats[0])
            else:
                venv = VecNormalize(venv, gamma=hp.get("gamma", HYPERPARAM_DEFAULTS["gamma"]), **nk)
        except BaseException:
            venv.close()
            raise
        run.vecnorm = venv
    return venv


def _build_model(conf: dict, venv, checkpoint: Path | None):
    """PPO on ``venv``: the checkpoint's model, or a new one of the configuration."""
    from stable_baselines3 import PPO

    if checkpoint is not None:
        return load_model(checkpoint / "model.zip", (venv.observation_space, venv.action_space),
                          conf["hyperparams"], env=venv)
    hp = dict(conf["hyperparams"])
    hp.pop("policy", None)
    hp.pop("normalize", None)
    pk = ppo_policy_kwargs(hp.pop("policy_kwargs", None))
    for k in ("learning_rate", "clip_range", "clip_range_vf"):
        if k in hp:
            hp[k] = schedule(hp[k])
    try:
        return PPO("MlpPolicy", venv, seed=conf["seed"], device="cpu", verbose=0, policy_kwargs=pk, **hp)
    except (AssertionError, TypeError, ValueError) as exc:    # what validate_config did not foresee
        msg = first_line(exc)
        raise ValueError(f"hyperparameters: PPO refused them: {msg}") from None


def _held_out_evaluation(conf: dict, run: RunFolder) -> tuple:
    """(``evaluate(model) -> summary row`` on the callback seeds, the env's gain space and
    objective, the evaluation envs to close): the training VecNormalize's observation
    statistics, frozen copies."""
    env_kwargs = conf["env_kwargs"]
    eval_seeds = callback_seeds(conf["exo_gym"]["eval_episodes"])
    probe = open_env(env_kwargs)
    objective = env_objective(probe)
    space = probe.unwrapped.space
    probe.close()
    eval_envs = [open_env(env_kwargs) for _ in range(min(16, len(eval_seeds)))]   # reused every time

    def evaluate_model(m):
        pred = make_predict(m, run.vecnorm)
        # the row needs the metrics only: no per-step gain arrays (mean_gains=False)
        return summary_row(rollout(pred, env_kwargs, eval_seeds, envs=eval_envs, mean_gains=False))

    return evaluate_model, space, objective, eval_envs


def _callbacks(conf: dict, run: RunFolder, done_before: int, progress: bool,
               resumed: bool = False, report=None) -> tuple[list, object, list]:
    """(callbacks: metrics, held-out evaluation, checkpoint[, time limit][, progress bar],
    the time-limit callback or None, the evaluation envs to close)."""
    ex, run_dir = conf["exo_gym"], run.dir
    evaluate_model, space, objective, eval_envs = _held_out_evaluation(conf, run)
    n_steps = int(conf["hyperparams"].get("n_steps", HYPERPARAM_DEFAULTS["n_steps"]))
    every = eval_every(ex["eval_freq"], conf["timesteps"], n_steps * conf["n_envs"])
    conf["eval_every"] = every
    best_info = read_model_info(run_dir / "best") if resumed else {}

    def on_evaluation(model, row):
        run.checkpoint(model)      # so the checkpoint reported is the model evaluated
        report(row, run_dir / "checkpoint")

    callbacks = [ExoMetricsCallback(space.params, space.to_array, objective.value,
                                    gain_rows=[space.spec.gains.row(n) for n in space.params]),
                 HeldOutEvalCallback(evaluate_model, every, run_dir, run.save_best,
                                     start_step=done_before if resumed else None,
                                     best=best_info.get("eval_J_mean"),
                                     on_evaluation=on_evaluation if report is not None else None),
                 CheckpointCallback(run.checkpoint, ex["checkpoint_freq"])]
    limit = None
    if ex.get("time_limit_min", 0) > 0:   # wall time of this training session
        limit = TimeLimitCallback(60.0 * ex["time_limit_min"])
        callbacks.append(limit)
    if progress:
        callbacks.append(ProgressBarCallback(conf["timesteps"], done_before,
                                             desc=f"{conf['mode']}-{conf['controller']}"))
    return callbacks, limit, eval_envs


@contextlib.contextmanager
def _no_distribution_checks():
    """torch.distributions without argument validation while training, restored after.

    SB3 builds a Gaussian for every policy call (each rollout step, each minibatch) and torch
    checks its arguments each time (finite mean, positive std): a tenth of a rollout step's
    policy time.  The checks only raise; skipping them changes no number.  A NaN still fails
    the run (the env refuses NaN actions)."""
    from torch.distributions import Distribution

    before = Distribution._validate_args
    Distribution.set_default_validate_args(False)
    try:
        yield
    finally:
        Distribution.set_default_validate_args(before)


def _learn(model, callbacks: list, remaining: int, progress: bool) -> bool:
    """``model.learn`` for ``remaining`` steps; returns True if Ctrl-C or SIGTERM interrupted it."""
    interrupted = False
    # signal handlers can only be set in the main thread (a Ray Tune trial runs train in another)
    main = threading.current_thread() is threading.main_thread()
    old_term = signal.getsignal(signal.SIGTERM) if main else None

    def _term(signum, frame):  # kill: same path as Ctrl-C
        raise KeyboardInterrupt

    if main:
        signal.signal(signal.SIGTERM, _term)
    with _no_distribution_checks():
        try:
            if remaining > 0:
                model.learn(total_timesteps=remaining, callback=callbacks, reset_num_timesteps=False,
                            log_interval=1)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            if main:
                signal.signal(signal.SIGTERM, old_term)
        if progress:
            callbacks[-1].close()
    return interrupted


# --- a run, start to end -------------------------------------------------------------------

def _open_run(mode, controller, scenario, timesteps, n_envs, seed, config, overrides, out, resume,
              overwrite: bool, trust_pickle: bool) -> tuple[RunFolder, Path | None, tuple | None]:
    """(the run's folder, the checkpoint to resume from or None, its VecNormalize statistics or None)."""
    if resume is not None:
        if overwrite:
            raise ValueError("--resume continues a run; --overwrite starts one again: give one of them")
        run_dir, conf, ck, stats = open_resume(resume, timesteps, trust_pickle)
        return RunFolder(run_dir, conf), ck, stats
    conf = resolve(mode, controller, scenario, timesteps, n_envs, seed, config, overrides)
    return RunFolder(new_folder(conf, out, overwrite), conf), None, None


def _start(run: RunFolder, venv, ck: Path | None):
    """The model, ready to learn: its first checkpoint saved (a new run), TensorBoard set up and
    config.json written as running.  A model PPO refuses leaves no empty new folder behind."""
    from stable_baselines3.common.logger import configure

    try:
        model = _build_model(run.conf, venv, ck)
    except BaseException:
        venv.close()
        if ck is None and run.dir.is_dir() and not any(run.dir.iterdir()):
            run.dir.rmdir()      # nothing was written: leave no empty folder behind
        raise
    if ck is not None:
        run.resume_clock(ck)
    else:
        run.freeze_base_gains()
        run.checkpoint(model)        # step 0: from now on the folder can always be resumed
    model.set_logger(configure(str(run.dir / "tb"), ["tensorboard"]))
    run.conf["status"] = "running"
    run.write_config()
    return model


def _close(venv, eval_envs: list) -> None:
    venv.close()
    for e in eval_envs:
        e.close()


def _finish(run: RunFolder, model, limit, interrupted: bool) -> float:
    """The last checkpoint, the final model (unless interrupted) and config.json's status;
    returns the run's wall time."""
    conf = run.conf
    run.checkpoint(model)
    if not interrupted:
        run.save(model, run.dir, "final")
    wall = run.wall_time()
    conf["status"] = ("interrupted" if interrupted else
                      "completed (time limit)" if limit is not None and limit.hit else "completed")
    conf["num_timesteps"] = int(model.num_timesteps)
    conf["wall_time_s"] = round(wall, 1)
    run.write_config()
    return wall


def _write_reports(run: RunFolder, history: list, interrupted: bool) -> dict:
    """TensorBoard's figures and README.md; returns ``best/model.json``."""
    figures = []
    try:
        from .tbexport import export_run

        figures = export_run(run.dir)
    except Exception as exc:  # figures are a convenience; never lose a finished run over them
        figures = [f"(export failed: {exc})"]
    best = read_model_info(run.dir / "best")
    write_readme(run.dir, run.conf, history, figures, interrupted, best)
    return best


def train(mode: str = "episodic", controller: str = "smc_irc", scenario=None, timesteps: int | None = None,
          n_envs: int | None = None, seed: int = 0, config=None, overrides=(), out=None, resume=None,
          progress: bool = True, command: str | None = None,
          time_limit_min: float | None = None, overwrite: bool = False,
          trust_pickle: bool = False, report=None) -> TrainResult:
    """Train (or resume) a run; see :mod:`agents.run_folder` for the run folder.

    Parameters
    ----------
    mode, controller, scenario : str
        The env's mode, controller and scenario (``None``: the config's ``env_kwargs.scenario``).
    timesteps, n_envs : int, optional
        Steps to train (all envs together) and parallel envs; default: the config's
        ``n_timesteps`` and ``n_envs``.  With ``resume``, ``timesteps`` sets a new total.
    seed : int
        PPO's seed; env ``i`` is first reset with ``seed + i``.
    config, overrides
        The config file (default ``agents/configs/MODE.yaml``) and ``--set KEY=VALUE`` items.
    out : path, optional
        The run folder (default: an unused ``runs/<mode>-<controller>-<scenario>-<seed>-<time>``).
    resume : path, optional
        A run folder to continue from its checkpoint (its own configuration).
    progress : bool
        A progress bar on stderr.
    command : str, optional
        The command line, recorded in ``config.json``.
    time_limit_min : float, optional
        Stop (and save) after this many minutes of this session.
    overwrite : bool
        Start again in a folder that holds files (an earlier run's are removed first).
    trust_pickle : bool
        ``resume`` may read a legacy ``vecnormalize.pkl`` (arrays only).
    report : callable, optional
        ``report(row, checkpoint_dir)`` after every held-out evaluation (``row``: its
        :func:`agents.episodes.summary_row` with ``timesteps``), once a checkpoint of the evaluated
        model has been saved in ``checkpoint_dir``: what ``exo-gym sweep`` reports to Ray Tune.

    Returns
    -------
    TrainResult

    Raises
    ------
    ValueError
        One line, before the run folder is created, for any bad option or configuration value;
        one line with the step and how to go on if training itself stops on one.
    """
    if time_limit_min is not None:
        number(time_limit_min, "--time-limit (minutes)", 0.0)
    run, ck, stats = _open_run(mode, controller, scenario, timesteps, n_envs, seed, config, overrides,
                               out, resume, overwrite, trust_pickle)
    conf = run.conf
    if command:
        conf.setdefault("commands", []).append(command)
    if time_limit_min is not None:
        conf["exo_gym"]["time_limit_min"] = float(time_limit_min)
    with _thread_settings(conf["exo_gym"]):
        return _train_in(run, ck, stats, conf, progress, report)


def _train_in(run: RunFolder, ck, stats, conf: dict, progress, report) -> TrainResult:
    """The training of :func:`train` once its run folder is open."""
    venv = _training_venv(conf, stats, run)
    model = _start(run, venv, ck)
    done_before = int(model.num_timesteps)
    callbacks, limit, eval_envs = _callbacks(conf, run, done_before, progress, resumed=ck is not None,
                                             report=report)
    try:
        interrupted = _learn(model, callbacks, max(0, conf["timesteps"] - done_before), progress)
    except Exception as exc:
        run.record_crash(model, exc)
        _close(venv, eval_envs)
        if isinstance(exc, ValueError):
            raise ValueError(f"training stopped at step {model.num_timesteps}: {first_line(exc)}; "
                             f"{run.restart_hint()}") from exc
        print(f"exo-gym train: the run stopped at step {model.num_timesteps}; {run.restart_hint()}",
              file=sys.stderr)
        raise
    wall = _finish(run, model, limit, interrupted)
    _close(venv, eval_envs)
    evalcb = callbacks[1]
    best = _write_reports(run, evalcb.history, interrupted)
    return TrainResult(run.dir, int(model.num_timesteps), wall, float(evalcb.best), interrupted,
                       best.get("timesteps"), conf["timesteps"])
