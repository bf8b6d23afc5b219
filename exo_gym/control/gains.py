"""Gain sets: the dataclass base every controller's gains derive from, and reading them.

A controller's gains are a frozen dataclass whose fields are its gain names
and whose defaults are its reference values (Table 3 for the paper's three).
Each gain is a positive scalar (shared by the three joints) or three values,
one per joint.  The kernel reads them as one ``(NGAIN, 3)`` array whose rows
are the controller's gains *in the dataclass's field order*; unused rows are 1.
"""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np

from exo_gym.fields import NGAIN

__all__ = ["Gains", "gain_value", "NGAIN"]


def gain_value(name: str, value) -> float | tuple:
    """A validated gain: a finite positive scalar, or 3 of them (one per joint).

    A boolean is not a number here (``True`` would run as 1), nor is a string."""
    items = list(value) if isinstance(value, (list, tuple, np.ndarray)) and np.ndim(value) == 1 else [value]
    if any(isinstance(v, (bool, np.bool_, str, bytes)) for v in items) or \
            (isinstance(value, np.ndarray) and value.dtype.kind not in "iuf"):
        raise ValueError(f"gain {name} must be a number or 3 numbers, got {value!r}")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"gain {name} must be a number or 3 numbers, got {value!r}") from None
    if arr.ndim == 0:
        v = float(arr)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"gain {name} must be finite and > 0, got {value!r}")
        return v
    if arr.shape != (3,):
        raise ValueError(f"gain {name} must be a scalar or one value per joint (3), got shape {arr.shape}")
    if not (np.all(np.isfinite(arr)) and np.all(arr > 0)):
        raise ValueError(f"gain {name} must be finite and > 0 per joint, got {arr.tolist()}")
    return tuple(float(v) for v in arr)


class Gains:
    """Common behaviour of the gain dataclasses (subclass it with ``@dataclass(frozen=True)``).

    ``controller`` (a class attribute) names the registered controller the gains belong to.
    """

    controller = ""

    def __post_init__(self) -> None:
        if len(fields(self)) > NGAIN:
            raise ValueError(f"{type(self).__name__}: at most {NGAIN} gains, got {len(fields(self))}")
        for f in fields(self):
            object.__setattr__(self, f.name, gain_value(f.name, getattr(self, f.name)))

    @classmethod
    def gain_names(cls) -> tuple[str, ...]:
        """The gains in kernel row order."""
        return tuple(f.name for f in fields(cls))

    def names(self) -> tuple[str, ...]:
        return self.gain_names()

    @classmethod
    def row(cls, name: str) -> int:
        """Row of gain ``name`` in the kernel's gain array."""
        names = cls.gain_names()
        if name not in names:
            raise ValueError(f"unknown gain {name!r} for {cls.controller}; valid: {list(names)}")
        return names.index(name)

    def per_joint(self, name: str) -> np.ndarray:
        return np.broadcast_to(np.asarray(getattr(self, name), dtype=float), (3,)).copy()

    def to_array(self) -> np.ndarray:
        """The (NGAIN, 3) array the kernel reads; rows of unused gains are 1."""
        arr = np.ones((NGAIN, 3))
        for i, f in enumerate(fields(self)):
            arr[i] = self.per_joint(f.name)
        return arr

    def to_dict(self) -> dict:
        """JSON form: a scalar, or a list of 3 per gain."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = v if isinstance(v, float) else list(v)
        return out

    def replace(self, **changes) -> Gains:
        unknown = set(changes) - set(self.names())
        if unknown:
            raise ValueError(f"unknown gain(s) {sorted(unknown)} for {self.controller}; "
                             f"valid: {list(self.names())}")
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d.update(changes)
        return type(self)(**d)

    @classmethod
    def from_array(cls, arr: np.ndarray) -> Gains:
        arr = np.asarray(arr, dtype=float)
        kw = {}
        for i, f in enumerate(fields(cls)):
            row = arr[i]
            kw[f.name] = float(row[0]) if np.all(row == row[0]) else tuple(row)
        return cls(**kw)


def read_gains_json(path) -> dict:
    """The JSON object of a gains file (a tuning result or a plain dict), with clear errors."""
    from exo_gym.io import read_json

    data = read_json(path, "gains file")
    if not isinstance(data, dict):
        raise ValueError(f"gains file {path} must hold a JSON object, got {type(data).__name__}")
    return data
