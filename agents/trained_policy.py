"""A trained policy loaded from its run folder or model.zip, with no code from the folder run.

:func:`load_policy` finds the model (``best/``, the final one, the checkpoint), reads the run's
``config.json``, builds the env's spaces, loads the model with :func:`agents.files.load_model`
and its frozen observation normalisation; :func:`model_origin` says which model it is.
"""

from __future__ import annotations

from pathlib import Path

from exo_gym.io import first_line

from .episodes import open_env
from .files import (
    BASE_GAINS,
    load_model,
    load_vecnormalize_stats,
    read_model_info,
    read_run_config,
    stats_path,
)
from .zoo_format import normalize_kwargs

__all__ = ["find_model", "model_origin", "loaded_line", "load_policy", "open_run_env"]

_KINDS = {"best": "the model of the best held-out evaluation during training", "final": "the final model",
          "checkpoint": "the last checkpoint"}


def find_model(path: Path) -> tuple[Path, Path]:
    """(model.zip, run folder) from a run folder or a model file."""
    if path.is_dir():
        for cand in (path / "best" / "model.zip", path / "model.zip", path / "checkpoint" / "model.zip"):
            if cand.exists():
                return cand, path
        raise ValueError(f"--model: no model.zip in {path} (nor in its best/ or checkpoint/)")
    if not path.exists():
        raise ValueError(f"--model: {path} does not exist")
    if path.suffix != ".zip":
        raise ValueError(f"--model: expected a run folder or a model .zip, got {path}")
    for run in (path.parent, path.parent.parent):
        if (run / "config.json").exists():
            return path, run
    raise ValueError(f"--model: no config.json beside {path} or in its parent folder")


def model_origin(model_path: Path, run: Path, model) -> dict:
    """Which model was loaded: its file, kind (best, final, checkpoint), the step it was saved at."""
    info = read_model_info(model_path.parent)
    kind = info.get("kind") or ("best" if model_path.parent.name == "best" else
                                "checkpoint" if model_path.parent.name == "checkpoint" else "final")
    out = {"file": str(model_path), "kind": kind, "description": _KINDS.get(kind, kind),
           "timesteps": int(info.get("timesteps", model.num_timesteps)),
           "requested_timesteps": info.get("requested_timesteps"), "eval_J_mean": info.get("eval_J_mean"),
           "eval_episodes": info.get("eval_episodes")}
    return out


def loaded_line(origin: dict) -> str:
    """``loaded RUN/best/model.zip: the best held-out ..., saved at step N of M (J ... on K seeds)``."""
    of = f" of {origin['requested_timesteps']} requested" if origin.get("requested_timesteps") else ""
    j = (f"; held-out J {origin['eval_J_mean']:.4g} on {origin['eval_episodes']} callback seeds"
         if origin.get("eval_J_mean") is not None and origin.get("eval_episodes") else "")
    return f"loaded {origin['file']}: {origin['description']}, saved at step {origin['timesteps']}{of}{j}"


def load_policy(path, trust_pickle: bool = False) -> tuple:
    """(model, vecnorm or None, run config, model path) of a run folder or model.zip.

    Nothing in the folder runs code: the config is JSON, the model is read by
    :func:`agents.files.load_model`, the statistics are ``vecnormalize.json`` (a legacy
    ``vecnormalize.pkl`` only with ``trust_pickle``, by the arrays-only unpickler)."""
    model_path, run = find_model(Path(path))
    conf = read_run_config(run / "config.json")
    if isinstance(conf["env_kwargs"].get("gains"), str) and (run / BASE_GAINS).is_file():
        # the run's own copy of its base gains, wherever the folder has moved
        conf["env_kwargs"]["gains"] = str(run / BASE_GAINS)
    env = open_run_env(conf["env_kwargs"], run)
    try:
        spaces = (env.observation_space, env.action_space)
    finally:
        env.close()
    model = load_model(model_path, spaces, conf.get("hyperparams") or {})
    vn_path = stats_path(model_path.parent, trust_pickle)
    vecnorm = load_vecnormalize_stats(vn_path, trust_pickle) if vn_path is not None else None
    try:
        normalize = normalize_kwargs((conf.get("hyperparams") or {}).get("normalize"))
    except ValueError as exc:
        raise ValueError(f"run config {run / 'config.json'}: {exc}") from None
    if vecnorm is None and normalize is not None and normalize.get("norm_obs", True):
        raise ValueError(f"{model_path.parent}: no vecnormalize.json beside {model_path.name} (the run "
                         "normalises observations; without the statistics the policy sees other inputs)")
    if vecnorm is not None:
        vecnorm.training = False
    return model, vecnorm, conf, model_path


def open_run_env(env_kwargs: dict, run: Path):
    try:
        return open_env(env_kwargs)
    except (ValueError, TypeError, KeyError, AttributeError) as exc:
        from exo_gym.sim.limits import LimitError

        if isinstance(exc, LimitError):
            raise
        msg = first_line(exc)
        raise ValueError(f"run config {run / 'config.json'}: env_kwargs: {msg}") from None
