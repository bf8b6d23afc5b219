"""Train a PPO gain tuner on ``ExoLeg-v0`` with stable-baselines3.

:func:`train` is what ``exo-gym train`` runs.  A run folder
``runs/<mode>-<controller>-<scenario>-<seed>-<timestamp>/`` holds::

    config.json          the resolved configuration (hyperparameters, env kwargs, seeds, versions)
    model.zip            the final model (SB3 format; read it with agents.files.load_model)
    model.json           which model it is and the step it was saved at
    vecnormalize.json    its VecNormalize statistics (plain JSON, see agents.files)
    best/                model.zip + model.json + vecnormalize.json of the best held-out evaluation
    checkpoint/          model.zip + vecnormalize.json + state.json of the last checkpoint
    tb/                  TensorBoard event files
    eval_history.csv     held-out evaluations during training (also .json)
    figures/             TensorBoard scalars exported to PNG
    README.md            a summary

The whole configuration (every ``--set`` key and value, the env arguments, the size of the
work against :mod:`exo_gym.sim.limits`) is checked before the run folder is created.  A new
run saves a checkpoint at step 0 before it trains, so a run that crashes or is killed can
always be resumed (``--resume DIR``: ``DIR/checkpoint``, ``reset_num_timesteps=False``) or
started again in the same folder (``--overwrite``).  Ctrl-C or SIGTERM save a checkpoint first.
"""

from __future__ import annotations

import ast
import contextlib
import inspect
import json
import math
import platform
import shutil
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from exo_gym.io import atomic_write_json, atomic_write_text, first_line, read_json
from exo_gym.sim import limits

from .evaluate import (
    EVAL_SEED_BASE,
    callback_seeds,
    env_objective,
    make_predict,
    open_env,
    rollout,
    summary_row,
    unused_folder,
)
from .files import (
    LEGACY_STATS_FILE,
    MODEL_INFO,
    STATS_FILE,
    read_model_info,
    read_run_config,
    read_stats,
    restore_vecnormalize,
    stats_path,
    write_model_info,
)

__all__ = ["ENV_ID", "load_config", "apply_overrides", "train", "TrainResult", "make_venv",
           "CONFIG_DIR", "TRAIN_DEFAULTS", "validate_config", "check_budget", "config_default",
           "SGD_SAMPLE_LIMIT"]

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
#: PPO keywords a config cannot set (they take Python classes)
_UNSUPPORTED = {"rollout_buffer_class", "rollout_buffer_kwargs"}
_ACTIVATIONS = ("Tanh", "ReLU", "ELU", "LeakyReLU", "Sigmoid", "SiLU", "GELU")
_POLICY_KWARGS = {"net_arch", "activation_fn", "log_std_init", "ortho_init", "share_features_extractor",
                  "full_std", "use_expln"}
SGD_SAMPLE_LIMIT = limits.LIMITS["sgd_samples"]      # old name; the limit lives in exo_gym.sim.limits
_MAX_LAYER = 4096
#: what the files of a run are called; ``--overwrite`` removes these (and only these) first
_RUN_FILES = ("config.json", "model.zip", MODEL_INFO, STATS_FILE, LEGACY_STATS_FILE, "README.md",
              "eval_history.csv", "eval_history.json", BASE_GAINS)
_RUN_DIRS = ("best", "checkpoint", "tb", "figures")


# --- configuration -------------------------------------------------------------

def config_default(mode: str, key: str):
    """A value of the shipped config ``agents/configs/MODE.yaml`` (``ExoLeg-v0`` section), for help texts."""
    import yaml

    try:
        return (yaml.safe_load((CONFIG_DIR / f"{mode}.yaml").read_text()) or {})[ENV_ID].get(key)
    except (OSError, yaml.YAMLError, KeyError, AttributeError):
        return None


def _literal_call(text: str, what: str) -> dict:
    """``"dict(a=1, b=nn.ReLU)"`` -> ``{"a": 1, "b": "nn.ReLU"}`` without eval (rl-zoo3 writes these)."""
    try:
        node = ast.parse(text.strip(), mode="eval").body
    except SyntaxError:
        raise ValueError(f"{what}: cannot parse {text!r}") from None
    if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict"
            and not node.args and all(kw.arg for kw in node.keywords)):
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
    for k in ("norm_obs", "norm_reward"):
        if k in d and not isinstance(d[k], bool):
            raise ValueError(f"normalize.{k} must be true or false, got {d[k]!r}")
    for k in ("clip_obs", "clip_reward", "epsilon"):
        if k in d:
            _number(d[k], f"normalize.{k}", 0.0, low_open=True)
    return dict(d)


def _activation_class(act, where: str = "policy_kwargs.activation_fn"):
    import torch.nn as nn

    name = str(act).split(".")[-1]
    match = {a.lower(): a for a in _ACTIVATIONS}.get(name.lower())
    if match is None:
        raise ValueError(f"{where}: unknown activation {act!r} (valid: {', '.join(_ACTIVATIONS)})")
    return getattr(nn, match)


def _policy_kwargs(value) -> dict:
    d = _literal_call(value, "policy_kwargs") if isinstance(value, str) else dict(value or {})
    if isinstance(d.get("activation_fn"), str):
        d["activation_fn"] = _activation_class(d["activation_fn"])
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
    """``["learning_rate=1e-3", "env_kwargs.duration=2"]`` applied to a loaded config (in place).

    The keys set are recorded in ``config["set_keys"]``, so errors can name ``--set KEY``."""
    import yaml

    for item in overrides or ():
        if "=" not in item:
            raise ValueError(f"--set expects KEY=VALUE, got {item!r}")
        key, text = item.split("=", 1)
        key = key.strip()
        if not key or any(not p for p in key.split(".")):
            raise ValueError(f"--set expects KEY=VALUE with a key, got {item!r}")
        try:
            value = yaml.safe_load(text) if text.strip() else None
        except yaml.YAMLError as exc:
            raise ValueError(f"--set {key}: cannot parse {text!r} ({str(exc).splitlines()[0]})") from None
        if isinstance(value, str):   # YAML reads 1e-3 as a string (no dot): take it as the number
            try:
                value = float(value)
            except ValueError:
                pass
        section = "exo_gym" if key.split(".")[0] in TRAIN_DEFAULTS else "hyperparams"
        _set_dotted(config[section], key, value)
        config.setdefault("set_keys", []).append(key)
    return config


def load_config(mode: str, path=None, overrides=()) -> dict:
    """Hyperparameters (rl-zoo3 format, key ``ExoLeg-v0``) and ``exo_gym`` options, validated.

    Returns ``{"hyperparams": {...}, "exo_gym": {...}}``.
    """
    import yaml

    if mode not in MODES:
        raise ValueError(f"mode must be one of {list(MODES)}, got {mode!r}")
    path = Path(path) if path else CONFIG_DIR / f"{mode}.yaml"
    if not path.is_file():
        raise ValueError(f"config file {path} does not exist" if not path.exists()
                         else f"config file {path} is not a file")
    try:
        text = path.read_text()
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ValueError(f"config file {path} is not valid {path.suffix[1:].upper() or 'YAML'}: "
                         f"{str(exc).splitlines()[0]}") from None
    if not isinstance(data, dict) or ENV_ID not in data:
        raise ValueError(f"config file {path} needs a top-level key {ENV_ID!r} (rl-zoo3 format)")
    if not isinstance(data[ENV_ID] or {}, dict) or not isinstance(data.get("exo_gym") or {}, dict):
        raise ValueError(f"config file {path}: the {ENV_ID} and exo_gym sections must be mappings")
    cfg = {"hyperparams": dict(data[ENV_ID] or {}),
           "exo_gym": {**TRAIN_DEFAULTS, "env_kwargs": {}, **(data.get("exo_gym") or {})}}
    apply_overrides(cfg, overrides)
    validate_config(cfg, str(path), cfg.pop("set_keys", ()))
    return cfg


# --- value checks ---------------------------------------------------------------------

def _number(v, where: str, low: float | None = None, high: float | None = None,
            low_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{where}: not a number: {v!r}")
    if not math.isfinite(v):
        raise ValueError(f"{where} must be finite, got {v!r}")
    if low is not None and (v < low or (low_open and v == low)):
        raise ValueError(f"{where} must be {'>' if low_open else '>='} {low:g}, got {v!r}")
    if high is not None and v > high:
        raise ValueError(f"{where} must be <= {high:g}, got {v!r}")
    return float(v)


def _rate(v, where: str, high: float) -> None:
    """A number in (0, high] or rl-zoo3's linear schedule ``lin_<number>``."""
    if isinstance(v, str) and v.startswith("lin_"):
        try:
            v0 = float(v[4:])
        except ValueError:
            raise ValueError(f"{where}: not a number or lin_<number>: {v!r}") from None
        _number(v0, where, 0.0, high, low_open=True)
        return
    _number(v, where, 0.0, high, low_open=True)


def _flag(v, where: str) -> None:
    if not isinstance(v, bool):
        raise ValueError(f"{where} must be true or false, got {v!r}")


def _count(v, where: str, low: int = 1, high: int | None = None) -> int:
    if isinstance(v, str):
        raise ValueError(f"{where} must be an integer, got {v!r}")
    return limits.check_count(v, where, low, high)


def _net_arch(v, where: str) -> list[int]:
    """Layer widths of ``net_arch`` (a list, or rl-zoo3's ``dict(pi=[...], vf=[...])``)."""
    lists = [v] if isinstance(v, list) else list(v.values()) if isinstance(v, dict) else None
    if lists is None or (isinstance(v, dict) and not set(v) <= {"pi", "vf"}):
        raise ValueError(f"{where} must be a list of layer widths or dict(pi=[...], vf=[...]), got {v!r}")
    widths = []
    for layers in lists:
        if not isinstance(layers, list) or len(layers) > 16:
            raise ValueError(f"{where} must list at most 16 layer widths, got {layers!r}")
        widths += [_count(w, f"{where} layer width", 1, _MAX_LAYER) for w in layers]
    return widths


_HYPER_CHECKS = {
    "learning_rate": lambda v, w: _rate(v, w, 1.0),
    "n_steps": lambda v, w: _count(v, w, 1),
    "batch_size": lambda v, w: _count(v, w, 2),       # SB3 asserts batch_size > 1
    "n_epochs": lambda v, w: _count(v, w, 1),
    "gamma": lambda v, w: _number(v, w, 0.0, 1.0),
    "gae_lambda": lambda v, w: _number(v, w, 0.0, 1.0),
    "clip_range": lambda v, w: _rate(v, w, 10.0),
    "clip_range_vf": lambda v, w: None if v is None else _rate(v, w, 1e6),
    "normalize_advantage": _flag,
    "ent_coef": lambda v, w: _number(v, w, 0.0, 1e3),
    "vf_coef": lambda v, w: _number(v, w, 0.0, 1e3),
    "max_grad_norm": lambda v, w: _number(v, w, 0.0, 1e6, low_open=True),
    "use_sde": _flag,
    "sde_sample_freq": lambda v, w: _count(v, w, -1),
    "target_kl": lambda v, w: None if v is None else _number(v, w, 0.0, 1e6, low_open=True),
    "stats_window_size": lambda v, w: _count(v, w, 1, 1_000_000),
    "n_envs": lambda v, w: _count(v, w, 1),
    "n_timesteps": lambda v, w: _count(v, w, 1),
}


def _ppo_keys() -> set[str]:
    from stable_baselines3 import PPO

    own = {"self", "policy", "env", "seed", "device", "tensorboard_log", "verbose", "_init_setup_model"}
    return set(inspect.signature(PPO.__init__).parameters) - own


def _env_arguments() -> list[str]:
    from exo_gym.envs.exo_leg import ExoLegEnv

    return [p for p in inspect.signature(ExoLegEnv.__init__).parameters if p not in ("self", "render_mode")]


def validate_config(cfg: dict, source: str = "config", set_keys=()) -> None:
    """Raise a one-line ValueError, naming the key, for any value PPO or exo-gym would not accept.

    ``set_keys``: the keys given with ``--set`` (named so in the message); others are named as
    keys of the config file ``source``."""
    hp, ex = cfg["hyperparams"], cfg["exo_gym"]
    set_keys = tuple(set_keys)

    def where(key: str) -> str:
        for s in set_keys:
            if key == s or key.startswith(s + ".") or s.startswith(key + "."):
                return f"--set {key}"
        return f"{source}: {key}"

    valid = _ZOO_KEYS | _ppo_keys()
    if "env_kwargs" in hp:
        raise ValueError("config: env_kwargs belongs in the exo_gym section (rl-zoo3 passes a "
                         f"{ENV_ID} section to PPO and takes env arguments from --env-kwargs)")
    for k in hp:
        if k not in valid:
            raise ValueError(f"{where(k)}: unknown hyperparameter {k!r}")
        if k in _UNSUPPORTED:
            raise ValueError(f"{where(k)}: not supported in a config (it takes a Python class)")
    for k in ex:
        if k not in TRAIN_DEFAULTS:
            raise ValueError(f"{where(k)}: unknown exo_gym option {k!r} (valid: {', '.join(TRAIN_DEFAULTS)})")
    if hp.get("policy", "MlpPolicy") != "MlpPolicy":
        raise ValueError(f"{where('policy')}: policy must be MlpPolicy, got {hp['policy']!r}")
    for k, check in _HYPER_CHECKS.items():
        if k in hp:
            check(hp[k], where(k))
    for k in ("eval_freq", "eval_episodes", "checkpoint_freq"):
        _count(ex[k], where(k), 1)
    _count(ex["torch_threads"], where("torch_threads"), 1, 256)
    _count(ex["numba_threads"], where("numba_threads") + " (0: numba's default)", 0, 256)
    _number(ex["time_limit_min"], where("time_limit_min") + " (minutes; 0: no limit)", 0.0)
    if ex["vec_env"] not in ("auto", "native", "dummy"):
        raise ValueError(f"{where('vec_env')} must be auto, native or dummy, got {ex['vec_env']!r}")
    if not isinstance(ex["env_kwargs"], dict):
        raise ValueError(f"{where('env_kwargs')} must be a mapping")
    names = _env_arguments()
    for k in ex["env_kwargs"]:
        if k not in names:
            raise ValueError(f"{where('env_kwargs.' + str(k))}: not an argument of {ENV_ID} "
                             f"(valid: {', '.join(names)})")
    try:
        normalize_kwargs(hp.get("normalize"))
    except ValueError as exc:
        raise ValueError(f"{where('normalize')}: {exc}") from None
    pk = hp.get("policy_kwargs")
    try:
        pk = _literal_call(pk, "policy_kwargs") if isinstance(pk, str) else pk
    except ValueError as exc:
        raise ValueError(f"{where('policy_kwargs')}: {exc}") from None
    if pk is not None and not isinstance(pk, dict):
        raise ValueError(f"{where('policy_kwargs')} must be a mapping, got {pk!r}")
    for k, v in (pk or {}).items():
        w = where(f"policy_kwargs.{k}")
        if k not in _POLICY_KWARGS:
            raise ValueError(f"{w}: unknown policy keyword (valid: {', '.join(sorted(_POLICY_KWARGS))})")
        if k == "net_arch":
            _net_arch(v, w)
        elif k == "activation_fn":
            _activation_class(v, w)
        elif k == "log_std_init":
            _number(v, w, -20.0, 5.0)
        else:
            _flag(v, w)


# --- environments ------------------------------------------------------------------

def make_venv(env_kwargs: dict, n_envs: int, seed: int, backend: str = "auto"):
    """Training VecEnv: the native vector env behind :class:`agents.vec.NativeVecEnv`, or
    SB3's ``make_vec_env`` (DummyVecEnv of Monitor-wrapped envs); ``auto`` is the faster one
    (measured by ``python -m benchmarks.agents_speed`` in a source checkout).  The native one
    unbatches the infos of the envs whose episode ended only (``infos="ended"``): nothing in
    training reads the others."""
    from stable_baselines3.common.vec_env import VecMonitor

    from .vec import PREFERRED_BACKEND, NativeVecEnv, dummy_vec_env

    if backend == "auto":
        backend = PREFERRED_BACKEND
    if backend == "native":
        return VecMonitor(NativeVecEnv(env_kwargs, n_envs, seed=seed, infos="ended"))
    return dummy_vec_env(env_kwargs, n_envs, seed=seed)


def _probe_env(env_kwargs: dict):
    """The env of ``env_kwargs``, or a one-line ValueError naming env_kwargs."""
    try:
        return open_env(env_kwargs)
    except limits.LimitError:
        raise
    except (ValueError, TypeError, KeyError, AttributeError) as exc:
        msg = first_line(exc)
        raise ValueError(f"env_kwargs: {msg}") from None


def trained_steps(timesteps: int, n_steps: int, n_envs: int) -> int:
    """Steps PPO trains for a request of ``timesteps``: whole rollouts of ``n_steps x n_envs``."""
    rollout = int(n_steps) * int(n_envs)
    return -(-int(timesteps) // rollout) * rollout


def check_budget(conf: dict, env) -> None:
    """Refuse, before any work, a run over the limits of :mod:`exo_gym.sim.limits`: the RK4 steps of
    training and of the held-out evaluations, the parallel envs' and the rollout buffer's memory,
    the policy's parameters, and PPO's sample passes (``n_epochs`` x steps, :data:`SGD_SAMPLE_LIMIT`)."""
    from .callbacks import eval_every

    hp, ex = conf["hyperparams"], conf["exo_gym"]
    n_envs, requested = conf["n_envs"], conf["timesteps"]
    n_steps = int(hp.get("n_steps", 2048))
    steps = trained_steps(requested, n_steps, n_envs)
    u = env.unwrapped
    sim = u.sim
    control_per_step = sim.n_steps if u.mode == "episodic" else u.decision_steps
    every = eval_every(ex["eval_freq"], requested, n_steps * n_envs)
    evals = steps // every + 2
    episodes = -(-steps * control_per_step // sim.n_steps) + n_envs + evals * ex["eval_episodes"]
    sim.check_size(n_envs, what=f"--n-envs {n_envs} (parallel episodes)")
    n_obs, dim = int(env.observation_space.shape[0]), int(env.action_space.shape[0])
    # SB3's RolloutBuffer (float32): observations, actions, 6 scalars per step; copied once for minibatches
    limits.check_memory(2 * 4.0 * n_steps * n_envs * (n_obs + dim + 6),
                        f"the rollout buffer (n_steps {n_steps} x n_envs {n_envs})")
    widths = [n_obs, *_net_arch((_policy_kwargs(hp.get("policy_kwargs")) or {}).get("net_arch", [64, 64]),
                                "policy_kwargs.net_arch"), dim]
    params = 2 * sum(a * b + b for a, b in zip(widths[:-1], widths[1:], strict=True))   # actor and critic
    limits.check_memory(4 * 4.0 * params, "the policy (weights, gradients and Adam's two moments)")
    limits.check_work(episodes, sim.n_steps, sim.substeps,
                      f"train ({steps} steps of {n_envs} envs and {evals} held-out evaluations of "
                      f"{ex['eval_episodes']} episodes)")
    passes = float(hp.get("n_epochs", 10)) * steps
    limits.check(passes, "sgd_samples",
                 "n_epochs x steps (PPO's sample passes)")


# --- the run ---------------------------------------------------------------------------

@dataclass
class TrainResult:
    run_dir: Path
    timesteps: int
    wall_time_s: float
    best_J: float
    interrupted: bool = False
    best_step: int | None = None
    requested: int | None = None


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


def _check_run(conf: dict) -> None:
    """The env arguments (by building the env) and the work's size, before anything is written."""
    env = _probe_env(conf["env_kwargs"])
    try:
        check_budget(conf, env)
    finally:
        env.close()


def resolve(mode, controller, scenario, timesteps, n_envs, seed, config=None, overrides=()) -> dict:
    """The resolved configuration of a new run (what config.json holds), checked in full."""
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
    timesteps = _count(timesteps if timesteps is not None else hp.get("n_timesteps", 100_000), "--timesteps")
    n_envs = _count(n_envs if n_envs is not None else hp.get("n_envs", 8), "--n-envs")
    seed = limits.check_seed(seed, "--seed")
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
    _check_run(conf)   # bad env arguments and oversized work fail here, before a run folder exists
    return conf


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

    def save(self, model, folder: Path, kind: str, state: bool = False, extra: dict | None = None) -> None:
        from .files import save_model_atomic, save_vecnormalize_atomic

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
        self.save(model, self.dir / "checkpoint", "checkpoint", state=True)

    def save_best(self, model, row: dict) -> None:
        self.save(model, self.dir / "best", "best",
                  extra={"eval_J_mean": row["J_mean"],
                         "eval_episodes": self.conf["exo_gym"]["eval_episodes"],
                         "selected_from": "held-out evaluations at step 0, every eval_every steps "
                                          "and at the end"})


def _build_model(conf: dict, venv, checkpoint: Path | None):
    from stable_baselines3 import PPO

    from .files import load_model

    if checkpoint is not None:
        return load_model(checkpoint / "model.zip", (venv.observation_space, venv.action_space),
                          conf["hyperparams"], env=venv)
    hp = dict(conf["hyperparams"])
    hp.pop("policy", None)
    hp.pop("normalize", None)
    pk = _policy_kwargs(hp.pop("policy_kwargs", None))
    for k in ("learning_rate", "clip_range", "clip_range_vf"):
        if k in hp:
            hp[k] = _schedule(hp[k])
    try:
        return PPO("MlpPolicy", venv, seed=conf["seed"], device="cpu", verbose=0, policy_kwargs=pk, **hp)
    except (AssertionError, TypeError, ValueError) as exc:    # what validate_config did not foresee
        msg = first_line(exc)
        raise ValueError(f"hyperparameters: PPO refused them: {msg}") from None


def _open_resume(resume, timesteps, trust_pickle: bool):
    run_dir = Path(resume)
    if not (run_dir / "config.json").is_file():
        hint = (" (a new run that stopped before its first save: start it again with --out "
                f"{run_dir} --overwrite)" if (run_dir / "checkpoint").is_dir() else "")
        raise ValueError(f"--resume: {run_dir} is not a run folder (no config.json){hint}")
    conf = read_run_config(run_dir / "config.json")
    ck = run_dir / "checkpoint"
    if not (ck / "model.zip").is_file():
        raise ValueError(f"--resume: {run_dir} has no checkpoint/model.zip to resume from; start it again "
                         f"with --out {run_dir} --overwrite")
    for k in ("mode", "controller", "timesteps", "n_envs", "seed", "hyperparams", "exo_gym"):
        if k not in conf:
            raise ValueError(f"run config {run_dir / 'config.json'}: no {k!r}")
    if timesteps is not None:
        conf["timesteps"] = _count(timesteps, "--timesteps")
    cfg = {"hyperparams": dict(conf["hyperparams"]), "exo_gym": {**conf["exo_gym"], "env_kwargs":
                                                                     conf["env_kwargs"]}}
    validate_config(cfg, str(run_dir / "config.json"))
    for k in ("timesteps", "n_envs"):
        _count(conf[k], f"run config {run_dir / 'config.json'}: {k}")
    limits.check_seed(conf["seed"], f"run config {run_dir / 'config.json'}: seed")
    if isinstance(conf["env_kwargs"].get("gains"), str) and (run_dir / BASE_GAINS).is_file():
        conf["env_kwargs"]["gains"] = str(run_dir / BASE_GAINS)   # wherever the folder has moved
    _check_run(conf)
    normalize = normalize_kwargs(conf["hyperparams"].get("normalize"))
    stats = None
    if normalize is not None:
        sp = stats_path(ck, trust_pickle)
        if sp is None:
            raise ValueError(f"--resume: {ck} has no {STATS_FILE} (the run normalises with VecNormalize)")
        stats = (sp, read_stats(sp, trust_pickle))
    conf["run_dir"] = str(run_dir)   # informative only: paths come from the command line
    return run_dir, conf, ck, stats


def _clear_run(run_dir: Path) -> None:
    """``--overwrite`` of a folder that holds a run: remove that run's files (and no others)."""
    if not (run_dir / "config.json").is_file() and not (run_dir / "checkpoint").is_dir():
        return
    for name in _RUN_FILES:
        (run_dir / name).unlink(missing_ok=True)
    for name in _RUN_DIRS:
        if (run_dir / name).is_dir():
            shutil.rmtree(run_dir / name)


def _freeze_base_gains(conf: dict, run_dir: Path) -> None:
    """A gains file in env_kwargs (e.g. a tuning result as the action's centre) is copied into the
    run folder: the policy's actions mean nothing without it, and the original may be overwritten."""
    g = conf["env_kwargs"].get("gains")
    if isinstance(g, str) and Path(g).is_file():
        copy = run_dir / BASE_GAINS
        text = Path(g).read_text()
        atomic_write_text(copy, text)
        conf["env_kwargs"]["gains"] = str(copy)
        conf["base_gains_source"] = g


def train(mode: str = "episodic", controller: str = "smc_irc", scenario=None, timesteps: int | None = None,
          n_envs: int | None = None, seed: int = 0, config=None, overrides=(), out=None, resume=None,
          progress: bool = True, command: str | None = None,
          time_limit_min: float | None = None, overwrite: bool = False,
          trust_pickle: bool = False, report=None) -> TrainResult:
    """Train (or resume) a run; see the module docstring for the run folder.

    ``report(row, checkpoint_dir)``, if given, is called after every held-out evaluation (``row``:
    its :func:`agents.evaluate.summary_row` with ``timesteps``), once a checkpoint of the evaluated
    model has been saved in ``checkpoint_dir``: what ``exo-gym sweep`` reports to Ray Tune."""
    from stable_baselines3.common.logger import configure

    from exo_gym.cli.options import run_dir as out_folder
    from exo_gym.cli.options import timestamp

    if time_limit_min is not None:
        _number(time_limit_min, "--time-limit (minutes)", 0.0)
    stats = None
    if resume is not None:
        if overwrite:
            raise ValueError("--resume continues a run; --overwrite starts one again: give one of them")
        run_dir, conf, ck, stats = _open_resume(resume, timesteps, trust_pickle)
    else:
        conf = resolve(mode, controller, scenario, timesteps, n_envs, seed, config, overrides)
        name = f"{mode}-{controller}-{conf['scenario']}-{conf['seed']}-{timestamp()}"
        run_dir = out_folder(out if out else str(unused_folder(Path("runs"), name)), name, overwrite)
        if overwrite:
            _clear_run(run_dir)
        conf["run_dir"] = str(run_dir)
        ck = None
    if command:
        conf.setdefault("commands", []).append(command)
    ex = conf["exo_gym"]
    if time_limit_min is not None:
        ex["time_limit_min"] = float(time_limit_min)
    _set_threads(ex)
    run = _Run(run_dir, conf)
    venv = _training_venv(conf, stats, run)
    try:
        model = _build_model(conf, venv, ck)
    except BaseException:
        venv.close()
        if ck is None and run_dir.is_dir() and not any(run_dir.iterdir()):
            run_dir.rmdir()      # nothing was written: leave no empty folder behind
        raise
    if ck is not None:
        sp = ck / "state.json"
        state = read_json(sp, "checkpoint state") if sp.is_file() else {}
        run.wall0 = float(state.get("wall_time_s", 0.0)) if isinstance(state, dict) else 0.0
    else:
        _freeze_base_gains(conf, run_dir)
        run.checkpoint(model)        # step 0: from now on the folder can always be resumed
    model.set_logger(configure(str(run_dir / "tb"), ["tensorboard"]))
    conf["status"] = "running"
    atomic_write_json(run_dir / "config.json", conf)

    done_before = int(model.num_timesteps)
    callbacks, limit, eval_envs = _callbacks(conf, run, done_before, progress, resumed=ck is not None,
                                             report=report)
    try:
        interrupted = _learn(model, callbacks, max(0, conf["timesteps"] - done_before), progress)
    except Exception as exc:
        _crashed(run_dir, conf, model, exc)
        venv.close()
        for e in eval_envs:
            e.close()
        hint = _restart_hint(run_dir)
        if isinstance(exc, ValueError):
            raise ValueError(f"training stopped at step {model.num_timesteps}: "
                             f"{first_line(exc)}; "
                             f"{hint}") from exc
        print(f"exo-gym train: the run stopped at step {model.num_timesteps}; {hint}", file=sys.stderr)
        raise
    run.checkpoint(model)
    if not interrupted:
        run.save(model, run_dir, "final")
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
    best = read_model_info(run_dir / "best")
    _write_summary(run_dir, conf, evalcb.history, figures, interrupted, best)
    return TrainResult(run_dir, int(model.num_timesteps), wall, float(evalcb.best), interrupted,
                       best.get("timesteps"), conf["timesteps"])


def _restart_hint(run_dir: Path) -> str:
    step = None
    sp = run_dir / "checkpoint" / "state.json"
    if sp.is_file():
        try:
            step = read_json(sp, "checkpoint state").get("num_timesteps")
        except (ValueError, AttributeError):
            step = None
    resume = (f"resume from the checkpoint of step {step} with --resume {run_dir}, or "
              if step is not None else "")
    return f"{resume}start again with --out {run_dir} --overwrite"


def _crashed(run_dir: Path, conf: dict, model, exc: BaseException) -> None:
    """Record in config.json that (and why) the run stopped; the last checkpoint stays as it was."""
    conf["status"] = f"crashed at step {int(model.num_timesteps)} ({type(exc).__name__}: {first_line(exc)})"
    conf["num_timesteps"] = int(model.num_timesteps)
    try:
        atomic_write_json(run_dir / "config.json", conf)
    except OSError:
        pass   # the original error matters more


def _set_threads(ex: dict) -> None:
    """torch's threads and the batch kernel's numba threads (numba.config.NUMBA_NUM_THREADS at most)."""
    import torch

    torch.set_num_threads(int(ex["torch_threads"]))
    if ex.get("numba_threads", 0) > 0:
        import numba

        numba.set_num_threads(min(int(ex["numba_threads"]), numba.config.NUMBA_NUM_THREADS))


def _training_venv(conf: dict, stats, run: _Run):
    """The training VecEnv, under VecNormalize (restored from ``stats``, a resumed checkpoint's
    ``(path, statistics)``) if configured."""
    from stable_baselines3.common.vec_env import VecNormalize

    venv = make_venv(conf["env_kwargs"], conf["n_envs"], conf["seed"], conf["exo_gym"]["vec_env"])
    nk = normalize_kwargs(conf["hyperparams"].get("normalize"))
    if nk is not None:
        try:
            if stats is not None:
                venv = restore_vecnormalize(venv, stats[1], stats[0])
            else:
                venv = VecNormalize(venv, gamma=conf["hyperparams"].get("gamma", 0.99), **nk)
        except BaseException:
            venv.close()
            raise
        run.vecnorm = venv
    return venv


def _callbacks(conf: dict, run: _Run, done_before: int, progress: bool,
               resumed: bool = False, report=None) -> tuple[list, object, list]:
    """(callbacks: metrics, held-out evaluation, checkpoint[, time limit][, progress bar],
    the time-limit callback or None, the evaluation envs to close)."""
    from .callbacks import (
        CheckpointCallback,
        ExoMetricsCallback,
        HeldOutEvalCallback,
        ProgressBarCallback,
        TimeLimitCallback,
        eval_every,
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
        # the row needs the metrics only: no per-step gain arrays (mean_gains=False)
        return summary_row(rollout(pred, env_kwargs, eval_seeds, envs=eval_envs, mean_gains=False))

    every = eval_every(ex["eval_freq"], conf["timesteps"],
                       int(conf["hyperparams"].get("n_steps", 2048)) * conf["n_envs"])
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


def _write_summary(run_dir: Path, conf: dict, history: list, figures: list, interrupted: bool,
                   best: dict | None = None) -> None:
    best = best or {}
    lines = [f"# Training run `{run_dir.name}`", "",
             f"- mode `{conf['mode']}`, controller `{conf['controller']}`, scenario `{conf['scenario']}`, "
             f"seed {conf['seed']}",
             f"- steps {conf.get('num_timesteps')} of {conf['timesteps']} requested ({conf['n_envs']} envs; "
             "PPO trains whole rollouts of n_steps x n_envs), "
             f"wall time {conf.get('wall_time_s')} s, status {conf.get('status')}",
             "- commands: " + "; ".join(f"`{c}`" for c in conf.get("commands", [])) if conf.get("commands")
             else "- commands: (API call)", ""]
    if history:
        best_row = min(history, key=lambda h: h["J_mean"])
        first, last = history[0], history[-1]
        lines += ["## Held-out evaluation during training (callback seeds)", "",
                  f"{len(history)} evaluations on {conf['exo_gym']['eval_episodes']} callback seeds: "
                  f"at step 0, every {conf.get('eval_every')} steps and at the end. "
                  "`best/` holds the best of them.", "",
                  "| | steps | mean J | CVaR90 J | failure rate |", "|---|---:|---:|---:|---:|"]
        for label, h in (("untrained", first), ("best", best_row), ("last", last)):
            lines.append(f"| {label} | {h['timesteps']} | {h['J_mean']:.4f} | {h['J_cvar90']:.4f} | "
                         f"{h['failure_rate']:.3f} |")
        lines.append("")
    known = best.get("timesteps") is not None and best.get("eval_J_mean") is not None
    best_line = (f"- `best/`: the best held-out model, saved at step {best['timesteps']} "
                 f"(J {best['eval_J_mean']:.4g}); `exo-gym evaluate --model RUN` loads it" if known
                 else "- `best/`: best held-out model")
    lines += ["## Files", "", f"- `model.zip`, `model.json`, `{STATS_FILE}`: final model, step "
              f"{conf.get('num_timesteps')}" if not interrupted
              else "- interrupted: resume with `exo-gym train --resume " + str(run_dir) + "`",
              best_line, "- `checkpoint/`: last checkpoint",
              "- `tb/`: TensorBoard (`tensorboard --logdir " + str(run_dir / "tb") + "`)",
              "- `eval_history.csv`", ""]
    if figures:
        lines += ["## Figures", ""] + [f"- `{f}`" for f in figures] + [""]
    lines += ["Evaluate: `exo-gym evaluate --model " + str(run_dir) + " --episodes 100 --seed 0`", ""]
    atomic_write_text(run_dir / "README.md", "\n".join(lines))
