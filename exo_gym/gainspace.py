"""The one gain map: which gains are free, their bounds, and the map to [-1, 1].

The environment's actions and the scipy tuners' decision vectors are both
coordinates ``u`` in ``[-1, 1]^dim`` of a :class:`GainSpace`.  Each free gain
is mapped geometrically (log scale) on each side of its centre value::

    u in [-1, 0]:  g = centre * (low / centre) ** (-u)
    u in [0, 1]:   g = centre * (high / centre) ** u

with the controller's Table 3 value as the centre by default, so ``u = 0``
gives Table 3 *exactly* and the untrained policy's mean action is the
paper's tuning.  A coordinate shared by the three joints sets the geometric
mean of their values and scales the base values together, keeping their
ratio (Table 3's lam = 60/65/50 stays 60/65/50 at ``u = 0``); bounds then
apply to that geometric mean.  Gains whose bounds span less than a factor of 3 are mapped
linearly on each side instead.

For the paper's Euler discretisation of the IRC filter, bounds on ``wn`` and
``zeta`` that would admit an unstable discrete filter are refused (defaults
are clipped to the stable box), so no coordinate maps to an unstable filter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .controllers import CONTROLLERS, GAIN_NAMES, irc_stable_mask, make_gains

__all__ = ["GainSpace", "DEFAULT_BOUNDS", "JOINTS"]

JOINTS = ("hip", "knee", "ankle")

#: Default bounds around Table 3 (one decade or more on each side where sensible).
DEFAULT_BOUNDS = {
    "lam": (10.0, 300.0),
    "K": (0.5, 50.0),
    "phi": (0.002, 0.2),
    "k1": (1.0, 100.0),
    "k2": (2.0, 300.0),
    "wn": (10.0, 600.0),
    "zeta": (0.3, 10.0),
}


def _parse_params(controller: str, params) -> tuple[str, ...]:
    valid = CONTROLLERS[controller][1]().names()
    if params is None:
        params = ("wn", "zeta") if controller == "smc_irc" else valid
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

    @property
    def label(self) -> str:
        return self.name if len(self.joints) == 3 else f"{self.name}[{JOINTS[self.joints[0]]}]"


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
        ``{name: (low, high)}`` overriding :data:`DEFAULT_BOUNDS`.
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
        if controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {list(CONTROLLERS)}, got {controller!r}")
        self.controller = controller
        all_requested = isinstance(params, str) and params == "all"
        self.params = _parse_params(controller, params)
        self.per_joint = all_requested if per_joint is None else bool(per_joint)
        self.base = make_gains(controller, base)
        self.dt = float(dt)
        self.irc_method = irc_method
        user_bounds = dict(bounds or {})
        for name, b in user_bounds.items():
            if name not in GAIN_NAMES:
                raise ValueError(f"bounds: unknown gain {name!r}")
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
            lo, hi = user_bounds.get(name, DEFAULT_BOUNDS[name])
            self.bounds[name] = (lo, hi)
        if controller == "smc_irc" and irc_method == "euler":
            self._stabilise(user_bounds)
        base_arr = self.base.to_array()
        self.slots: list[_Slot] = []
        for name in self.params:
            lo, hi = self.bounds[name]
            row = base_arr[GAIN_NAMES.index(name)]
            groups = [(j,) for j in range(3)] if self.per_joint else [(0, 1, 2)]
            for joints in groups:
                vals = row[list(joints)]
                c = float(vals[0]) if np.all(vals == vals[0]) else float(np.exp(np.mean(np.log(vals))))
                c = min(max(c, lo), hi)
                self.slots.append(_Slot(name, joints, lo, hi, c, hi / lo >= 3.0))
        self.base_array = base_arr

    def _stabilise(self, user_bounds: dict) -> None:
        """Euler IRC: keep every (wn, zeta) of the box stable."""
        wn_lo, wn_hi = self.bounds.get("wn", (None, None))
        z_lo, z_hi = self.bounds.get("zeta", (None, None))
        wn_vals = [wn_hi] if wn_hi is not None else list(self.base.per_joint("wn"))
        z_vals = [z_hi] if z_hi is not None else list(self.base.per_joint("zeta"))
        # the stable region shrinks with both wn and zeta: check the far corner
        ok = bool(np.all(irc_stable_mask(np.array(wn_vals)[:, None], np.array(z_vals)[None, :],
                                         self.dt, "euler")))
        if ok:
            return
        if "wn" in user_bounds or "wn" not in self.bounds:
            raise ValueError(f"bounds: the Euler IRC filter is unstable inside the wn/zeta bounds for "
                             f"dt={self.dt:g}; lower the upper bound of wn or zeta, or use irc_method='zoh'")
        grid = np.geomspace(wn_lo, wn_hi, 400)
        stable = np.all(irc_stable_mask(grid[:, None], np.array(z_vals)[None, :], self.dt, "euler"), axis=1)
        if not stable.any() or not stable[0]:
            raise ValueError("bounds: no stable wn range for the Euler IRC filter with these zeta bounds")
        self.bounds["wn"] = (wn_lo, float(grid[np.argmin(stable) - 1] if not stable.all() else wn_hi))

    # --- shape --------------------------------------------------------------
    @property
    def dim(self) -> int:
        return len(self.slots)

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(s.label for s in self.slots)

    def low_high(self) -> tuple[np.ndarray, np.ndarray]:
        """Gain-value bounds per coordinate."""
        return np.array([s.low for s in self.slots]), np.array([s.high for s in self.slots])

    # --- maps ------------------------------------------------------------------
    def to_array(self, u) -> np.ndarray:
        """Coordinates ``u`` (dim,) or (B, dim) in [-1, 1] -> gain arrays (7, 3) or (B, 7, 3)."""
        u = np.asarray(u, dtype=float)
        single = u.ndim == 1
        u = np.atleast_2d(u)
        if u.shape[1] != self.dim:
            raise ValueError(f"expected {self.dim} coordinates ({', '.join(self.labels)}), got {u.shape[1]}")
        if not np.all(np.isfinite(u)):
            raise ValueError("gain coordinates must be finite")
        u = np.clip(u, -1.0, 1.0)
        out = np.broadcast_to(self.base_array, (u.shape[0], 7, 3)).copy()
        for i, s in enumerate(self.slots):
            v = self._value(s, u[:, i])
            row = GAIN_NAMES.index(s.name)
            if len(s.joints) == 1:
                out[:, row, s.joints[0]] = v
            else:
                # a shared coordinate scales the base values together (ratio kept)
                ratio = np.where(v == s.centre, 1.0, v / s.centre)
                out[:, row, :] = self.base_array[row] * ratio[:, None]
        return out[0] if single else out

    @staticmethod
    def _value(s: _Slot, u: np.ndarray) -> np.ndarray:
        neg = u < 0
        if s.log:
            v = np.where(neg, s.centre * (s.low / s.centre) ** (-u), s.centre * (s.high / s.centre) ** u)
        else:
            v = np.where(neg, s.centre + (s.centre - s.low) * u, s.centre + (s.high - s.centre) * u)
        return np.where(u == 0.0, s.centre, v)

    def to_gains(self, u):
        """Coordinates -> gains object of the controller."""
        return CONTROLLERS[self.controller][1].from_array(self.to_array(u))

    def from_gains(self, gains) -> np.ndarray:
        """Gains (object, dict, path or (7, 3) array) -> coordinates in [-1, 1] (clipped)."""
        if isinstance(gains, np.ndarray) and gains.shape == (7, 3):
            arr = gains
        else:
            arr = make_gains(self.controller, gains).to_array()
        u = np.empty(self.dim)
        for i, s in enumerate(self.slots):
            vals = arr[GAIN_NAMES.index(s.name), list(s.joints)]
            g = float(vals[0]) if np.all(vals == vals[0]) else float(np.exp(np.mean(np.log(vals))))
            if len(s.joints) == 3:
                base = self.base_array[GAIN_NAMES.index(s.name)]
                if np.array_equal(vals, base):
                    g = s.centre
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
