"""SMC whose switching term passes the paper's second-order "IRC" filter (Table 3 gains).

    w = K sat(s / phi),   y'' + 2 zeta wn y' + wn^2 y = wn^2 w,   tau = tau_eq + y

Hamza et al. 2026, Eqs. (17)-(21).  What the paper calls integral resonant
control is this unit-DC-gain second-order low-pass filter on the switching
term (see the reading notes); it is reproduced as printed.

The filter is discretised either exactly for a zero-order-held input
(``"zoh"``, the default: stable for every wn, zeta > 0) or by the paper's
semi-implicit Euler update, Eqs. (20)-(21) (``"euler"``), which is unstable
once ``Ts`` is too large for ``wn`` and ``zeta``; an unstable setting is
refused up front (:func:`check_irc_stable`) and the gain map keeps its box
inside the stable region (:func:`stable_bounds`).

Controller state: ``cs[2 j], cs[2 j + 1]`` hold the filter's (y, y') of joint j;
``prepare`` writes the discrete matrices of joint j into ``pre[6 j: 6 j + 6]``
as Ad00, Ad01, Ad10, Ad11, Bd0, Bd1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from exo_gym._jit import FASTMATH
from exo_gym.control.common import sat, smc_equivalent
from exo_gym.control.gains import Gains
from exo_gym.control.registry import METHODS, ControllerSpec

__all__ = ["IRCGains", "irc_matrices", "irc_matrices_into", "irc_spectral_radius", "irc_stable_mask",
           "check_irc_stable", "stable_bounds", "SPEC"]

LAM, K, PHI, WN, ZETA = 0, 1, 2, 3, 4   # gain rows


@dataclass(frozen=True)
class IRCGains(Gains):
    """SMC whose switching term passes the second-order IRC filter (Table 3)."""

    lam: float | tuple = (60.0, 65.0, 50.0)
    K: float | tuple = (5.0, 6.5, 5.0)
    phi: float | tuple = 0.02
    wn: float | tuple = 60.0
    zeta: float | tuple = 3.0
    controller = "smc_irc"


# The steps of _expm_aug, each inlined into it: fastmath off, so every helper does the same
# floating-point operations in the same order as the single function it was split from
_STEP = dict(cache=True, fastmath=False, error_model="numpy", forceinline=True)


@njit(**_STEP)
def _aug_matrix(wn, zeta, ts):
    """Ts times the augmented (3x3) matrix of the filter in scaled coordinates z = (y, y'/wn, w)."""
    a = np.zeros((3, 3))
    a[0, 1] = wn * ts
    a[1, 0] = -wn * ts
    a[1, 1] = -2.0 * zeta * wn * ts
    a[1, 2] = wn * ts
    return a


@njit(**_STEP)
def _inf_norm(a):
    """The infinity norm (largest absolute row sum) of a 3x3 matrix."""
    norm = 0.0
    for i in range(3):
        r = 0.0
        for j in range(3):
            r += abs(a[i, j])
        norm = max(norm, r)
    return norm


@njit(**_STEP)
def _halvings(norm):
    """How many halvings bring ``norm`` to at most 1/4."""
    sq = 0
    while norm > 0.25 and sq < 1100:     # a finite double halves below 0.25 in < 1100 steps
        norm *= 0.5
        sq += 1
    return sq


@njit(**_STEP)
def _scale_into(a, scale):
    for i in range(3):
        for j in range(3):
            a[i, j] *= scale


@njit(**_STEP)
def _copy_into(dst, src):
    for i in range(3):
        for j in range(3):
            dst[i, j] = src[i, j]


@njit(**_STEP)
def _taylor(a, tmp):
    """sum_{n < 14} a^n / n!, with explicit 3x3 products: `@` on 3x3 arrays goes through BLAS
    with an allocation per product, which dominated a 10-step segment."""
    e = np.eye(3)
    term = np.eye(3)
    for n in range(1, 14):
        for i in range(3):
            for j in range(3):
                tmp[i, j] = (term[i, 0] * a[0, j] + term[i, 1] * a[1, j] + term[i, 2] * a[2, j]) / n
        for i in range(3):
            for j in range(3):
                term[i, j] = tmp[i, j]
                e[i, j] += tmp[i, j]
    return e


@njit(**_STEP)
def _square_into(e, sq, tmp):
    """e <- e^(2^sq) by ``sq`` squarings."""
    for _ in range(sq):
        for i in range(3):
            for j in range(3):
                tmp[i, j] = e[i, 0] * e[0, j] + e[i, 1] * e[1, j] + e[i, 2] * e[2, j]
        _copy_into(e, tmp)


@njit(cache=True, fastmath=False, error_model="numpy")
def _expm_aug(wn, zeta, ts):
    """exp of the augmented (3x3) ZOH matrix in scaled coordinates z = (y, y'/wn).

    Scaling and squaring of a 13-term Taylor series.
    """
    a = _aug_matrix(wn, zeta, ts)
    norm = _inf_norm(a)
    if not math.isfinite(norm):
        # wn * zeta * Ts overflowed (the validation refuses such gains; this guards direct
        # callers): a NaN filter makes the episode fail as non-finite instead of looping forever
        a[:, :] = np.nan
        return a
    sq = _halvings(norm)
    _scale_into(a, 0.5**sq)
    tmp = np.empty((3, 3))
    e = _taylor(a, tmp)
    _square_into(e, sq, tmp)
    return e


@njit(cache=True, fastmath=False, error_model="numpy")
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
    if method not in METHODS:
        raise ValueError(f"irc_method must be one of {list(METHODS)}, got {method!r}")
    ad = np.zeros((2, 2))
    bd = np.zeros(2)
    irc_matrices_into(float(wn), float(zeta), float(ts), METHODS[method], ad, bd)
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
    if method not in METHODS:
        raise ValueError(f"irc_method must be one of {list(METHODS)}, got {method!r}")
    wn = np.broadcast_to(np.asarray(wn, dtype=float), (3,))
    zeta = np.broadcast_to(np.asarray(zeta, dtype=float), (3,))
    with np.errstate(over="ignore"):
        finite = np.isfinite(2.0 * zeta * wn * ts) & np.isfinite((wn * ts) ** 2)
    for j in range(3):
        if not finite[j]:
            raise ValueError(f"gains wn={wn[j]:g}, zeta={zeta[j]:g} (joint {j}) overflow the IRC filter "
                             f"at dt={ts:g}: 2 zeta wn dt and (wn dt)^2 must be finite")
        rho = irc_spectral_radius(wn[j], zeta[j], ts, method)
        if not rho < 1.0:
            advice = "lower wn or zeta, or shorten dt"
            if method != "zoh":
                advice += ", or use irc_method='zoh'"
            raise ValueError(
                f"IRC filter unstable for joint {j} with wn={wn[j]:g}, zeta={zeta[j]:g}, "
                f"Ts={ts:g} ({method}: spectral radius {rho:.3f} >= 1); {advice}")


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True)
def irc_prepare(gains, ts, method, pre):
    ad = np.empty((2, 2))
    bd = np.empty(2)
    for j in range(3):
        irc_matrices_into(gains[WN, j], gains[ZETA, j], ts, method, ad, bd)
        pre[6 * j] = ad[0, 0]
        pre[6 * j + 1] = ad[0, 1]
        pre[6 * j + 2] = ad[1, 0]
        pre[6 * j + 3] = ad[1, 1]
        pre[6 * j + 4] = bd[0]
        pre[6 * j + 5] = bd[1]


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def irc_law(gains, nom, qm, dqm, ref, cs, pre, ts, tau, s, e, de):
    smc_equivalent(gains[LAM], nom, qm, dqm, ref, tau, s, e, de)
    for j in range(3):
        w = gains[K, j] * sat(s[j] / gains[PHI, j])
        y = cs[2 * j]
        dy = cs[2 * j + 1]
        tau[j] += y
        o = 6 * j
        cs[2 * j] = pre[o] * y + pre[o + 1] * dy + pre[o + 4] * w
        cs[2 * j + 1] = pre[o + 2] * y + pre[o + 3] * dy + pre[o + 5] * w


def _check(gains, ts, method):
    check_irc_stable(gains.wn, gains.zeta, ts, method)


def stable_bounds(bounds: dict, user_bounds: dict, base, ts: float, method: str) -> dict:
    """Euler IRC: make every (wn, zeta) of the box stable, keeping the base gains inside.

    The Euler filter's stable region shrinks as wn and zeta grow, so a box is
    stable iff its far corner is.  User bounds that admit an unstable filter are
    refused; default bounds are shrunk: first zeta's upper bound, then wn's,
    never below the base (Table 3) values.  The exact ZOH filter needs nothing.
    """
    if method != "euler":
        return bounds
    bounds = dict(bounds)
    base_wn = float(np.max(base.per_joint("wn")))
    base_z = float(np.max(base.per_joint("zeta")))
    wn_lo, wn_hi = bounds.get("wn", (base_wn, base_wn))
    z_lo, z_hi = bounds.get("zeta", (base_z, base_z))

    def stable(wn, z):
        return bool(irc_stable_mask(wn, z, ts, "euler"))

    if stable(wn_hi, z_hi):
        return bounds
    free_wn = "wn" in bounds and "wn" not in user_bounds
    free_z = "zeta" in bounds and "zeta" not in user_bounds
    if not (free_wn or free_z):
        raise ValueError(f"bounds: the Euler IRC filter is unstable at wn={wn_hi:g}, zeta={z_hi:g} "
                         f"(dt={ts:g}); lower the upper bound of wn or zeta, or use "
                         f"irc_method='zoh'")
    if free_z:
        zs = np.geomspace(max(z_lo, base_z), z_hi, 200)
        ok = irc_stable_mask(wn_hi, zs, ts, "euler")
        if ok.any():
            bounds["zeta"] = (z_lo, float(zs[ok][-1]))
            return bounds
        z_hi = max(z_lo, base_z) if stable(base_wn, max(z_lo, base_z)) else z_hi
        if z_hi != bounds["zeta"][1]:
            bounds["zeta"] = (z_lo, z_hi)
    if free_wn:
        ws = np.geomspace(max(wn_lo, base_wn), wn_hi, 400)
        ok = irc_stable_mask(ws, z_hi, ts, "euler")
        if ok.any():
            bounds["wn"] = (wn_lo, float(ws[ok][-1]))
            return bounds
    raise ValueError(f"bounds: no stable box for the Euler IRC filter contains the base gains "
                     f"(wn={base_wn:g}, zeta={base_z:g}, dt={ts:g}); use irc_method='zoh'")


def _design_report(gains, ts, method):
    rho = max(irc_spectral_radius(gains.per_joint("wn")[j], gains.per_joint("zeta")[j], ts, method)
              for j in range(3))
    return {"irc_filter_stable": {"bound": "spectral radius < 1", "value": rho, "ok": rho < 1.0,
                                  "method": method}}


def irc_python_init(g, ts, method):
    check_irc_stable(g["wn"], g["zeta"], ts, method)
    mats = [irc_matrices(g["wn"][j], g["zeta"][j], ts, method) for j in range(3)]
    return {"xf": np.zeros((3, 2)), "ad": np.array([m[0] for m in mats]),
            "bd": np.array([m[1] for m in mats])}


def irc_python(g, tau_eq, s, ts, state):
    w = g["K"] * np.clip(s / g["phi"], -1.0, 1.0)
    y = state["xf"][:, 0].copy()  # filter output y[k] before this step's input enters
    state["xf"] = np.array([state["ad"][j] @ state["xf"][j] + state["bd"][j] * w[j] for j in range(3)])
    return tau_eq + y


_C_EXPM = """\
/* Exact zero-order-hold discretisation of y'' + 2 zeta wn y' + wn^2 y = wn^2 w: the matrix
 * exponential of the augmented system in scaled coordinates z = (y, y'/wn, w), by scaling and
 * squaring of a 13-term Taylor series (the steps of exo_gym.control.smc_irc._expm_aug). */
static void exo_irc_matrices(exo_real wn, exo_real zeta, exo_real ts, exo_real ad[4], exo_real bd[2])
{
    exo_real a[3][3], e[3][3], term[3][3], tmp[3][3];
    exo_real norm = 0.0, scale = 1.0;
    int sq = 0;
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
            a[i][j] = 0.0;
    a[0][1] = wn * ts;
    a[1][0] = -wn * ts;
    a[1][1] = -2.0 * zeta * wn * ts;
    a[1][2] = wn * ts;
    /* scale A by 2^-sq until its infinity norm is at most 1/4 */
    for (int i = 0; i < 3; ++i) {
        exo_real r = 0.0;
        for (int j = 0; j < 3; ++j)
            r += fabs(a[i][j]);
        if (r > norm)
            norm = r;
    }
    while (norm > 0.25) {
        norm *= 0.5;
        ++sq;
    }
    for (int i = 0; i < sq; ++i)
        scale *= 0.5;
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
            a[i][j] *= scale;
            e[i][j] = term[i][j] = (i == j) ? 1.0 : 0.0;
        }
    /* exp(A) = sum_n A^n / n!, n < 14 */
    for (int n = 1; n < 14; ++n) {
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j)
                tmp[i][j] = (term[i][0] * a[0][j] + term[i][1] * a[1][j] + term[i][2] * a[2][j]) / n;
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j) {
                term[i][j] = tmp[i][j];
                e[i][j] += tmp[i][j];
            }
    }
    /* squaring: exp(A) = exp(A 2^-sq)^(2^sq) */
    for (int r = 0; r < sq; ++r) {
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j)
                tmp[i][j] = e[i][0] * e[0][j] + e[i][1] * e[1][j] + e[i][2] * e[2][j];
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j)
                e[i][j] = tmp[i][j];
    }
    /* back to physical coordinates x = (y, y') */
    ad[0] = e[0][0];
    ad[1] = e[0][1] / wn;
    ad[2] = e[1][0] * wn;
    ad[3] = e[1][1];
    bd[0] = e[0][2];
    bd[1] = e[1][2] * wn;
}
"""

_C_EULER = """\
/* The paper's semi-implicit Euler discretisation, Eqs. (20)-(21):
 * y'[k+1] = y'[k] + Ts (-2 zeta wn y'[k] - wn^2 y[k] + wn^2 w[k]),  y[k+1] = y[k] + Ts y'[k+1] */
static void exo_irc_matrices(exo_real wn, exo_real zeta, exo_real ts, exo_real ad[4], exo_real bd[2])
{
    const exo_real a11 = 1.0 - 2.0 * zeta * wn * ts;
    ad[2] = -ts * wn * wn;
    ad[3] = a11;
    ad[0] = 1.0 - ts * ts * wn * wn;
    ad[1] = ts * a11;
    bd[1] = ts * wn * wn;
    bd[0] = ts * ts * wn * wn;
}
"""


def irc_c_code(method: str) -> dict:
    """The C99 pieces of this law for :mod:`exo_gym.export.c`.

    The filter matrices are computed in C from the gains (``exo_ctrl_update``) by the
    same steps as :func:`irc_matrices_into`, so gains changed on the device take effect.
    """
    if method not in METHODS:
        raise ValueError(f"irc_method must be one of {list(METHODS)}, got {method!r}")
    return {
        "doc": ["w = K sat(s / phi),   y'' + 2 zeta wn y' + wn^2 y = wn^2 w,   tau = tau_eq + y",
                "(Hamza et al. 2026, Eqs. (17)-(21)); the filter discretised "
                + ("exactly for a zero-order-held w" if method == "zoh" else "by the paper's Euler step")],
        "gains": {"lam": "Lambda: slope of the sliding surface s = de + Lambda e (1/s)",
                  "K": "switching gain (Nm)", "phi": "boundary-layer width (rad/s)",
                  "wn": "natural frequency of the IRC filter (rad/s)",
                  "zeta": "damping ratio of the IRC filter"},
        "state": "exo_real y[3], dy[3];   /* filter state x = (y, y') per joint, zero at reset */",
        "derived": "exo_real ad[3][4], bd[3][2];   /* discrete filter x[k+1] = Ad x[k] + Bd w[k] */",
        "helpers": _C_EXPM if method == "zoh" else _C_EULER,
        "prepare": """\
    for (int j = 0; j < 3; ++j)
        exo_irc_matrices(c->gains.wn[j], c->gains.zeta[j], c->ts, c->derived.ad[j], c->derived.bd[j]);
""",
        "reset": """\
    for (int j = 0; j < 3; ++j)
        c->state.y[j] = c->state.dy[j] = 0.0;
""",
        "law": """\
    exo_real s[3];   /* sliding variable s = de + Lambda e */
    /* tau = tau_eq: the equivalent term with the nominal model */
    exo_smc_equivalent(&c->model, c->gains.lam, q, dq, rd, tau, s);
    for (int j = 0; j < 3; ++j) {
        const exo_real *ad = c->derived.ad[j], *bd = c->derived.bd[j];
        const exo_real y = c->state.y[j], dy = c->state.dy[j];
        /* w = K sat(s / phi): the switching term, the filter's input */
        const exo_real w = c->gains.K[j] * exo_sat(s[j] / c->gains.phi[j]);
        /* tau = tau_eq + y[k]: the filter's output before this step's input enters */
        tau[j] += y;
        /* x[k+1] = Ad x[k] + Bd w[k] */
        c->state.y[j] = ad[0] * y + ad[1] * dy + bd[0] * w;
        c->state.dy[j] = ad[2] * y + ad[3] * dy + bd[1] * w;
    }
""",
    }


SPEC = ControllerSpec(
    name="smc_irc", label="SMC + IRC", colour="tab:green", gains=IRCGains,
    bounds={"lam": (10.0, 300.0), "K": (0.5, 50.0), "phi": (0.002, 0.2), "wn": (10.0, 600.0),
            "zeta": (0.3, 10.0)},
    law=irc_law, prepare=irc_prepare, state_width=6, default_free=("wn", "zeta"),
    check=_check, adjust_bounds=stable_bounds, python_law=irc_python, python_init=irc_python_init,
    design_report=_design_report, c_code=irc_c_code,
    description="SMC whose switching term passes the paper's second-order filter",
    reference="Hamza et al., Appl. Sci. 2026, 16(1), 410, Eqs. (17)-(21)")
