"""Sliding-mode control laws, their gains, and the IRC filter discretisation.

All three controllers share the model-based equivalent term, evaluated with a
*nominal* model (which may differ from the plant)::

    e = q_d - q,   s = de + Lambda e
    tau_eq = M^(q) (ddq_d + Lambda de) + C^(q, dq) dq + G^(q) + F^(dq)

* ``smc``     : tau = tau_eq + K sat(s / phi)
* ``stsmc``   : tau = tau_eq + k1 |s|^(1/2) sign(s) + v,  v[k+1] = v[k] + Ts k2 sign(s[k])
* ``smc_irc`` : tau = tau_eq + y, where y is the switching term w = K sat(s / phi)
  passed through ``y'' + 2 zeta wn y' + wn^2 y = wn^2 w``.

The sign of the switching term is ``+`` for ``e = q_d - q`` (the paper's
printed ``-K sat`` belongs to the opposite error sign).

The IRC filter is discretised either exactly for a zero-order-held input
(``"zoh"``, the default: stable for every wn, zeta > 0) or by the paper's
semi-implicit Euler update, Eqs. (20)-(21) (``"euler"``), which is unstable
once ``Ts`` is too large for ``wn`` and ``zeta``; an unstable setting is
refused up front.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from numba import njit

from .model import dyn_terms, friction_terms

__all__ = ["SMCGains", "STSMCGains", "IRCGains", "CONTROLLERS", "GAIN_NAMES",
           "table3", "make_gains", "irc_matrices", "check_irc_stable", "IRC_METHODS",
           "load_gains_file"]

# Row layout of the (7, 3) gain array the kernel reads.
GAIN_NAMES = ("lam", "K", "phi", "k1", "k2", "wn", "zeta")
G_LAM, G_K, G_PHI, G_K1, G_K2, G_WN, G_ZETA = range(7)
NGAIN = 7

CTRL_SMC, CTRL_STSMC, CTRL_IRC = 0, 1, 2
IRC_METHODS = {"zoh": 0, "euler": 1}


def _gain_value(name: str, value) -> np.ndarray | float:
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


class _Gains:
    """Common behaviour of the gain dataclasses."""

    controller = ""

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _gain_value(f.name, getattr(self, f.name)))

    def per_joint(self, name: str) -> np.ndarray:
        return np.broadcast_to(np.asarray(getattr(self, name), dtype=float), (3,)).copy()

    def to_array(self) -> np.ndarray:
        """The (7, 3) array the kernel reads; rows of unused gains are 1."""
        arr = np.ones((NGAIN, 3))
        for f in fields(self):
            arr[GAIN_NAMES.index(f.name)] = self.per_joint(f.name)
        return arr

    def to_dict(self) -> dict:
        """JSON form: a scalar, or a list of 3 per gain."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = v if isinstance(v, float) else list(v)
        return out

    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in fields(self))

    def replace(self, **changes) -> _Gains:
        unknown = set(changes) - set(self.names())
        if unknown:
            raise ValueError(f"unknown gain(s) {sorted(unknown)} for {self.controller}; "
                             f"valid: {list(self.names())}")
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d.update(changes)
        return type(self)(**d)

    @classmethod
    def from_array(cls, arr: np.ndarray) -> _Gains:
        arr = np.asarray(arr, dtype=float)
        kw = {}
        for f in fields(cls):
            row = arr[GAIN_NAMES.index(f.name)]
            kw[f.name] = float(row[0]) if np.all(row == row[0]) else tuple(row)
        return cls(**kw)


@dataclass(frozen=True)
class SMCGains(_Gains):
    """Classical SMC with boundary layer (Table 3 defaults)."""

    lam: float | tuple = (60.0, 65.0, 50.0)
    K: float | tuple = (5.0, 6.5, 5.0)
    phi: float | tuple = 0.02
    controller = "smc"


@dataclass(frozen=True)
class STSMCGains(_Gains):
    """Super-twisting SMC (Table 3 defaults)."""

    lam: float | tuple = (60.0, 65.0, 50.0)
    k1: float | tuple = (10.0, 12.5, 10.0)
    k2: float | tuple = (20.0, 30.0, 20.0)
    controller = "stsmc"


@dataclass(frozen=True)
class IRCGains(_Gains):
    """SMC whose switching term passes the second-order IRC filter (Table 3)."""

    lam: float | tuple = (60.0, 65.0, 50.0)
    K: float | tuple = (5.0, 6.5, 5.0)
    phi: float | tuple = 0.02
    wn: float | tuple = 60.0
    zeta: float | tuple = 3.0
    controller = "smc_irc"


CONTROLLERS = {"smc": (CTRL_SMC, SMCGains), "stsmc": (CTRL_STSMC, STSMCGains),
               "smc_irc": (CTRL_IRC, IRCGains)}


def controller_id(name: str) -> int:
    if name not in CONTROLLERS:
        raise ValueError(f"controller must be one of {list(CONTROLLERS)}, got {name!r}")
    return CONTROLLERS[name][0]


def table3(controller: str) -> _Gains:
    """The paper's Table 3 gains for a controller."""
    controller_id(controller)
    return CONTROLLERS[controller][1]()


def make_gains(controller: str, gains=None, **overrides) -> _Gains:
    """Gains for ``controller`` from a gains object, a dict, a result file or defaults.

    ``overrides`` replace single gains (``None`` values are ignored).
    """
    controller_id(controller)
    cls = CONTROLLERS[controller][1]
    if gains is None:
        g = cls()
    elif isinstance(gains, _Gains):
        if not isinstance(gains, cls):
            raise ValueError(f"gains are for {gains.controller}, not {controller}")
        g = gains
    elif isinstance(gains, (str, Path)):
        g = load_gains_file(gains, controller)
    elif isinstance(gains, dict):
        valid = {f.name for f in fields(cls)}
        unknown = set(gains) - valid
        if unknown:
            raise ValueError(f"unknown gain(s) {sorted(unknown)} for {controller}; valid: {sorted(valid)}")
        g = cls(**gains)
    else:
        raise ValueError(f"gains must be a gains object, a dict or a file path, got {type(gains).__name__}")
    overrides = {k: v for k, v in overrides.items() if v is not None}
    return g.replace(**overrides) if overrides else g


def load_gains_file(path, controller: str | None = None) -> _Gains:
    """Read gains from a JSON file: a tuning result (key ``gains``) or a plain dict."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"gains file {path} does not exist") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"gains file {path} is not valid JSON: {exc}") from None
    ctrl = controller or data.get("controller") or data.get("settings", {}).get("controller")
    if ctrl is None:
        raise ValueError(f"gains file {path} does not say which controller it is for")
    file_ctrl = data.get("controller") or data.get("settings", {}).get("controller")
    if file_ctrl is not None and controller is not None and file_ctrl != controller:
        raise ValueError(f"gains file {path} is for controller {file_ctrl}, not {controller}")
    gains = data.get("gains", data)
    gains = {k: v for k, v in gains.items() if k in GAIN_NAMES}
    return make_gains(ctrl, gains)


# ---------------------------------------------------------------------------
# IRC filter discretisation
# ---------------------------------------------------------------------------


@njit(cache=True)
def _expm_aug(wn, zeta, ts):
    """exp of the augmented (3x3) ZOH matrix in scaled coordinates z = (y, y'/wn)."""
    a = np.zeros((3, 3))
    a[0, 1] = wn * ts
    a[1, 0] = -wn * ts
    a[1, 1] = -2.0 * zeta * wn * ts
    a[1, 2] = wn * ts
    norm = 0.0
    for i in range(3):
        r = 0.0
        for j in range(3):
            r += abs(a[i, j])
        norm = max(norm, r)
    sq = 0
    while norm > 0.25:
        norm *= 0.5
        sq += 1
    scale = 0.5**sq
    for i in range(3):
        for j in range(3):
            a[i, j] *= scale
    # Taylor series and squaring with explicit 3x3 products: `@` on 3x3 arrays
    # goes through BLAS with an allocation per product, which dominated a
    # 10-step segment
    e = np.eye(3)
    term = np.eye(3)
    tmp = np.empty((3, 3))
    for n in range(1, 14):
        for i in range(3):
            for j in range(3):
                tmp[i, j] = (term[i, 0] * a[0, j] + term[i, 1] * a[1, j] + term[i, 2] * a[2, j]) / n
        for i in range(3):
            for j in range(3):
                term[i, j] = tmp[i, j]
                e[i, j] += tmp[i, j]
    for _ in range(sq):
        for i in range(3):
            for j in range(3):
                tmp[i, j] = e[i, 0] * e[0, j] + e[i, 1] * e[1, j] + e[i, 2] * e[2, j]
        for i in range(3):
            for j in range(3):
                e[i, j] = tmp[i, j]
    return e


@njit(cache=True)
def irc_matrices_into(wn, zeta, ts, method, ad, bd):
    """Discrete filter x[k+1] = Ad x[k] + Bd w[k], y[k] = x0[k], x = (y, y').

    ``method`` 0: exact for a zero-order-held w; 1: the paper's Eqs. (20)-(21).
    """
    if method == 0:
        e = _expm_aug(wn, zeta, ts)
        # back to physical coordinates x = S z, S = diag(1, wn)
        ad[0, 0] = e[0, 0]
        ad[0, 1] = e[0, 1] / wn
        ad[1, 0] = e[1, 0] * wn
        ad[1, 1] = e[1, 1]
        bd[0] = e[0, 2]
        bd[1] = e[1, 2] * wn
    else:
        # dy' = dy + Ts (-2 zeta wn dy - wn^2 y + wn^2 w);  y' = y + Ts dy'
        a11 = 1.0 - 2.0 * zeta * wn * ts
        ad[1, 0] = -ts * wn * wn
        ad[1, 1] = a11
        ad[0, 0] = 1.0 - ts * ts * wn * wn
        ad[0, 1] = ts * a11
        bd[1] = ts * wn * wn
        bd[0] = ts * ts * wn * wn


def irc_matrices(wn: float, zeta: float, ts: float, method: str = "zoh") -> tuple[np.ndarray, np.ndarray]:
    """Return ``(Ad, Bd)`` of the discrete IRC filter for one joint."""
    if method not in IRC_METHODS:
        raise ValueError(f"irc_method must be one of {list(IRC_METHODS)}, got {method!r}")
    ad = np.zeros((2, 2))
    bd = np.zeros(2)
    irc_matrices_into(float(wn), float(zeta), float(ts), IRC_METHODS[method], ad, bd)
    return ad, bd


def irc_spectral_radius(wn: float, zeta: float, ts: float, method: str = "zoh") -> float:
    ad, _ = irc_matrices(wn, zeta, ts, method)
    return float(np.max(np.abs(np.linalg.eigvals(ad))))


def irc_stable_mask(wn, zeta, ts: float, method: str = "zoh") -> np.ndarray:
    """Elementwise: is the discrete filter stable (spectral radius < 1)?

    Uses Jury's test on the characteristic polynomial z^2 - tr z + det.
    """
    wn = np.asarray(wn, dtype=float)
    zeta = np.asarray(zeta, dtype=float)
    if method == "zoh":
        return (wn > 0) & (zeta > 0)
    a = 2.0 * zeta * wn * ts
    b = (wn * ts) ** 2
    tr = 2.0 - a - b
    det = 1.0 - a
    return (np.abs(det) < 1.0) & (np.abs(tr) < 1.0 + det)


def check_irc_stable(wn, zeta, ts: float, method: str = "zoh") -> None:
    """Raise ``ValueError`` if the discrete IRC filter is unstable for any joint."""
    if method not in IRC_METHODS:
        raise ValueError(f"irc_method must be one of {list(IRC_METHODS)}, got {method!r}")
    wn = np.broadcast_to(np.asarray(wn, dtype=float), (3,))
    zeta = np.broadcast_to(np.asarray(zeta, dtype=float), (3,))
    for j in range(3):
        rho = irc_spectral_radius(wn[j], zeta[j], ts, method)
        if not rho < 1.0:
            raise ValueError(
                f"IRC filter unstable for joint {j} with wn={wn[j]:g}, zeta={zeta[j]:g}, "
                f"Ts={ts:g} ({method}: spectral radius {rho:.3f} >= 1); lower wn or zeta, "
                f"shorten dt, or use irc_method='zoh'")


# ---------------------------------------------------------------------------
# Control law (one control step, compiled)
# ---------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _sat(x):
    if x > 1.0:
        return 1.0
    if x < -1.0:
        return -1.0
    return x


@njit(cache=True, inline="always")
def _sign(x):
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0


@njit(cache=True, inline="always")
def control_law(ctrl, gains, nom, qm, dqm, ref, xf, vst, ad, bd, ts, tau, s_out, e_out):
    """One control step: writes tau (commanded torque), s and e; updates xf, vst.

    ``xf`` (3, 2) holds the IRC filter state (y, y') per joint and ``vst`` (3,)
    the super-twisting integrator v; ``ad`` (3, 2, 2), ``bd`` (3, 2) are the
    discrete filter matrices.
    """
    e0 = ref[0, 0] - qm[0]
    e1 = ref[0, 1] - qm[1]
    e2 = ref[0, 2] - qm[2]
    de0 = ref[1, 0] - dqm[0]
    de1 = ref[1, 1] - dqm[1]
    de2 = ref[1, 2] - dqm[2]
    a0 = ref[2, 0] + gains[G_LAM, 0] * de0
    a1 = ref[2, 1] + gains[G_LAM, 1] * de1
    a2 = ref[2, 2] + gains[G_LAM, 2] * de2
    m00, m01, m02, m11, m12, m22, h0, h1, h2, g0, g1, g2 = dyn_terms(
        nom, qm[0], qm[1], qm[2], dqm[0], dqm[1], dqm[2])
    f0, f1, f2 = friction_terms(nom, dqm[0], dqm[1], dqm[2])
    tau[0] = m00 * a0 + m01 * a1 + m02 * a2 + h0 + g0 + f0
    tau[1] = m01 * a0 + m11 * a1 + m12 * a2 + h1 + g1 + f1
    tau[2] = m02 * a0 + m12 * a1 + m22 * a2 + h2 + g2 + f2
    e_out[0] = e0
    e_out[1] = e1
    e_out[2] = e2
    s_out[0] = de0 + gains[G_LAM, 0] * e0
    s_out[1] = de1 + gains[G_LAM, 1] * e1
    s_out[2] = de2 + gains[G_LAM, 2] * e2
    for j in range(3):
        s = s_out[j]
        if ctrl == CTRL_SMC:
            tau[j] += gains[G_K, j] * _sat(s / gains[G_PHI, j])
        elif ctrl == CTRL_STSMC:
            tau[j] += gains[G_K1, j] * math.sqrt(abs(s)) * _sign(s) + vst[j]
            vst[j] += ts * gains[G_K2, j] * _sign(s)
        else:
            w = gains[G_K, j] * _sat(s / gains[G_PHI, j])
            y = xf[j, 0]
            dy = xf[j, 1]
            tau[j] += y
            xf[j, 0] = ad[j, 0, 0] * y + ad[j, 0, 1] * dy + bd[j, 0] * w
            xf[j, 1] = ad[j, 1, 0] * y + ad[j, 1, 1] * dy + bd[j, 1] * w
