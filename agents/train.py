"""Train a PPO gain tuner on ``ExoLeg-v0`` with stable-baselines3.

:func:`train` is what ``exo-gym train`` runs.  A run folder
``runs/<mode>-<controller>-<scenario>-<seed>-<timestamp>/`` holds::

    config.json          the resolved configuration (hyperparameters, env kwargs, seeds, versions)
    model.zip            the final model (SB3 format: PPO.load)
    vecnormalize.pkl     its VecNormalize statistics (VecNormalize.load)
    best/                model.zip + vecnormalize.pkl of the best held-out evaluation
    checkpoint/          model.zip + vecnormalize.pkl + state.json of the last checkpoint
    tb/                  TensorBoard event files
    eval_history.csv     held-out evaluations during training (also .json)
    figures/             TensorBoard scalars exported to PNG
    README.md            a summary

``--resume DIR`` loads ``DIR/checkpoint`` and continues the step count
(``reset_num_timesteps=False``).  Ctrl-C or SIGTERM save a checkpoint first.
"""

from __future__ import annotations

import ast
import json
import platform
import signal
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from exo_gym.io import atomic_write_json, atomic_write_text

from .evaluate import (
    EVAL_SEED_BASE,
    callback_seeds,
    env_objective,
    make_predict,
    open_env,
    rollout,
    summary_row,
)

__all__ = ["ENV_ID", "load_config", "apply_overrides", "train", "TrainResult", "make_venv",
           "CONFIG_DIR", "TRAIN_DEFAULTS"]

ENV_ID = "ExoLeg-v0"
CONFIG_DIR = Path(__file__).with_name("configs")
MODES = ("episodic", "schedule")
BASE_GAINS = "base_gains.json"   # the run's copy of a gains file given in env_kwargs
#: options of the ``exo_gym`` section of a config file
TRAIN_DEFAULTS = {"eval_freq": 10_000, "eval_episodes": 8, "checkpoint_freq": 10_000,
                  "torch_threads": 1, "numba_threads": 0, "vec_env": "auto", "time_limit_min": 0,
                  "env_kwargs": {}}
_ZOO_KEYS = {"n_envs", "n_timesteps", "policy", "normalize", "policy_kwargs"}
_NORMALIZE_KEYS = {"norm_obs", "norm_reward", "clip_obs", "clip_reward", "epsilon"}


# --- configuration -------------------------------------------------------------

def _ppo_keys() -> set[str]:
    import inspect

    from stable_baselines3 import PPO

    own = {"self", "policy", "env", "seed", "device", "tensorboard_log", "verbose", "_init_setup_model"}
    return set(inspect.signature(PPO.__init__).parameters) - own


def _literal_call(text: str, what: str) -> dict:
    """``"dict(a=1, b=nn.ReLU)"`` -> ``{"a": 1, "b": "nn.ReLU"}`` without eval (rl-zoo3 writes these)."""
    try:
        node = ast.parse(text.strip(), mode="eval").body
    except SyntaxError:
        raise ValueError(f"{what}: cannot parse {text!r}") from None
    if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict"
            and not node.args):
        raise ValueError(f"{what}: expected dict(key=value, ...), got {text!r}")
    out = {}
    for kw in node.keywords:
        if isinstance(kw.value, ast.Attribute):
            out[kw.arg] = ast.unparse(kw.value)
        else:
            try:
                out[kw.arg] = ast.literal_eval(kw.value)
            except ValueError:
                raise ValueError(f"{what}: {kw.arg} must be a literal, got {ast.unparse(kw.value)}") from None
    return out


def normalize_kwargs(value) -> dict | None:
    """rl-zoo3's ``normalize`` (bool, dict or ``"dict(...)"``) -> VecNormalize kwargs or None."""
    if value is None or value is False:
        return None
    if value is True:
        return {"norm_obs": True, "norm_reward": True}
    d = _literal_call(value, "normalize") if isinstance(value, str) else value
    if not isinstance(d, dict):
        raise ValueError(f"normalize must be true/false or dict(norm_obs=..., norm_reward=...), "
                         f"got {value!r}")
    bad = set(d) - _NORMALIZE_KEYS
    if bad:
        raise ValueError(f"normalize: unknown key {sorted(bad)[0]!r} "
                         f"(valid: {', '.join(sorted(_NORMALIZE_KEYS))})")
    return dict(d)


def _policy_kwargs(value) -> dict:
    import torch.nn as nn

    d = _literal_call(value, "policy_kwargs") if isinstance(value, str) else dict(value or {})
    act = d.get("activation_fn")
    if isinstance(act, str):
        name = act.split(".")[-1]
        cls = getattr(nn, name, None) or {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}.get(name.lower())
        if cls is None:
            raise ValueError(f"policy_kwargs.activation_fn: unknown activation {act!r}")
        d["activation_fn"] = cls
    return d


def _schedule(value):
    """rl-zoo3's ``"lin_3e-4"`` -> linear decay to 0; numbers pass through."""
    if isinstance(value, str) and value.startswith("lin_"):
        v0 = float(value[4:])
        return lambda progress_remaining: progress_remaining * v0
    return value


def _set_dotted(d: dict, key: str, value) -> None:
    parts = key.split(".")
    for p in parts[:-1]:
        if not isinstance(d.get(p), dict):
            d[p] = {}
        d = d[p]
    d[parts[-1]] = value


def apply_overrides(config: dict, overrides) -> dict:
    """``["learning_rate=1e-3", "env_kwargs.duration=2"]`` applied to a loaded config (in place)."""
    import yaml

    for item in overrides or ():
        if "=" not in item:
            raise ValueError(f"--set expects KEY=VALUE, got {item!r}")
        key, text = item.split("=", 1)
        key = key.strip()
        value = yaml.safe_load(text) if text.strip() else None
        if isinstance(value, str):   # YAML reads 1e-3 as a string (no dot): take it as the number
            try:
                value = float(value)
            except ValueError:
                pass
        section = "exo_gym" if key.split(".")[0] in TRAIN_DEFAULTS else "hyperparams"
        _set_dotted(config[section], key, value)
    return config


def load_config(mode: str, path=None, overrides=()) -> dict:
    """Hyperparameters (rl-zoo3 format, key ``ExoLeg-v0``) and ``exo_gym`` options, validated.

    Returns ``{"hyperparams": {...}, "exo_gym": {...}}``.
    """
    import yaml

    if mode not in MODES:
        raise ValueError(f"mode must be one of {list(MODES)}, got {mode!r}")
    path = Path(path) if path else CONFIG_DIR / f"{mode}.yaml"
    if not path.exists():
        raise ValueError(f"config file {path} does not exist")
    text = path.read_text()
    try:
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise ValueError(f"config file {path} is not valid {path.suffix[1:].upper()}: "
                         f"{str(exc).splitlines()[0]}") from None
    if not isinstance(data, dict) or ENV_ID not in data:
        raise ValueError(f"config file {path} needs a top-level key {ENV_ID!r} (rl-zoo3 format)")
    cfg = {"hyperparams": dict(data[ENV_ID] or {}),
           "exo_gym": {**TRAIN_DEFAULTS, "env_kwargs": {}, **(data.get("exo_gym") or {})}}
    apply_overrides(cfg, overrides)
    validate_config(cfg)
    return cfg


def validate_config(cfg: dict) -> None:
    """Raise ValueError for a config section or key that PPO or exo-gym would not accept."""
    hp, ex = cfg["hyperparams"], cfg["exo_gym"]
    valid = _ZOO_KEYS | _ppo_keys()
    if "env_kwargs" in hp:
        raise ValueError("config: env_kwargs belongs in the exo_gym section (rl-zoo3 passes a "
                         f"{ENV_ID} section to PPO and takes env arguments from --env-kwargs)")
    for k in hp:
        if k not in valid:
            raise ValueError(f"config: unknown hyperparameter {k!r}")
    for k in ex:
        if k not in TRAIN_DEFAULTS:
            raise ValueError(f"config: unknown exo_gym option {k!r} (valid: {', '.join(TRAIN_DEFAULTS)})")
    if hp.get("policy", "MlpPolicy") != "MlpPolicy":
        raise ValueError(f"config: policy must be MlpPolicy, got {hp['policy']!r}")
    for k in ("n_envs", "n_timesteps", "n_steps", "batch_size", "n_epochs"):
        if k in hp and (not isinstance(hp[k], (int, float)) or hp[k] <= 0 or int(hp[k]) != hp[k]):
            raise ValueError(f"config: {k} must be a positive integer, got {hp[k]!r}")
    for k in ("eval_freq", "eval_episodes", "checkpoint_freq", "torch_threads"):
        if not isinstance(ex[k], int) or ex[k] <= 0:
            raise ValueError(f"config: exo_gym.{k} must be a positive integer, got {ex[k]!r}")
    if not isinstance(ex["numba_threads"], int) or ex["numba_threads"] < 0:
        raise ValueError(f"config: exo_gym.numba_threads must be an integer >= 0 (0: numba's default), "
                         f"got {ex['numba_threads']!r}")
    tl = ex["time_limit_min"]
    if not isinstance(tl, (int, float)) or isinstance(tl, bool) or not np.isfinite(tl) or tl < 0:
        raise ValueError(f"config: exo_gym.time_limit_min must be >= 0 (0: no limit), got {tl!r}")
    if ex["vec_env"] not in ("auto", "native", "dummy"):
        raise ValueError(f"config: exo_gym.vec_env must be auto, native or dummy, got {ex['vec_env']!r}")
    if not isinstance(ex["env_kwargs"], dict):
        raise ValueError("config: exo_gym.env_kwargs must be a mapping")
    normalize_kwargs(hp.get("normalize"))
    _policy_kwargs(hp.get("policy_kwargs"))


# --- environments ------------------------------------------------------------------

def make_venv(env_kwargs: dict, n_envs: int, seed: int, backend: str = "auto"):
    """Training VecEnv: the native vector env behind :class:`agents.vec.NativeVecEnv`, or
    SB3's ``make_vec_env`` (DummyVecEnv of Monitor-wrapped envs); ``auto`` is the faster one
    (measured by :func:`agents.bench.bench`)."""
    from stable_baselines3.common.vec_env import VecMonitor

    from .vec import PREFERRED_BACKEND, NativeVecEnv, dummy_vec_env

    if backend == "auto":
        backend = PREFERRED_BACKEND
    if backend == "native":
        return VecMonitor(NativeVecEnv(env_kwargs, n_envs, seed=seed))
    return dummy_vec_env(env_kwargs, n_envs, seed=seed)


# --- the run ---------------------------------------------------------------------------

@dataclass
class TrainResult:
    run_dir: Path
    timesteps: int
    wall_time_s: float
    best_J: float
    interrupted: bool = False


def _scenario_label(scenario) -> str:
    s = str(scenario)
    return Path(s).stem if s.endswith(".json") else s


def _versions() -> dict:
    import gymnasium
    import stable_baselines3
    import torch

    import exo_gym

    return {"exo_gym": exo_gym.__version__, "stable_baselines3": stable_baselines3.__version__,
            "gymnasium": gymnasium.__version__, "torch": torch.__version__,
            "numpy": np.__version__, "python": platform.python_version()}


def resolve(mode, controller, scenario, timesteps, n_envs, seed, config=None, overrides=()) -> dict:
    """The resolved configuration of a new run (what config.json holds)."""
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
    timesteps = int(timesteps if timesteps is not None else hp.get("n_timesteps", 100_000))
    n_envs = int(n_envs if n_envs is not None else hp.get("n_envs", 8))
    if timesteps <= 0:
        raise ValueError(f"timesteps must be > 0, got {timesteps}")
    if n_envs <= 0:
        raise ValueError(f"n_envs must be > 0, got {n_envs}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    hp.pop("n_timesteps", None)
    hp.pop("n_envs", None)
    open_env(env_kwargs).close()   # bad env arguments fail here, before a run folder exists
    return {"mode": mode, "controller": controller, "scenario": _scenario_label(env_kwargs["scenario"]),
            "seed": int(seed), "timesteps": timesteps, "n_envs": n_envs, "env_id": ENV_ID,
            "env_kwargs": env_kwargs, "hyperparams": hp, "exo_gym": cfg["exo_gym"],
            "config_file": str(config) if config else str(CONFIG_DIR / f"{mode}.yaml"),
            "overrides": list(overrides or ()),
            "seeds": {"ppo": int(seed), "train_env_i": f"{seed} + i (reset seed of env i; scenario draws "
                      "follow from it)", "eval_callback_scenario_seeds": f"{EVAL_SEED_BASE} + k"},
            "versions": _versions()}


class _Run:
    """The live objects of a run and the atomic savers."""

    def __init__(self, run_dir: Path, conf: dict) -> None:
        self.dir = run_dir
        self.conf = conf
        self.venv = None
        self.vecnorm = None
        self.wall0 = 0.0          # wall time of earlier sessions (resume)
        self.t_start = time.time()

    def wall_time(self) -> float:
        return self.wall0 + time.time() - self.t_start

    def save(self, model, folder: Path, state: bool = False) -> None:
        from .callbacks import save_model_atomic, save_vecnormalize_atomic

        # VecNormalize first: a model.zip is never newer than the stats it needs
        if self.vecnorm is not None:
            save_vecnormalize_atomic(self.vecnorm, folder / "vecnormalize.pkl")
        save_model_atomic(model, folder / "model.zip")
        if state:
            atomic_write_json(folder / "state.json", {"num_timesteps": int(model.num_timesteps),
                                                       "wall_time_s": round(self.wall_time(), 2),
                                                       "time": time.strftime("%Y-%m-%d %H:%M:%S")})

    def checkpoint(self, model) -> None:
        self.save(model, self.dir / "checkpoint", state=True)


def _build_model(conf: dict, venv, checkpoint: Path | None):
    from stable_baselines3 import PPO

    hp = dict(conf["hyperparams"])
    hp.pop("policy", None)
    hp.pop("normalize", None)
    pk = _policy_kwargs(hp.pop("policy_kwargs", None))
    for k in ("learning_rate", "clip_range"):
        if k in hp:
            hp[k] = _schedule(hp[k])
    if checkpoint is not None:
        return PPO.load(checkpoint / "model.zip", env=venv, device="cpu")
    return PPO("MlpPolicy", venv, seed=conf["seed"], device="cpu", verbose=0, policy_kwargs=pk, **hp)


def _open_run(resume, mode, controller, scenario, timesteps, n_envs, seed, config, overrides, out):
    if resume is not None:
        run_dir = Path(resume)
        if (run_dir / "config.json").exists() is False:
            raise ValueError(f"--resume: {run_dir} is not a run folder (no config.json)")
        conf = json.loads((run_dir / "config.json").read_text())
        ck = run_dir / "checkpoint"
        if not (ck / "model.zip").exists():
            raise ValueError(f"--resume: {run_dir} has no checkpoint/model.zip to resume from")
        if timesteps is not None:
            if timesteps <= 0:
                raise ValueError(f"timesteps must be > 0, got {timesteps}")
            conf["timesteps"] = int(timesteps)
        return run_dir, conf, ck
    conf = resolve(mode, controller, scenario, timesteps, n_envs, seed, config, overrides)
    from exo_gym.cli.options import timestamp

    name = f"{mode}-{controller}-{conf['scenario']}-{seed}-{timestamp()}"
    run_dir = Path(out) if out else Path("runs") / name
    if (run_dir / "config.json").exists():
        raise ValueError(f"{run_dir} already holds a run (use --resume {run_dir} to continue it)")
    run_dir.mkdir(parents=True, exist_ok=True)
    conf["run_dir"] = str(run_dir)
    _freeze_base_gains(conf, run_dir)
    return run_dir, conf, None


def _freeze_base_gains(conf: dict, run_dir: Path) -> None:
    """A gains file in env_kwargs (e.g. a tuning result as the action's centre) is copied into the
    run folder: the policy's actions mean nothing without it, and the original may be overwritten."""
    g = conf["env_kwargs"].get("gains")
    if isinstance(g, str) and Path(g).is_file():
        copy = run_dir / BASE_GAINS
        atomic_write_text(copy, Path(g).read_text())
        conf["env_kwargs"]["gains"] = str(copy)
        conf["base_gains_source"] = g


def train(mode: str = "episodic", controller: str = "smc_irc", scenario=None, timesteps: int | None = None,
          n_envs: int | None = None, seed: int = 0, config=None, overrides=(), out=None, resume=None,
          progress: bool = True, command: str | None = None,
          time_limit_min: float | None = None) -> TrainResult:
    """Train (or resume) a run; see the module docstring for the run folder."""
    from stable_baselines3.common.logger import configure

    run_dir, conf, ck = _open_run(resume, mode, controller, scenario, timesteps, n_envs, seed, config,
                                  overrides, out)
    if command:
        conf.setdefault("commands", []).append(command)
    ex = conf["exo_gym"]
    if time_limit_min is not None:
        ex["time_limit_min"] = float(time_limit_min)
    _set_threads(ex)
    run = _Run(run_dir, conf)
    venv = _training_venv(conf, ck, run)
    if ck is not None:
        state = json.loads((ck / "state.json").read_text()) if (ck / "state.json").exists() else {}
        run.wall0 = float(state.get("wall_time_s", 0.0))
    model = _build_model(conf, venv, ck)
    model.set_logger(configure(str(run_dir / "tb"), ["tensorboard"]))
    atomic_write_json(run_dir / "config.json", conf)

    done_before = int(model.num_timesteps)
    callbacks, limit, eval_envs = _callbacks(conf, run, done_before, progress)
    interrupted = _learn(model, callbacks, max(0, conf["timesteps"] - done_before), progress)
    run.checkpoint(model)
    if not interrupted:
        run.save(model, run_dir)
    wall = run.wall_time()
    evalcb = callbacks[1]
    conf["status"] = ("interrupted" if interrupted else
                      "completed (time limit)" if limit is not None and limit.hit else "completed")
    conf["num_timesteps"] = int(model.num_timesteps)
    conf["wall_time_s"] = round(wall, 1)
    atomic_write_json(run_dir / "config.json", conf)
    venv.close()
    for e in eval_envs:
        e.close()
    figures = []
    try:
        from .tbexport import export_run

        figures = export_run(run_dir)
    except Exception as exc:  # figures are a convenience; never lose a finished run over them
        figures = [f"(export failed: {exc})"]
    _write_summary(run_dir, conf, evalcb.history, figures, interrupted)
    return TrainResult(run_dir, int(model.num_timesteps), wall, float(evalcb.best), interrupted)


def _set_threads(ex: dict) -> None:
    """torch's threads and the batch kernel's numba threads (numba.config.NUMBA_NUM_THREADS at most)."""
    import torch

    torch.set_num_threads(int(ex["torch_threads"]))
    if ex.get("numba_threads", 0) > 0:
        import numba

        numba.set_num_threads(min(int(ex["numba_threads"]), numba.config.NUMBA_NUM_THREADS))


def _training_venv(conf: dict, ck: Path | None, run: _Run):
    """The training VecEnv, under VecNormalize (restored from the checkpoint ``ck``) if configured."""
    from stable_baselines3.common.vec_env import VecNormalize

    venv = make_venv(conf["env_kwargs"], conf["n_envs"], conf["seed"], conf["exo_gym"]["vec_env"])
    nk = normalize_kwargs(conf["hyperparams"].get("normalize"))
    if nk is not None:
        if ck is not None and (ck / "vecnormalize.pkl").exists():
            venv = VecNormalize.load(str(ck / "vecnormalize.pkl"), venv)
            venv.training = True
        else:
            venv = VecNormalize(venv, gamma=conf["hyperparams"].get("gamma", 0.99), **nk)
        run.vecnorm = venv
    return venv


def _callbacks(conf: dict, run: _Run, done_before: int, progress: bool) -> tuple[list, object, list]:
    """(callbacks: metrics, held-out evaluation, checkpoint[, time limit][, progress bar],
    the time-limit callback or None, the evaluation envs to close)."""
    from .callbacks import (
        CheckpointCallback,
        ExoMetricsCallback,
        HeldOutEvalCallback,
        ProgressBarCallback,
        TimeLimitCallback,
    )

    ex, run_dir = conf["exo_gym"], run.dir
    # held-out evaluation: the training VecNormalize's observation statistics, frozen copies
    env_kwargs = conf["env_kwargs"]
    eval_seeds = callback_seeds(ex["eval_episodes"])
    probe = open_env(env_kwargs)
    objective = env_objective(probe)
    space = probe.unwrapped.space
    probe.close()

    eval_envs = [open_env(env_kwargs) for _ in range(min(16, len(eval_seeds)))]   # reused every time

    def evaluate_model(m):
        pred = make_predict(m, run.vecnorm)
        return summary_row(rollout(pred, env_kwargs, eval_seeds, envs=eval_envs))

    callbacks = [ExoMetricsCallback(space.params, space.to_array, objective.value,
                                    gain_rows=[space.spec.gains.row(n) for n in space.params]),
                 HeldOutEvalCallback(evaluate_model, ex["eval_freq"], run_dir,
                                     lambda m: run.save(m, run_dir / "best")),
                 CheckpointCallback(run.checkpoint, ex["checkpoint_freq"])]
    limit = None
    if ex.get("time_limit_min", 0) > 0:   # wall time of this training session
        limit = TimeLimitCallback(60.0 * ex["time_limit_min"])
        callbacks.append(limit)
    if progress:
        callbacks.append(ProgressBarCallback(conf["timesteps"], done_before,
                                             desc=f"{conf['mode']}-{conf['controller']}"))
    return callbacks, limit, eval_envs


def _learn(model, callbacks: list, remaining: int, progress: bool) -> bool:
    """``model.learn`` for ``remaining`` steps; returns True if Ctrl-C or SIGTERM interrupted it."""
    interrupted = False
    old_term = signal.getsignal(signal.SIGTERM)

    def _term(signum, frame):  # kill: same path as Ctrl-C
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _term)
    try:
        if remaining > 0:
            model.learn(total_timesteps=remaining, callback=callbacks, reset_num_timesteps=False,
                        log_interval=1)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        signal.signal(signal.SIGTERM, old_term)
        if progress and callbacks[-1].bar is not None:
            callbacks[-1].bar.close()
    return interrupted


def _write_summary(run_dir: Path, conf: dict, history: list, figures: list, interrupted: bool) -> None:
    lines = [f"# Training run `{run_dir.name}`", "",
             f"- mode `{conf['mode']}`, controller `{conf['controller']}`, scenario `{conf['scenario']}`, "
             f"seed {conf['seed']}",
             f"- steps {conf.get('num_timesteps')} of {conf['timesteps']} ({conf['n_envs']} envs), "
             f"wall time {conf.get('wall_time_s')} s, status {conf.get('status')}",
             "- commands: " + "; ".join(f"`{c}`" for c in conf.get("commands", [])) if conf.get("commands")
             else "- commands: (API call)", ""]
    if history:
        best = min(history, key=lambda h: h["J_mean"])
        first, last = history[0], history[-1]
        lines += ["## Held-out evaluation during training (callback seeds)", "",
                  "| | steps | mean J | CVaR90 J | failure rate |", "|---|---:|---:|---:|---:|"]
        for label, h in (("untrained", first), ("best", best), ("last", last)):
            lines.append(f"| {label} | {h['timesteps']} | {h['J_mean']:.4f} | {h['J_cvar90']:.4f} | "
                         f"{h['failure_rate']:.3f} |")
        lines.append("")
    lines += ["## Files", "", "- `model.zip`, `vecnormalize.pkl`: final model" if not interrupted
              else "- interrupted: resume with `exo-gym train --resume " + str(run_dir) + "`",
              "- `best/`: best held-out model; `checkpoint/`: last checkpoint",
              "- `tb/`: TensorBoard (`tensorboard --logdir " + str(run_dir / "tb") + "`)",
              "- `eval_history.csv`", ""]
    if figures:
        lines += ["## Figures", ""] + [f"- `{f}`" for f in figures] + [""]
    lines += ["Evaluate: `exo-gym evaluate --model " + str(run_dir) + " --episodes 100 --seed 0`", ""]
    atomic_write_text(run_dir / "README.md", "\n".join(lines))
