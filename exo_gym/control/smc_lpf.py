"""SMC whose switching term passes a first-order low-pass filter: the simplest alternative to the
paper's second-order stage.

    w = K sat(s / phi),   y' = wc (w - y),   tau = tau_eq + y

The filter is discretised exactly for a zero-order-held ``w`` (``"zoh"``, the default:
``y[k+1] = a y[k] + (1 - a) w[k]`` with ``a = exp(-wc Ts)``, stable for every ``wc > 0``) or by
forward Euler (``"euler"``: ``a = 1 - wc Ts``, unstable once ``wc Ts >= 2``; refused up front).
As for ``smc_irc``, the torque of step k carries the filter output ``y[k]`` before this step's
input enters (the exact sample of the continuous filter driven by the held ``w``).

Defaults (Table 3 of Hamza et al. 2026 for lam, K, phi): ``wc = 10 rad/s``, the dominant pole
of the paper's second-order filter.  With ``zeta = 3`` and ``wn = 60 rad/s`` that filter is
``1 / (1 + (2 zeta / wn) s + s^2 / wn^2)``; its low-frequency part is ``1 / (1 + 0.1 s)``, a
first-order lag of corner ``wn / (2 zeta) = 10 rad/s`` (its poles are near -10.3 and -350 rad/s).

Controller state: ``cs[j]`` holds the filter output y of joint j; ``prepare`` writes ``a`` of
joint j into ``pre[j]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from exo_gym import _libm as libm
from exo_gym._jit import FASTMATH
from exo_gym.control.common import sat, smc_equivalent
from exo_gym.control.gains import Gains
from exo_gym.control.registry import METHODS, ControllerSpec

__all__ = ["LPFGains", "lpf_pole", "check_lpf_stable", "lpf_stable_bounds", "SPEC"]

LAM, K, PHI, WC = 0, 1, 2, 3   # gain rows


@dataclass(frozen=True)
class LPFGains(Gains):
    """SMC with a first-order low-pass filter on the switching term (Table 3 lam, K, phi)."""

    lam: float | tuple = (60.0, 65.0, 50.0)
    K: float | tuple = (5.0, 6.5, 5.0)
    phi: float | tuple = 0.02
    wc: float | tuple = 10.0
    controller = "smc_lpf"


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def _pole(wc, ts, method):
    if method == 0:
        return math.exp(-wc * ts)
    return 1.0 - wc * ts


def lpf_pole(wc, ts: float, method: str = "zoh") -> np.ndarray:
    """The discrete filter's pole ``a`` per joint (``y[k+1] = a y[k] + (1 - a) w[k]``)."""
    if method not in METHODS:
        raise ValueError(f"irc_method must be one of {list(METHODS)}, got {method!r}")
    wc = np.broadcast_to(np.asarray(wc, dtype=float), (3,))
    return libm.exp(-wc * ts) if method == "zoh" else 1.0 - wc * ts


def check_lpf_stable(wc, ts: float, method: str = "zoh") -> None:
    """Raise ``ValueError`` if the discrete filter is unstable (|a| >= 1) for any joint."""
    a = lpf_pole(wc, ts, method)
    wcs = np.broadcast_to(np.asarray(wc, dtype=float), (3,))
    for j in range(3):
        if not (math.isfinite(a[j]) and abs(a[j]) < 1.0):
            raise ValueError(f"low-pass filter unstable for joint {j} with wc={wcs[j]:g}, Ts={ts:g} "
                             f"({method}: pole {a[j]:.3f}, |pole| >= 1); lower wc below "
                             f"{2.0 / ts:g} rad/s, shorten dt, or use irc_method='zoh'")


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def lpf_prepare(gains, ts, method, pre):
    for j in range(3):
        pre[j] = _pole(gains[WC, j], ts, method)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def lpf_law(gains, nom, qm, dqm, ref, cs, pre, ts, tau, s, e, de):
    smc_equivalent(gains[LAM], nom, qm, dqm, ref, tau, s, e, de)
    for j in range(3):
        w = gains[K, j] * sat(s[j] / gains[PHI, j])
        y = cs[j]
        tau[j] += y
        a = pre[j]
        cs[j] = a * y + (1.0 - a) * w


def _check(gains, ts, method):
    check_lpf_stable(gains.wc, ts, method)


def lpf_stable_bounds(bounds: dict, user_bounds: dict, base, ts: float, method: str) -> dict:
    """Euler filter: keep ``wc`` below ``2 / Ts`` (a user bound beyond it is refused)."""
    if method != "euler" or "wc" not in bounds:
        return bounds
    lo, hi = bounds["wc"]
    limit = 0.99 * 2.0 / ts
    if hi < limit:
        return bounds
    if "wc" in user_bounds:
        raise ValueError(f"bounds[wc]: the Euler low-pass filter is unstable at wc={hi:g} (dt={ts:g}); "
                         f"keep wc below {2.0 / ts:g} rad/s or use irc_method='zoh'")
    base_wc = float(np.max(base.per_joint("wc")))
    if base_wc >= limit or lo >= limit:
        raise ValueError(f"bounds: no stable box for the Euler low-pass filter contains wc={base_wc:g} "
                         f"(dt={ts:g}); use irc_method='zoh'")
    return {**bounds, "wc": (lo, limit)}


def _design_report(gains, ts, method):
    a = lpf_pole(gains.wc, ts, method)
    rho = float(np.max(np.abs(a)))
    return {"lpf_filter_stable": {"bound": "|pole| < 1", "value": rho, "ok": rho < 1.0, "method": method}}


def lpf_python_init(g, ts, method):
    check_lpf_stable(g["wc"], ts, method)
    return {"y": np.zeros(3), "a": lpf_pole(g["wc"], ts, method)}


def lpf_python(g, tau_eq, s, ts, state):
    w = g["K"] * np.clip(s / g["phi"], -1.0, 1.0)
    y = state["y"].copy()     # the filter output y[k] before this step's input enters
    state["y"] = state["a"] * y + (1.0 - state["a"]) * w
    return tau_eq + y


def lpf_c_code(method: str) -> dict:
    """The C99 pieces of this law for :mod:`exo_gym.export.c`: the filter output y is its state,
    the pole ``a`` is derived from wc and Ts in ``exo_ctrl_update`` (as :func:`lpf_prepare`)."""
    if method not in METHODS:
        raise ValueError(f"irc_method must be one of {list(METHODS)}, got {method!r}")
    pole = "exp(-c->gains.wc[j] * c->ts)" if method == "zoh" else "1.0 - c->gains.wc[j] * c->ts"
    return {
        "doc": ["w = K sat(s / phi),   y' = wc (w - y),   tau = tau_eq + y",
                "y[k+1] = a y[k] + (1 - a) w[k], a = "
                + ("exp(-wc Ts): exact for a zero-order-held w" if method == "zoh"
                   else "1 - wc Ts: forward Euler")],
        "gains": {"lam": "Lambda: slope of the sliding surface s = de + Lambda e (1/s)",
                  "K": "switching gain (Nm)", "phi": "boundary-layer width (rad/s)",
                  "wc": "corner frequency of the low-pass filter (rad/s)"},
        "state": "exo_real y[3];   /* filter output y per joint, zero at reset */",
        "derived": "exo_real a[3];   /* the discrete filter's pole per joint */",
        "prepare": f"""\
    for (int j = 0; j < 3; ++j)
        c->derived.a[j] = {pole};
""",
        "reset": """\
    for (int j = 0; j < 3; ++j)
        c->state.y[j] = 0.0;
""",
        "law": """\
    exo_real s[3];   /* sliding variable s = de + Lambda e */
    /* tau = tau_eq: the equivalent term with the nominal model */
    exo_smc_equivalent(&c->model, c->gains.lam, q, dq, rd, tau, s);
    for (int j = 0; j < 3; ++j) {
        /* w = K sat(s / phi): the switching term, the filter's input */
        const exo_real w = c->gains.K[j] * exo_sat(s[j] / c->gains.phi[j]);
        const exo_real y = c->state.y[j], a = c->derived.a[j];
        /* tau = tau_eq + y[k]: the filter's output before this step's input enters */
        tau[j] += y;
        /* y[k+1] = a y[k] + (1 - a) w[k] */
        c->state.y[j] = a * y + (1.0 - a) * w;
    }
""",
    }


SPEC = ControllerSpec(
    name="smc_lpf", label="SMC + LPF", colour="tab:orange", gains=LPFGains,
    bounds={"lam": (10.0, 300.0), "K": (0.5, 50.0), "phi": (0.002, 0.2), "wc": (1.0, 900.0)},
    law=lpf_law, prepare=lpf_prepare, state_width=3, check=_check, adjust_bounds=lpf_stable_bounds,
    python_law=lpf_python, python_init=lpf_python_init, design_report=_design_report, c_code=lpf_c_code,
    description="SMC whose switching term passes a first-order low-pass filter",
    reference="first-order alternative to Hamza et al. 2026, Eqs. (17)-(21); wc = wn / (2 zeta) "
              "of their Table 3 filter")
