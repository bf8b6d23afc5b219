"""The configuration of ``exo-gym train``: a config file, its schema and its checks.

A config file (YAML or JSON; the shipped ones are ``agents/configs/MODE.yaml``) has two sections:

* ``ExoLeg-v0``: PPO's hyperparameters in rl-zoo3's format (:class:`PPOHyperparams`, with
  ``policy_kwargs``: :class:`PolicyKwargs`); any other keyword of SB3's ``PPO`` is taken as it is;
* ``exo_gym``: the run's options and the env's arguments (:class:`RunOptions`).

:func:`load_config` reads one, applies the ``--set KEY=VALUE`` overrides (:func:`apply_overrides`)
and checks it (:func:`validate_config`): every value by the type hint of its schema field
(:func:`agents.checks.check_fields`), refused in one line naming the key.  The config stays a
plain dict (what ``config.json`` holds); the schemas say what it may contain.
"""

from __future__ import annotations

import inspect
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, ClassVar, Literal

from exo_gym.io import loads_yaml

from .checks import Check, LinearSchedule, Named, Range, check_fields, schema_defaults
from .zoo_format import activation_class, net_arch_widths, normalize_kwargs

__all__ = ["ENV_ID", "CONFIG_DIR", "MODES", "PPOHyperparams", "PolicyKwargs", "RunOptions", "TRAIN_DEFAULTS",
           "HYPERPARAM_DEFAULTS", "config_default", "apply_overrides", "load_config", "validate_config",
           "eval_every"]

ENV_ID = "ExoLeg-v0"
CONFIG_DIR = Path(__file__).with_name("configs")
MODES = ("episodic", "schedule")
#: keys of the ExoLeg-v0 section that rl-zoo3 reads itself (the others are PPO keywords)
ZOO_KEYS = {"n_envs", "n_timesteps", "policy", "normalize", "policy_kwargs"}
#: PPO keywords a config cannot set (they take Python classes)
UNSUPPORTED = {"rollout_buffer_class", "rollout_buffer_kwargs"}


def _normalize(value, where: str) -> None:
    try:
        normalize_kwargs(value)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


@dataclass(frozen=True)
class PolicyKwargs:
    """The keys of ``policy_kwargs`` a config may set (SB3's ``MlpPolicy`` keywords)."""

    UNKNOWN: ClassVar[str] = "{where}: unknown policy keyword (valid: {valid})"

    activation_fn: Annotated[str, Check(activation_class)] = "Tanh"
    full_std: bool = True
    log_std_init: Annotated[float, Range(-20.0, 5.0)] = 0.0
    net_arch: Annotated[list | dict, Check(net_arch_widths)] = field(default_factory=lambda: [64, 64])
    ortho_init: bool = True
    share_features_extractor: bool = True
    use_expln: bool = False


@dataclass(frozen=True)
class PPOHyperparams:
    """The checked keys of the ``ExoLeg-v0`` section; the defaults are PPO's (and rl-zoo3's for
    ``n_envs``, ``n_timesteps``).  Only the keys a config gives are passed to PPO."""

    learning_rate: Annotated[float | LinearSchedule, Range(high=1.0)] = 3e-4
    n_steps: Annotated[int, Range(1)] = 2048
    batch_size: Annotated[int, Range(2)] = 64             # SB3 asserts batch_size > 1
    n_epochs: Annotated[int, Range(1)] = 10
    gamma: Annotated[float, Range(0.0, 1.0)] = 0.99
    gae_lambda: Annotated[float, Range(0.0, 1.0)] = 0.95
    clip_range: Annotated[float | LinearSchedule, Range(high=10.0)] = 0.2
    clip_range_vf: Annotated[float | LinearSchedule | None, Range(high=1e6)] = None
    normalize_advantage: bool = True
    ent_coef: Annotated[float, Range(0.0, 1e3)] = 0.0
    vf_coef: Annotated[float, Range(0.0, 1e3)] = 0.5
    max_grad_norm: Annotated[float, Range(0.0, 1e6, low_open=True)] = 0.5
    use_sde: bool = False
    sde_sample_freq: Annotated[int, Range(-1)] = -1
    target_kl: Annotated[float | None, Range(0.0, 1e6, low_open=True)] = None
    stats_window_size: Annotated[int, Range(1, 1_000_000)] = 100
    n_envs: Annotated[int, Range(1)] = 8
    n_timesteps: Annotated[int, Range(1)] = 100_000
    policy: Annotated[Literal["MlpPolicy"], Named(": policy")] = "MlpPolicy"
    normalize: Annotated[bool | str | dict | None, Check(_normalize)] = False
    policy_kwargs: PolicyKwargs | None = None


@dataclass(frozen=True)
class RunOptions:
    """The ``exo_gym`` section: options of ``exo-gym train`` that are not PPO hyperparameters."""

    UNKNOWN: ClassVar[str] = "{where}: unknown exo_gym option {key!r} (valid: {valid})"

    eval_freq: Annotated[int, Range(1)] = 10_000
    eval_episodes: Annotated[int, Range(1)] = 8
    checkpoint_freq: Annotated[int, Range(1)] = 10_000
    torch_threads: Annotated[int, Range(1, 256)] = 1
    numba_threads: Annotated[int, Range(0, 256), Named(" (0: numba's default)")] = 0
    vec_env: Literal["auto", "native", "dummy"] = "auto"
    time_limit_min: Annotated[float, Range(0.0), Named(" (minutes; 0: no limit)")] = 0
    env_kwargs: dict = field(default_factory=dict)


#: options of the ``exo_gym`` section of a config file
TRAIN_DEFAULTS = schema_defaults(RunOptions)
#: what PPO (and rl-zoo3) take for a hyperparameter a config does not give
HYPERPARAM_DEFAULTS = schema_defaults(PPOHyperparams)


def config_default(mode: str, key: str):
    """A value of the shipped config ``agents/configs/MODE.yaml`` (``ExoLeg-v0`` section), for help texts."""
    import yaml

    try:
        return (yaml.safe_load((CONFIG_DIR / f"{mode}.yaml").read_text()) or {})[ENV_ID].get(key)
    except (OSError, yaml.YAMLError, KeyError, AttributeError):
        return None


def eval_every(eval_freq: int, timesteps: int, rollout: int, min_evals: int = 4) -> int:
    """Steps between held-out evaluations: the configured ``eval_freq``, but at most a quarter of
    the requested ``timesteps`` (so ``min_evals`` evaluations besides the one at step 0 and the
    final one, whatever the run's length, if it has that many rollouts), in whole rollouts of
    ``rollout = n_steps x n_envs`` steps: the policy only changes between rollouts."""
    rollout = max(1, int(rollout))
    share = max(1, int(timesteps) // max(1, int(min_evals)))
    return max(rollout, min(int(eval_freq), share) // rollout * rollout)


# --- reading a config --------------------------------------------------------------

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
            value = loads_yaml(text, f"--set {key}", "a --set value") if text.strip() else None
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


def _read_file(path: Path) -> dict:
    """The two sections of a config file, as given."""
    import yaml

    if not path.is_file():
        raise ValueError(f"config file {path} does not exist" if not path.exists()
                         else f"config file {path} is not a file")
    try:
        text = path.read_text()
        if path.suffix == ".json":
            data = json.loads(text)
        else:
            data = loads_yaml(text, f"config file {path}", "a train config")
    except (json.JSONDecodeError, yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ValueError(f"config file {path} is not valid {path.suffix[1:].upper() or 'YAML'}: "
                         f"{str(exc).splitlines()[0]}") from None
    if not isinstance(data, dict) or ENV_ID not in data:
        raise ValueError(f"config file {path} needs a top-level key {ENV_ID!r} (rl-zoo3 format)")
    if not isinstance(data[ENV_ID] or {}, dict) or not isinstance(data.get("exo_gym") or {}, dict):
        raise ValueError(f"config file {path}: the {ENV_ID} and exo_gym sections must be mappings")
    if not data[ENV_ID]:
        d = HYPERPARAM_DEFAULTS
        raise ValueError(f"config file {path}: the {ENV_ID} section is empty (give its hyperparameters, at "
                         f"least n_steps and n_envs: PPO's defaults, {d['n_steps']} x {d['n_envs']}, train "
                         f"{d['n_steps'] * d['n_envs']} steps a rollout whatever --timesteps asks)")
    return data


def load_config(mode: str, path=None, overrides=()) -> dict:
    """Hyperparameters (rl-zoo3 format, key ``ExoLeg-v0``) and ``exo_gym`` options, validated.

    Returns ``{"hyperparams": {...}, "exo_gym": {...}}``.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {list(MODES)}, got {mode!r}")
    if path is not None and not str(path).strip():
        raise ValueError(f"--config must name a YAML or JSON file, got {path!r} (omit --config for "
                         f"agents/configs/{mode}.yaml)")
    path = Path(path) if path else CONFIG_DIR / f"{mode}.yaml"
    data = _read_file(path)
    cfg = {"hyperparams": dict(data[ENV_ID] or {}),
           "exo_gym": {**TRAIN_DEFAULTS, "env_kwargs": {}, **(data.get("exo_gym") or {})}}
    apply_overrides(cfg, overrides)
    validate_config(cfg, str(path), cfg.pop("set_keys", ()))
    return cfg


# --- checking a config ----------------------------------------------------------------

def _ppo_keys() -> set[str]:
    from stable_baselines3 import PPO

    own = {"self", "policy", "env", "seed", "device", "tensorboard_log", "verbose", "_init_setup_model"}
    return set(inspect.signature(PPO.__init__).parameters) - own


def _env_arguments() -> list[str]:
    from exo_gym.envs.exo_leg import ExoLegEnv

    return [p for p in inspect.signature(ExoLegEnv.__init__).parameters if p not in ("self", "render_mode")]


def _check_hyperparameter_keys(hp: dict, where) -> None:
    if "env_kwargs" in hp:
        raise ValueError("config: env_kwargs belongs in the exo_gym section (rl-zoo3 passes a "
                         f"{ENV_ID} section to PPO and takes env arguments from --env-kwargs)")
    valid = ZOO_KEYS | _ppo_keys()
    for k in hp:
        if k not in valid:
            raise ValueError(f"{where(k)}: unknown hyperparameter {k!r}")
        if k in UNSUPPORTED:
            raise ValueError(f"{where(k)}: not supported in a config (it takes a Python class)")


def _check_env_arguments(env_kwargs: dict, where) -> None:
    names = _env_arguments()
    for k in env_kwargs:
        if k not in names:
            raise ValueError(f"{where('env_kwargs.' + str(k))}: not an argument of {ENV_ID} "
                             f"(valid: {', '.join(names)})")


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

    _check_hyperparameter_keys(hp, where)
    check_fields(PPOHyperparams, hp, where)
    check_fields(RunOptions, ex, where)
    _check_env_arguments(ex["env_kwargs"], where)
