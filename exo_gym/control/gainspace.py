"""The one gain map: which gains are free, their bounds, and the map to [-1, 1].

The environment's actions and the scipy tuners' decision vectors are both
coordinates ``u`` in ``[-1, 1]^dim`` of a :class:`GainSpace`.  Each free gain
is mapped geometrically (log scale) on each side of its centre value::

    u in [-1, 0]:  g = centre * (low / centre) ** (-u)
    u in [0, 1]:   g = centre * (high / centre) ** u

with the controller's Table 3 value as the centre by default, so ``u = 0``
gives Table 3 *exactly* and the untrained policy's mean action is the
paper's tuning.  A coordinate shared by the three joints is a common factor
on their base values, keeping their ratio (Table 3's lam = 60/65/50 stays
60/65/50 at ``u = 0``); its range is the widest that keeps every joint's
value inside the gain's bounds.  Gains whose bounds span less than a factor of 3 are mapped
linearly on each side instead.

For the paper's Euler discretisation of the IRC filter, bounds on ``wn`` and
``zeta`` that would admit an unstable discrete filter are refused (defaults
are clipped to the stable box), so no coordinate maps to an unstable filter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from exo_gym import _libm as libm
from exo_gym.control.registry import get_controller, make_gains
from exo_gym.fields import NGAIN
from exo_gym.physics.model import JOINTS

__all__ = ["GainSpace", "JOINTS"]

def _parse_params(controller: str, params) -> tuple[str, ...]:
    spec = get_controller(controller)
    valid = spec.gain_names
    if params is None:
        params = spec.default_free or valid
    elif isinstance(params, str):
        params = valid if params == "all" else tuple(p.strip() for p in params.split(",") if p.strip())
    params = tuple(params)
    if not params:
        raise ValueError("params: at least one gain must be free")
    for p in params:
        if p not in valid:
            raise ValueError(f"params: unknown gain {p!r} for {controller} (its gains: {', '.join(valid)})")
    if len(set(params)) != len(params):
        raise ValueError(f"params: repeated gain in {params}")
    return params


@dataclass
class _Slot:
    name: str
    joints: tuple[int, ...]   # joints this coordinate sets
    low: float
    high: float
    centre: float
    log: bool
    scale: float = 1.0    # shared slots: low/high/centre are factors on the base; value = factor x scale

    @property
    def label(self) -> str:
        return self.name if len(self.joints) == 3 else f"{self.name}[{JOINTS[self.joints[0]]}]"


@njit(cache=True, fastmath=False)
def map_row(u, table, base, out):
    """Coordinates ``u`` (dim,) -> gains ``out`` (NGAIN, 3): the one compiled gain map.

    ``table`` (6, dim) holds per coordinate: centre, low, high, log flag,
    gain row, joint (-1: shared by the three joints); ``base`` (NGAIN, 3) the fixed
    gains.  ``u`` is clipped to [-1, 1].
    """
    for r in range(base.shape[0]):
        for j in range(3):
            out[r, j] = base[r, j]
    for k in range(u.shape[0]):
        x = min(max(u[k], -1.0), 1.0)
        c = table[0, k]
        lo = table[1, k]
        hi = table[2, k]
        if x == 0.0:
            v = c
        elif table[3, k] > 0.0:
            v = c * (lo / c) ** (-x) if x < 0.0 else c * (hi / c) ** x
        else:
            v = c + (c - lo) * x if x < 0.0 else c + (hi - c) * x
        row = int(table[4, k])
        jt = int(table[5, k])
        if jt >= 0:
            out[row, jt] = v
        else:
            # a shared coordinate is a common factor on the base values (ratio kept)
            for j in range(3):
                out[row, j] = base[row, j] * v


@njit(cache=True, fastmath=False)
def _map_batch(u, table, base, out):
    for b in range(u.shape[0]):
        map_row(u[b], table, base, out[b])


class GainSpace:
    """Free gains of a controller and their map to ``[-1, 1]^dim``.

    Parameters
    ----------
    controller : {"smc", "stsmc", "smc_irc"}
    params : "all", a comma-separated string or a sequence of gain names, optional
        Free gains; default ``wn, zeta`` for SMC + IRC (the paper's problem),
        every gain otherwise.  ``"all"`` frees every gain of the controller.
    per_joint : bool, optional
        One coordinate per joint and gain (default: True for ``"all"``, else False:
        one shared value for the three joints).
    bounds : dict, optional
        ``{name: (low, high)}`` overriding the controller's bounds (:class:`ControllerSpec`).
    base : gains object, dict or path, optional
        Values of the fixed gains and default centres (Table 3).
    dt, irc_method : float, str
        Used to keep the Euler IRC filter stable.

    Examples
    --------
    >>> space = GainSpace("smc_irc")
    >>> space.labels
    ('wn', 'zeta')
    >>> space.to_gains([0.0, 0.0]).wn
    60.0
    """

    def __init__(self, controller: str = "smc_irc", params=None, per_joint: bool | None = None,
                 bounds: dict | None = None, base=None, dt: float = 0.002, irc_method: str = "zoh") -> None:
        self.spec = get_controller(controller)
        self.controller = controller
        all_requested = isinstance(params, str) and params == "all"
        self.params = _parse_params(controller, params)
        self.per_joint = all_requested if per_joint is None else bool(per_joint)
        self.base = make_gains(controller, base)
        self.dt = float(dt)
        self.irc_method = irc_method
        user_bounds = dict(bounds or {})
        for name, b in user_bounds.items():
            if name not in self.spec.gain_names:
                raise ValueError(f"bounds: unknown gain {name!r} for {controller} "
                                 f"(its gains: {', '.join(self.spec.gain_names)})")
            if name not in self.params:
                raise ValueError(f"bounds: gain {name!r} is not free (free: {', '.join(self.params)})")
            try:
                lo, hi = (float(v) for v in b)
            except (TypeError, ValueError):
                raise ValueError(f"bounds[{name}] must be (low, high), got {b!r}") from None
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise ValueError(f"bounds[{name}] must be finite, got {b!r}")
            if lo <= 0:
                raise ValueError(f"bounds[{name}]: low must be > 0 for a log-scaled gain, got {lo:g}")
            if lo >= hi:
                raise ValueError(f"bounds[{name}]: low must be < high, got ({lo:g}, {hi:g})")
            user_bounds[name] = (lo, hi)
        self.bounds = {}
        for name in self.params:
            lo, hi = user_bounds.get(name, self.spec.bounds[name])
            self.bounds[name] = (lo, hi)
        if self.spec.adjust_bounds is not None:
            self.bounds = self.spec.adjust_bounds(self.bounds, user_bounds, self.base, self.dt, irc_method)
        base_arr = self.base.to_array()
        self.slots: list[_Slot] = []
        for name in self.params:
            lo, hi = self.bounds[name]
            row = base_arr[self.spec.gains.row(name)]
            groups = [(j,) for j in range(3)] if self.per_joint else [(0, 1, 2)]
            for joints in groups:
                if len(joints) == 1:
                    c = min(max(float(row[joints[0]]), lo), hi)
                    self.slots.append(_Slot(name, joints, lo, hi, c, hi / lo >= 3.0))
                    continue
                # shared: a factor on the base values that keeps every joint inside [lo, hi]
                f_lo, f_hi = float(np.max(lo / row)), float(np.min(hi / row))
                if f_lo >= f_hi:
                    raise ValueError(f"bounds[{name}] ({lo:g}, {hi:g}) cannot hold the base values "
                                     f"{row.tolist()} scaled by one common factor; widen them or "
                                     f"use per_joint=True")
                self.slots.append(_Slot(name, joints, f_lo, f_hi, min(max(1.0, f_lo), f_hi),
                                        hi / lo >= 3.0, float(libm.exp(np.mean(libm.log(row))))))
        self.base_array = np.ascontiguousarray(base_arr, dtype=np.float64)
        #: per-coordinate map coefficients read by :func:`map_row`
        self.table = np.array([[sl.centre, sl.low, sl.high, float(sl.log), self.spec.gains.row(sl.name),
                                sl.joints[0] if len(sl.joints) == 1 else -1] for sl in self.slots]).T.copy()

    # --- shape --------------------------------------------------------------
    @property
    def dim(self) -> int:
        return len(self.slots)

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(s.label for s in self.slots)

    def low_high(self) -> tuple[np.ndarray, np.ndarray]:
        """Gain-value bounds per coordinate (shared: of the joints' geometric mean)."""
        return (np.array([s.low * s.scale for s in self.slots]),
                np.array([s.high * s.scale for s in self.slots]))

    # --- maps ------------------------------------------------------------------
    def to_array(self, u) -> np.ndarray:
        """Coordinates ``u`` (dim,) or (B, dim) in [-1, 1] -> gain arrays (NGAIN, 3) or (B, NGAIN, 3)."""
        u = np.asarray(u, dtype=float)
        single = u.ndim == 1
        u = np.atleast_2d(u)
        if u.shape[1] != self.dim:
            raise ValueError(f"expected {self.dim} coordinates ({', '.join(self.labels)}), got {u.shape[1]}")
        if not np.all(np.isfinite(u)):
            raise ValueError("gain coordinates must be finite")
        out = np.empty((u.shape[0], NGAIN, 3))
        _map_batch(np.ascontiguousarray(u), self.table, self.base_array, out)
        return out[0] if single else out

    def to_gains(self, u):
        """Coordinates -> gains object of the controller."""
        return self.spec.gains.from_array(self.to_array(u))

    def from_gains(self, gains) -> np.ndarray:
        """Gains (object, dict, path or (NGAIN, 3) array) -> coordinates in [-1, 1] (clipped)."""
        if isinstance(gains, np.ndarray) and gains.shape == (NGAIN, 3):
            arr = gains
        else:
            arr = make_gains(self.controller, gains).to_array()
        u = np.empty(self.dim)
        for i, s in enumerate(self.slots):
            vals = arr[self.spec.gains.row(s.name), list(s.joints)]
            if len(s.joints) == 1:
                g = float(vals[0])
            else:
                base = self.base_array[self.spec.gains.row(s.name)]
                g = 1.0 if np.array_equal(vals, base) else float(libm.exp(np.mean(libm.log(vals / base))))
            g = min(max(g, s.low), s.high)
            if g == s.centre:
                u[i] = 0.0
            elif s.log:
                u[i] = (-math.log(g / s.centre) / math.log(s.low / s.centre) if g < s.centre
                        else math.log(g / s.centre) / math.log(s.high / s.centre))
            else:
                u[i] = ((g - s.centre) / (s.centre - s.low) if g < s.centre
                        else (g - s.centre) / (s.high - s.centre))
        return u

    def describe(self) -> dict:
        return {"controller": self.controller, "params": list(self.params), "per_joint": self.per_joint,
                "bounds": {k: list(v) for k, v in self.bounds.items()}, "labels": list(self.labels),
                "irc_method": self.irc_method}
