"""rl-zoo3's value formats in a config's ``ExoLeg-v0`` section, read without eval.

rl-zoo3 writes some hyperparameters as Python text: ``normalize: "dict(norm_obs=True)"``,
``policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh)"``, ``learning_rate: lin_3e-4``.
These functions turn them into what stable-baselines3 takes (VecNormalize keywords, a torch
activation class, a schedule), with one-line refusals; :mod:`agents.run_config` checks a whole
config with them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, ClassVar

from .checks import Range, check_fields, count, literal_call

__all__ = ["VecNormalizeOptions", "normalize_kwargs", "ACTIVATIONS", "activation_class", "ppo_policy_kwargs",
           "schedule", "net_arch_widths", "MAX_LAYER"]

#: activation functions a config may name (``torch.nn.<name>``)
ACTIVATIONS = ("Tanh", "ReLU", "ELU", "LeakyReLU", "Sigmoid", "SiLU", "GELU")
#: the widest layer of ``net_arch``
MAX_LAYER = 4096


@dataclass(frozen=True)
class VecNormalizeOptions:
    """The keys of rl-zoo3's ``normalize: dict(...)`` (SB3's ``VecNormalize`` keywords)."""

    UNKNOWN: ClassVar[str] = "normalize: unknown key {key!r} (valid: {valid})"

    clip_obs: Annotated[float, Range(0.0, low_open=True)] = 10.0
    clip_reward: Annotated[float, Range(0.0, low_open=True)] = 10.0
    epsilon: Annotated[float, Range(0.0, low_open=True)] = 1e-8
    norm_obs: bool = True
    norm_reward: bool = True


def normalize_kwargs(value) -> dict | None:
    """rl-zoo3's ``normalize`` (bool, dict or ``"dict(...)"``) -> VecNormalize kwargs or None."""
    if value is None or value is False:
        return None
    if value is True:
        return {"norm_obs": True, "norm_reward": True}
    d = literal_call(value, "normalize") if isinstance(value, str) else value
    if not isinstance(d, dict):
        raise ValueError(f"normalize must be true/false or dict(norm_obs=..., norm_reward=...), "
                         f"got {value!r}")
    check_fields(VecNormalizeOptions, d, lambda key: f"normalize.{key}")
    return dict(d)


def activation_class(act, where: str = "policy_kwargs.activation_fn"):
    """``"nn.ReLU"`` (or ``"ReLU"``, any case) -> ``torch.nn.ReLU``; only :data:`ACTIVATIONS`."""
    import torch.nn as nn

    name = str(act).split(".")[-1]
    match = {a.lower(): a for a in ACTIVATIONS}.get(name.lower())
    if match is None:
        raise ValueError(f"{where}: unknown activation {act!r} (valid: {', '.join(ACTIVATIONS)})")
    return getattr(nn, match)


def ppo_policy_kwargs(value) -> dict:
    """A config's ``policy_kwargs`` (a mapping or ``"dict(...)"``) as PPO takes it (torch classes)."""
    d = literal_call(value, "policy_kwargs") if isinstance(value, str) else dict(value or {})
    if isinstance(d.get("activation_fn"), str):
        d["activation_fn"] = activation_class(d["activation_fn"])
    return d


def schedule(value):
    """rl-zoo3's ``"lin_3e-4"`` -> linear decay to 0; numbers pass through."""
    if isinstance(value, str) and value.startswith("lin_"):
        v0 = float(value[4:])
        return lambda progress_remaining: progress_remaining * v0
    return value


def net_arch_widths(v, where: str) -> list[int]:
    """Layer widths of ``net_arch`` (a list, or rl-zoo3's ``dict(pi=[...], vf=[...])``)."""
    lists = [v] if isinstance(v, list) else list(v.values()) if isinstance(v, dict) else None
    if lists is None or (isinstance(v, dict) and not set(v) <= {"pi", "vf"}):
        raise ValueError(f"{where} must be a list of layer widths or dict(pi=[...], vf=[...]), got {v!r}")
    widths = []
    for layers in lists:
        if not isinstance(layers, list) or len(layers) > 16:
            raise ValueError(f"{where} must list at most 16 layer widths, got {layers!r}")
        widths += [count(w, f"{where} layer width", 1, MAX_LAYER) for w in layers]
    return widths
