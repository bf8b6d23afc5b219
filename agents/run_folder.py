"""The folder of a training run: its configuration, creation, resumption and saved models.

A run folder ``runs/<mode>-<controller>-<scenario>-<seed>-<timestamp>/`` holds::

    config.json          the resolved configuration (hyperparameters, env kwargs, seeds, versions)
    model.zip            the final model (SB3 format; read it with agents.files.load_model)
    model.json           which model it is and the step it was saved at
    vecnormalize.json    its VecNormalize statistics (plain JSON, see agents.files)
    best/                model.zip + model.json + vecnormalize.json of the best held-out evaluation
    checkpoint/          model.zip + vecnormalize.json + state.json of the last checkpoint
    tb/                  TensorBoard event files
    eval_history.csv     held-out evaluations during training (also .json)
    figures/             TensorBoard scalars exported to PNG
    base_gains.json      the run's copy of a gains file given in env_kwargs
    README.md            a summary

:func:`resolve` makes (and checks in full) the configuration of a new run, :func:`new_folder`
its folder; :func:`open_resume` reads and checks a folder to continue.  :class:`RunFolder`
writes the files while the run trains, each atomically.
"""

from __future__ import annotations

import math
import platform
import shutil
import time
from pathlib import Path

from exo_gym.io import atomic_write_json, atomic_write_text, first_line, read_json
from exo_gym.sim import limits
from exo_gym.sim.stats import EVAL_SEED_BASE

from .budget import check_run
from .checks import count
from .files import (
    BASE_GAINS,
    LEGACY_STATS_FILE,
    MODEL_INFO,
    STATS_FILE,
    read_run_config,
    read_stats,
    save_model_atomic,
    save_vecnormalize_atomic,
    stats_path,
    write_model_info,
)
from .run_config import CONFIG_DIR, ENV_ID, HYPERPARAM_DEFAULTS, load_config, validate_config
from .zoo_format import normalize_kwargs

__all__ = ["resolve", "unused_folder", "new_folder", "open_resume", "RunFolder"]

#: what the files of a run are called; ``--overwrite`` removes these (and only these) first
RUN_FILES = ("config.json", "model.zip", MODEL_INFO, STATS_FILE, LEGACY_STATS_FILE, "README.md",
             "eval_history.csv", "eval_history.json", BASE_GAINS)
RUN_DIRS = ("best", "checkpoint", "tb", "figures")


# --- a new run -----------------------------------------------------------------------

def _scenario_label(scenario) -> str:
    s = str(scenario)
    return Path(s).stem if s.endswith(".json") else s


def _versions() -> dict:
    import gymnasium
    import numpy as np
    import stable_baselines3
    import torch

    import exo_gym

    return {"exo_gym": exo_gym.__version__, "stable_baselines3": stable_baselines3.__version__,
            "gymnasium": gymnasium.__version__, "torch": torch.__version__,
            "numpy": np.__version__, "python": platform.python_version()}


def resolve(mode, controller, scenario, timesteps, n_envs, seed, config=None, overrides=()) -> dict:
    """The resolved configuration of a new run (what config.json holds), checked in full.

    Parameters
    ----------
    mode, controller, scenario, timesteps, n_envs, seed, config, overrides
        As :func:`agents.train.train` takes them.

    Returns
    -------
    dict
        mode, controller, scenario label, seed, timesteps, n_envs, env id and kwargs, the
        hyperparameters and ``exo_gym`` options, the config file, overrides, seeds and versions.

    Raises
    ------
    ValueError
        One line naming the key or option; :class:`exo_gym.sim.limits.LimitError` for work over
        the limits.  Nothing is written.
    """
    from exo_gym.control.registry import CONTROLLERS

    if controller not in CONTROLLERS:
        raise ValueError(f"controller must be one of {list(CONTROLLERS)}, got {controller!r}")
    cfg = load_config(mode, config, overrides)
    hp = cfg["hyperparams"]
    env_kwargs = dict(cfg["exo_gym"].pop("env_kwargs"))
    env_kwargs.update(mode=mode, controller=controller)
    if scenario is not None:
        env_kwargs["scenario"] = scenario
    env_kwargs.setdefault("scenario", "nominal")
    timesteps = count(timesteps if timesteps is not None else
                      hp.get("n_timesteps", HYPERPARAM_DEFAULTS["n_timesteps"]), "--timesteps")
    n_envs = count(n_envs if n_envs is not None else hp.get("n_envs", HYPERPARAM_DEFAULTS["n_envs"]),
                   "--n-envs")
    seed = limits.check_seed(seed, "--seed")
    if seed + n_envs - 1 >= 2**63:        # env i is reset with seed + i
        raise ValueError(f"--seed must be in [0, 2**63 - {n_envs}] with {n_envs} envs (env i is reset "
                         f"with seed + i, below 2**63), got {seed}")
    hp.pop("n_timesteps", None)
    hp.pop("n_envs", None)
    conf = {"mode": mode, "controller": controller, "scenario": _scenario_label(env_kwargs["scenario"]),
            "seed": int(seed), "timesteps": timesteps, "n_envs": n_envs, "env_id": ENV_ID,
            "env_kwargs": env_kwargs, "hyperparams": hp, "exo_gym": cfg["exo_gym"],
            "config_file": str(config) if config else str(CONFIG_DIR / f"{mode}.yaml"),
            "overrides": list(overrides or ()),
            "seeds": {"ppo": int(seed), "train_env_i": f"{seed} + i (reset seed of env i; scenario draws "
                      "follow from it)", "eval_callback_scenario_seeds": f"{EVAL_SEED_BASE} + k"},
            "versions": _versions()}
    check_run(conf)   # bad env arguments and oversized work fail here, before a run folder exists
    return conf


def unused_folder(base: Path, name: str) -> Path:
    """``base/name``, or ``base/name-2``, ``-3``, ... if it exists: a default output folder (named by
    the time, to the second) never collides with an earlier command's."""
    path, k = Path(base) / name, 2
    while path.exists():
        path, k = Path(base) / f"{name}-{k}", k + 1
    return path


def new_folder(conf: dict, out, overwrite: bool) -> Path:
    """The folder of a new run: ``out``, else an unused ``runs/<name>``; with ``overwrite`` an
    earlier run's files (and only those) are removed first."""
    from exo_gym.cli.options import run_dir as out_folder
    from exo_gym.cli.options import timestamp

    name = f"{conf['mode']}-{conf['controller']}-{conf['scenario']}-{conf['seed']}-{timestamp()}"
    run_dir = out_folder(out if out else str(unused_folder(Path("runs"), name)), name, overwrite)
    if overwrite:
        _clear_run(run_dir)
    conf["run_dir"] = str(run_dir)
    return run_dir


def _clear_run(run_dir: Path) -> None:
    """``--overwrite`` of a folder that holds a run: remove that run's files (and no others)."""
    if not (run_dir / "config.json").is_file() and not (run_dir / "checkpoint").is_dir():
        return
    for name in RUN_FILES:
        (run_dir / name).unlink(missing_ok=True)
    for name in RUN_DIRS:
        if (run_dir / name).is_dir():
            shutil.rmtree(run_dir / name)


# --- a run to resume --------------------------------------------------------------------

def _read_resumable(run_dir: Path) -> dict:
    """The config.json of a folder that has a checkpoint to resume from."""
    if not (run_dir / "config.json").is_file():
        hint = (" (a new run that stopped before its first save: start it again with --out "
                f"{run_dir} --overwrite)" if (run_dir / "checkpoint").is_dir() else "")
        raise ValueError(f"--resume: {run_dir} is not a run folder (no config.json){hint}")
    conf = read_run_config(run_dir / "config.json")
    if not (run_dir / "checkpoint" / "model.zip").is_file():
        raise ValueError(f"--resume: {run_dir} has no checkpoint/model.zip to resume from; start it again "
                         f"with --out {run_dir} --overwrite")
    for k in ("mode", "controller", "timesteps", "n_envs", "seed", "hyperparams", "exo_gym"):
        if k not in conf:
            raise ValueError(f"run config {run_dir / 'config.json'}: no {k!r}")
    return conf


def _check_best_info(run_dir: Path) -> None:
    """``best/model.json``, which a resumed run reads for the J to beat: refused (naming
    ``--resume`` and the file) before the run's files are touched if it is not a JSON object
    with a finite ``eval_J_mean`` (``null``: no J to beat, as strict JSON writes a non-finite one)."""
    p = run_dir / "best" / "model.json"
    if not p.exists():
        return
    info = read_json(p, "--resume: best model info")
    j = info.get("eval_J_mean") if isinstance(info, dict) else None
    finite = j is None or (isinstance(j, (int, float)) and not isinstance(j, bool) and math.isfinite(j))
    if not isinstance(info, dict) or "eval_J_mean" not in info or not finite:
        raise ValueError(f"--resume: best model info {p} is not a JSON object with a finite eval_J_mean; "
                         "restore it, or start again with --overwrite")


def _check_history_and_state(run_dir: Path) -> None:
    """``eval_history.json`` and ``checkpoint/state.json``, which a resumed run reads once its
    training has started: refused (naming ``--resume`` and the file) before anything is written."""
    hist = run_dir / "eval_history.json"
    if hist.exists():
        h = read_json(hist, "--resume: evaluation history")
        if not isinstance(h, list) or not all(isinstance(r, dict) and "J_mean" in r and "timesteps" in r
                                              for r in h):
            raise ValueError(f"--resume: evaluation history {hist}: expected a list of evaluations; "
                             "restore it, or start again with --overwrite")
    sp = run_dir / "checkpoint" / "state.json"
    if sp.exists():
        state = read_json(sp, "--resume: checkpoint state")
        wall = state.get("wall_time_s", 0.0) if isinstance(state, dict) else None
        if isinstance(wall, bool) or not isinstance(wall, (int, float)) or not math.isfinite(wall):
            raise ValueError(f"--resume: checkpoint state {sp} is not a JSON object with a finite "
                             "wall_time_s; restore it, or start again with --overwrite")


def open_resume(resume, timesteps, trust_pickle: bool) -> tuple[Path, dict, Path, tuple | None]:
    """(run folder, its configuration checked again, its checkpoint folder, the checkpoint's
    VecNormalize ``(path, statistics)`` or None) of ``--resume DIR``."""
    run_dir = Path(resume)
    conf = _read_resumable(run_dir)
    ck = run_dir / "checkpoint"
    if timesteps is not None:
        conf["timesteps"] = count(timesteps, "--timesteps")
    cfg = {"hyperparams": dict(conf["hyperparams"]), "exo_gym": {**conf["exo_gym"], "env_kwargs":
                                                                     conf["env_kwargs"]}}
    validate_config(cfg, str(run_dir / "config.json"))
    for k in ("timesteps", "n_envs"):
        count(conf[k], f"run config {run_dir / 'config.json'}: {k}")
    limits.check_seed(conf["seed"], f"run config {run_dir / 'config.json'}: seed")
    if isinstance(conf["env_kwargs"].get("gains"), str) and (run_dir / BASE_GAINS).is_file():
        conf["env_kwargs"]["gains"] = str(run_dir / BASE_GAINS)   # wherever the folder has moved
    check_run(conf)
    _check_best_info(run_dir)
    _check_history_and_state(run_dir)
    stats = None
    if normalize_kwargs(conf["hyperparams"].get("normalize")) is not None:
        sp = stats_path(ck, trust_pickle)
        if sp is None:
            raise ValueError(f"--resume: {ck} has no {STATS_FILE} (the run normalises with VecNormalize)")
        stats = (sp, read_stats(sp, trust_pickle))
    conf["run_dir"] = str(run_dir)   # informative only: paths come from the command line
    return run_dir, conf, ck, stats


# --- the files of a running run ----------------------------------------------------------

class RunFolder:
    """A run's folder while it trains: its configuration, its live VecNormalize and the atomic
    savers of its models (final, ``best/``, ``checkpoint/``)."""

    def __init__(self, run_dir: Path, conf: dict) -> None:
        self.dir = run_dir
        self.conf = conf
        self.vecnorm = None       # the training VecNormalize, if the run normalises
        self.wall0 = 0.0          # wall time of earlier sessions (resume)
        self.t_start = time.time()

    def wall_time(self) -> float:
        """Seconds of training, earlier sessions included."""
        return self.wall0 + time.time() - self.t_start

    def resume_clock(self, checkpoint: Path) -> None:
        """Count the wall time of the sessions before the checkpoint's (its state.json)."""
        sp = checkpoint / "state.json"
        state = read_json(sp, "checkpoint state") if sp.is_file() else {}
        self.wall0 = float(state.get("wall_time_s", 0.0)) if isinstance(state, dict) else 0.0

    def write_config(self) -> None:
        """``config.json``: the configuration and the run's status."""
        atomic_write_json(self.dir / "config.json", self.conf)

    def freeze_base_gains(self) -> None:
        """A gains file in env_kwargs (e.g. a tuning result as the action's centre) is copied into the
        run folder: the policy's actions mean nothing without it, and the original may be overwritten."""
        g = self.conf["env_kwargs"].get("gains")
        if isinstance(g, str) and Path(g).is_file():
            copy = self.dir / BASE_GAINS
            atomic_write_text(copy, Path(g).read_text())
            self.conf["env_kwargs"]["gains"] = str(copy)
            self.conf["base_gains_source"] = g

    def save(self, model, folder: Path, kind: str, state: bool = False, extra: dict | None = None) -> None:
        """``folder/``: the VecNormalize statistics, ``model.zip``, ``model.json`` (and ``state.json``)."""
        # VecNormalize first: a model.zip is never newer than the stats it needs
        if self.vecnorm is not None:
            save_vecnormalize_atomic(self.vecnorm, folder / STATS_FILE)
            (folder / LEGACY_STATS_FILE).unlink(missing_ok=True)   # an older run's pickle: now stale
        save_model_atomic(model, folder / "model.zip")
        # no times in model.json: it is a result file (same seed, same bytes); state.json has them
        write_model_info(folder, {"kind": kind, "timesteps": int(model.num_timesteps),
                                  "requested_timesteps": self.conf["timesteps"], **(extra or {})})
        if state:
            atomic_write_json(folder / "state.json", {"num_timesteps": int(model.num_timesteps),
                                                       "wall_time_s": round(self.wall_time(), 2),
                                                       "time": time.strftime("%Y-%m-%d %H:%M:%S")})

    def checkpoint(self, model) -> None:
        """``checkpoint/``: what ``--resume`` continues from."""
        self.save(model, self.dir / "checkpoint", "checkpoint", state=True)

    def save_best(self, model, row: dict) -> None:
        """``best/``: the model of the best held-out evaluation ``row``."""
        self.save(model, self.dir / "best", "best",
                  extra={"eval_J_mean": row["J_mean"],
                         "eval_episodes": self.conf["exo_gym"]["eval_episodes"],
                         "selected_from": "held-out evaluations at step 0, every eval_every steps "
                                          "and at the end"})

    def record_crash(self, model, exc: BaseException) -> None:
        """Record in config.json that (and why) the run stopped; the last checkpoint stays as it was."""
        self.conf["status"] = (f"crashed at step {int(model.num_timesteps)} "
                               f"({type(exc).__name__}: {first_line(exc)})")
        self.conf["num_timesteps"] = int(model.num_timesteps)
        try:
            self.write_config()
        except OSError:
            pass   # the original error matters more

    def restart_hint(self) -> str:
        """How to go on after a crash: resume from the last checkpoint, or start again."""
        step = None
        sp = self.dir / "checkpoint" / "state.json"
        if sp.is_file():
            try:
                step = read_json(sp, "checkpoint state").get("num_timesteps")
            except (ValueError, AttributeError):
                step = None
        resume = (f"resume from the checkpoint of step {step} with --resume {self.dir}, or "
                  if step is not None else "")
        return f"{resume}start again with --out {self.dir} --overwrite"
