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
    scale: float = 1.0    # shared slots: low/high/centre are factors on the base; value = factor x scale

    @property
    def label(self) -> str:
        return self.name if len(self.joints) == 3 else f"{self.name}[{JOINTS[self.joints[0]]}]"


@njit(cache=True)
def map_row(u, table, base, out):
    """Coordinates ``u`` (dim,) -> gains ``out`` (7, 3): the one compiled gain map.

    ``table`` (6, dim) holds per coordinate: centre, low, high, log flag,
    gain row, joint (-1: shared by the three joints); ``base`` (7, 3) the fixed
    gains.  ``u`` is clipped to [-1, 1].
    """
    for r in range(7):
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


@njit(cache=True)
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
                                        hi / lo >= 3.0, float(np.exp(np.mean(np.log(row))))))
        self.base_array = np.ascontiguousarray(base_arr, dtype=np.float64)
        #: per-coordinate map coefficients read by :func:`map_row`
        self.table = np.array([[sl.centre, sl.low, sl.high, float(sl.log), GAIN_NAMES.index(sl.name),
                                sl.joints[0] if len(sl.joints) == 1 else -1] for sl in self.slots]).T.copy()

    def _stabilise(self, user_bounds: dict) -> None:
        """Euler IRC: make every (wn, zeta) of the box stable, keeping the base gains inside.

        The Euler filter's stable region shrinks as wn and zeta grow, so a box
        is stable iff its far corner is.  User bounds that admit an unstable
        filter are refused; default bounds are shrunk: first zeta's upper bound,
        then wn's, never below the base (Table 3) values.
        """
        base_wn = float(np.max(self.base.per_joint("wn")))
        base_z = float(np.max(self.base.per_joint("zeta")))
        wn_lo, wn_hi = self.bounds.get("wn", (base_wn, base_wn))
        z_lo, z_hi = self.bounds.get("zeta", (base_z, base_z))

        def stable(wn, z):
            return bool(irc_stable_mask(wn, z, self.dt, "euler"))

        if stable(wn_hi, z_hi):
            return
        free_wn = "wn" in self.bounds and "wn" not in user_bounds
        free_z = "zeta" in self.bounds and "zeta" not in user_bounds
        if not (free_wn or free_z):
            raise ValueError(f"bounds: the Euler IRC filter is unstable at wn={wn_hi:g}, zeta={z_hi:g} "
                             f"(dt={self.dt:g}); lower the upper bound of wn or zeta, or use "
                             f"irc_method='zoh'")
        if free_z:
            zs = np.geomspace(max(z_lo, base_z), z_hi, 200)
            ok = irc_stable_mask(wn_hi, zs, self.dt, "euler")
            if ok.any():
                self.bounds["zeta"] = (z_lo, float(zs[ok][-1]))
                return
            z_hi = max(z_lo, base_z) if stable(base_wn, max(z_lo, base_z)) else z_hi
            if z_hi != self.bounds["zeta"][1]:
                self.bounds["zeta"] = (z_lo, z_hi)
        if free_wn:
            ws = np.geomspace(max(wn_lo, base_wn), wn_hi, 400)
            ok = irc_stable_mask(ws, z_hi, self.dt, "euler")
            if ok.any():
                self.bounds["wn"] = (wn_lo, float(ws[ok][-1]))
                return
        raise ValueError(f"bounds: no stable box for the Euler IRC filter contains the base gains "
                         f"(wn={base_wn:g}, zeta={base_z:g}, dt={self.dt:g}); use irc_method='zoh'")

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
        """Coordinates ``u`` (dim,) or (B, dim) in [-1, 1] -> gain arrays (7, 3) or (B, 7, 3)."""
        u = np.asarray(u, dtype=float)
        single = u.ndim == 1
        u = np.atleast_2d(u)
        if u.shape[1] != self.dim:
            raise ValueError(f"expected {self.dim} coordinates ({', '.join(self.labels)}), got {u.shape[1]}")
        if not np.all(np.isfinite(u)):
            raise ValueError("gain coordinates must be finite")
        out = np.empty((u.shape[0], 7, 3))
        _map_batch(np.ascontiguousarray(u), self.table, self.base_array, out)
        return out[0] if single else out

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
            if len(s.joints) == 1:
                g = float(vals[0])
            else:
                base = self.base_array[GAIN_NAMES.index(s.name)]
                g = 1.0 if np.array_equal(vals, base) else float(np.exp(np.mean(np.log(vals / base))))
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
