"""The files of a run, written and read without pickle: models, VecNormalize statistics, metadata.

A run folder is something people send each other, so nothing in it may run code when it is opened:

* **VecNormalize statistics** are ``vecnormalize.json`` (:data:`STATS_FILE`): the running mean,
  variance and count of the observations and of the discounted return, and the settings
  (``norm_obs``, ``norm_reward``, ``clip_obs``, ``clip_reward``, ``epsilon``, ``gamma``,
  ``training``), as strict JSON (:func:`vecnormalize_state`).  Runs of earlier versions wrote
  SB3's pickle ``vecnormalize.pkl`` (:data:`LEGACY_STATS_FILE`); it is read only on request
  (``--trust-pickle``), and then with :func:`exo_gym.io.load_arrays_pickle`, which builds numpy
  arrays and nothing else.
* **Models** are SB3 zips (``model.save``).  SB3 stores everything that is not plain JSON in the
  zip's ``data`` entry with cloudpickle (the spaces, the policy class, schedules, an activation
  class in ``policy_kwargs``); :func:`load_model` replaces every such entry by an object built
  here from the readable fields and the run's configuration, and hands SB3 a copy of the zip
  whose tensors were read with ``torch.load(weights_only=True)``.  No cloudpickled entry is ever
  deserialised.
* ``model.json`` beside a ``model.zip`` says which model it is (final, best, checkpoint) and at
  which step it was saved (:func:`write_model_info`).
"""

from __future__ import annotations

import binascii
import io
import json
import re
import zipfile
from pathlib import Path

import numpy as np

from exo_gym.io import atomic_write_bytes, atomic_write_json, read_json
from exo_gym.runfiles import (  # noqa: F401  (re-exported: agents.files is where users look)
    LEGACY_STATS_FILE,
    MODEL_INFO,
    STATS_FILE,
    STATS_FORMAT,
    STATS_VERSION,
    FrozenObsNorm,
    _first_line,
    read_run_config,
    read_stats,
    stats_path,
)
from exo_gym.sim.limits import LimitError, check_zip_members

from .run_config import HYPERPARAM_DEFAULTS
from .zoo_format import schedule

__all__ = ["STATS_FILE", "LEGACY_STATS_FILE", "MODEL_INFO", "FrozenObsNorm", "vecnormalize_state",
           "save_vecnormalize_atomic", "read_stats", "stats_path", "load_vecnormalize_stats",
           "restore_vecnormalize", "save_model_atomic", "load_model", "read_run_config",
           "write_model_info", "read_model_info", "STATS_FORMAT", "BASE_GAINS"]

#: the run's copy of a gains file given in env_kwargs (the centre of the policy's actions)
BASE_GAINS = "base_gains.json"


# --- VecNormalize statistics ------------------------------------------------------------

def _rms_state(rms) -> dict:
    return {"mean": np.asarray(rms.mean, np.float64).tolist(),
            "var": np.asarray(rms.var, np.float64).tolist(), "count": float(rms.count)}


def vecnormalize_state(vn) -> dict:
    """The plain-JSON state of a ``VecNormalize`` (what :data:`STATS_FILE` holds).

    The per-env running returns are not part of it: SB3's own ``VecNormalize.load`` resets
    them too (``set_venv``)."""
    if getattr(vn, "norm_obs_keys", None):
        raise ValueError("VecNormalize over dict observations is not supported")
    return {"format": STATS_FORMAT, "version": STATS_VERSION,
            "norm_obs": bool(vn.norm_obs), "norm_reward": bool(vn.norm_reward),
            "clip_obs": float(vn.clip_obs), "clip_reward": float(vn.clip_reward),
            "epsilon": float(vn.epsilon), "gamma": float(vn.gamma), "training": bool(vn.training),
            # SB3 keeps no observation statistics when it does not normalise observations
            "obs_rms": _rms_state(vn.obs_rms) if "obs_rms" in vars(vn) else None,
            "ret_rms": _rms_state(vn.ret_rms)}


def save_vecnormalize_atomic(vec_normalize, path) -> Path:
    """Write :func:`vecnormalize_state` as strict JSON, atomically."""
    return atomic_write_json(path, vecnormalize_state(vec_normalize))


def load_vecnormalize_stats(path, trust_pickle: bool = False) -> FrozenObsNorm:
    """The frozen observation normalisation of a statistics file (see :func:`read_stats`)."""
    s = read_stats(path, trust_pickle)
    if not s["norm_obs"]:      # rewards only: observations pass unchanged
        return FrozenObsNorm(0.0, 1.0, 0.0, np.inf, False)
    return FrozenObsNorm(s["obs_rms"]["mean"], s["obs_rms"]["var"], s["epsilon"], s["clip_obs"], True)


def restore_vecnormalize(venv, stats: dict, path="statistics"):
    """A training ``VecNormalize`` around ``venv`` with the statistics of :func:`read_stats`."""
    from stable_baselines3.common.vec_env import VecNormalize

    vn = VecNormalize(venv, training=True, norm_obs=stats["norm_obs"], norm_reward=stats["norm_reward"],
                      clip_obs=stats["clip_obs"], clip_reward=stats["clip_reward"], gamma=stats["gamma"],
                      epsilon=stats["epsilon"])
    want = venv.observation_space.shape
    if stats["obs_rms"] is not None and stats["obs_rms"]["mean"].shape != want:
        raise ValueError(f"VecNormalize statistics {path}: {stats['obs_rms']['mean'].shape} "
                         f"observations, the env has {want}")
    for k in ("obs_rms", "ret_rms"):
        rms = vars(vn).get(k)
        if rms is None or stats[k] is None:
            continue
        rms.mean = np.array(stats[k]["mean"], np.float64).reshape(rms.mean.shape)
        rms.var = np.array(stats[k]["var"], np.float64).reshape(rms.var.shape)
        rms.count = float(stats[k]["count"])
    return vn


# --- model metadata ------------------------------------------------------------------------

def write_model_info(folder, info: dict) -> Path:
    """``folder/model.json``: which model ``folder/model.zip`` is and when it was saved."""
    return atomic_write_json(Path(folder) / MODEL_INFO, info)


def read_model_info(folder) -> dict:
    """``folder/model.json`` as a dict ({} if there is none or it is not an object)."""
    p = Path(folder) / MODEL_INFO
    if not p.is_file():
        return {}
    d = read_json(p, "model info")
    return d if isinstance(d, dict) else {}


# --- SB3 model zips ------------------------------------------------------------------------

def save_model_atomic(model, path) -> Path:
    """``model.save`` into memory, then one atomic write of the zip."""
    buf = io.BytesIO()
    model.save(buf)
    return atomic_write_bytes(path, buf.getvalue())


#: serialised ``data`` entries that only hold the state of a training session: rebuilt empty
_SESSION_KEYS = ("_last_obs", "_last_episode_starts", "_last_original_obs", "ep_info_buffer",
                 "ep_success_buffer", "action_noise", "rollout_buffer_class", "lr_schedule", "env")
_TORCH_CLASSES = {"activation_fn": ("torch.nn.modules.activation", ("Tanh", "ReLU", "ELU", "LeakyReLU",
                                                                    "Sigmoid", "SiLU", "GELU")),
                  "optimizer_class": ("torch.optim.adam", ("Adam",))}


def _serialised(v) -> bool:
    return isinstance(v, dict) and ":serialized:" in v


def _torch_class(key: str, text, path):
    """``"<class 'torch.nn.modules.activation.ReLU'>"`` -> ``torch.nn.ReLU`` (a fixed list only)."""
    import torch

    module, names = _TORCH_CLASSES[key]
    m = re.fullmatch(r"<class '([\w.]+)\.(\w+)'>", str(text))
    if not m or m.group(1) != module or m.group(2) not in names:
        raise ValueError(f"policy_kwargs.{key} {text!r} is not one of {', '.join(names)}")
    return getattr(torch.nn if key == "activation_fn" else torch.optim, m.group(2))


def _policy_kwargs(entry, path) -> dict:
    """The readable fields of a serialised ``policy_kwargs`` dict, with torch classes by name."""
    out = {}
    for k, v in entry.items():
        if k.startswith(":"):
            continue
        if k in _TORCH_CLASSES:
            out[k] = _torch_class(k, v, path)
        elif isinstance(v, str) and v.startswith("<"):
            raise ValueError(f"policy_kwargs.{k} is a Python object ({v[:60]}); only JSON values and "
                             f"{', '.join(_TORCH_CLASSES)} are read")
        else:
            out[k] = v
    return out


def _schedule_value(entry, fallback):
    """A schedule's number from its readable fields (``ConstantSchedule(val=0.2)``), else ``fallback``."""
    m = re.search(r"ConstantSchedule\(val=([-+0-9.eE]+)\)", str(entry.get("value_schedule", "")))
    if m:
        return float(m.group(1))
    return fallback


def _custom_objects(data: dict, path, spaces, hyper: dict) -> dict:
    """A replacement for every cloudpickled entry of ``data`` (so none is deserialised)."""
    from stable_baselines3.common.policies import ActorCriticPolicy

    obs_space, act_space = spaces
    out = {}
    for key, entry in data.items():
        if not _serialised(entry):
            continue
        if key in ("observation_space", "action_space"):
            space = obs_space if key == "observation_space" else act_space
            shape = entry.get("_shape")
            if shape is not None and tuple(shape) != tuple(space.shape):
                raise ValueError(f"{path}: the model's {key} has shape {tuple(shape)}, the run's env "
                                 f"{tuple(space.shape)}")
            out[key] = space
        elif key == "policy_class":
            if entry.get("__module__") != "stable_baselines3.common.policies":
                raise ValueError(f"{path}: policy class from {entry.get('__module__')!r} is not supported "
                                 "(MlpPolicy only)")
            out[key] = ActorCriticPolicy
        elif key == "policy_kwargs":
            out[key] = _policy_kwargs(entry, path)
        elif key in ("learning_rate", "clip_range", "clip_range_vf"):
            value = hyper.get(key, HYPERPARAM_DEFAULTS[key])
            out[key] = schedule(value) if value is not None else _schedule_value(entry, None)
        elif key in _SESSION_KEYS:
            out[key] = None
        else:
            raise ValueError(f"{path}: data entry {key!r} is a pickled Python object; it is not read "
                             "(no code from a model file is run)")
    return out


def _read_zip(path) -> tuple[dict, dict]:
    """(``data`` JSON, {member: bytes} of the zip), with one-line errors naming the file."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"model {path} does not exist")
    try:
        with zipfile.ZipFile(path) as z:
            check_zip_members(z, path)
            members = {n: z.read(n) for n in z.namelist()}
    except LimitError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, NotImplementedError) as exc:
        raise ValueError(f"model {path} is not a readable zip ({_first_line(exc)})") from None
    if "data" not in members or "policy.pth" not in members:
        raise ValueError(f"model {path} is not a stable-baselines3 model (no data or policy.pth in the zip)")
    try:
        data = json.loads(members["data"])
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"model {path}: its data entry is not JSON ({_first_line(exc)})") from None
    if not isinstance(data, dict):
        raise ValueError(f"model {path}: its data entry must be a JSON object")
    return data, members


def _safe_tensors(blob: bytes, name: str, path) -> bytes:
    """A ``.pth`` member read with ``weights_only=True`` and written back by torch."""
    import torch

    try:
        obj = torch.load(io.BytesIO(blob), map_location="cpu", weights_only=True)
    except Exception as exc:      # torch raises UnpicklingError, RuntimeError, EOFError ...: one line
        raise ValueError(f"model {path}: {name} is not a tensors-only file ({_first_line(exc)})") from None
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def load_model(path, spaces, hyper: dict | None = None, env=None):
    """A PPO model from an SB3 zip, running no code from the file.

    Parameters
    ----------
    path : path
        The ``model.zip``.
    spaces : (observation space, action space)
        The run's env spaces (the zip's pickled copies are not read).
    hyper : dict, optional
        The run's hyperparameters (``config.json``): the learning rate and clip range
        schedules, which the zip only holds pickled.
    env : VecEnv, optional
        To continue training (``--resume``).
    """
    from stable_baselines3 import PPO

    path = Path(path)
    data, members = _read_zip(path)
    custom = _custom_objects(data, path, spaces, hyper or {})
    clean = {k: (None if _serialised(v) else v) for k, v in data.items()}
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, blob in members.items():
            if name == "data":
                blob = json.dumps(clean).encode()
            elif name.endswith(".pth"):
                blob = _safe_tensors(blob, name, path)
            z.writestr(name, blob)
    buf.seek(0)
    try:
        return PPO.load(buf, env=env, device="cpu", custom_objects=custom)
    except (RuntimeError, KeyError, ValueError, TypeError, AssertionError, AttributeError,
            binascii.Error) as exc:
        raise ValueError(f"model {path} cannot be loaded ({_first_line(exc)})") from None

