"""Integral resonant control (IRC) of the flexible transmission under an outer SMC on the link.

Integral resonant control as in the literature (Aphale, Fleming and Moheimani, "Integral resonant
control of collocated smart structures", Smart Mater. Struct. 16 (2007) 439-446), not the paper's
second-order filter (``smc_irc``).  It is an inner loop on each joint's series-elastic
transmission (motor inertia Jm, spring kt, damper bt; the ``stress`` scenario simulates it):

* **Collocated pair**: the actuator torque ``tau_a`` and the spring torque
  ``tau_s = kt (theta_m - q) + bt (dtheta_m - dq)``, measured from the motor encoder
  (``theta_m``, ``dtheta_m``, noise-free here) and the link's measured q, dq.  On the nominal
  transmission with the link locked, ``G(s) = tau_s / tau_a = (bt s + kt) / (Jm s^2 + bt s + kt)``:
  one resonance at ``w = sqrt(kt / Jm)`` (the scenario's locked-link resonance), ``G(0) = 1``.
* **Feed-through** ``D = -d G(0)`` with ``d > 1``: ``G(s) + D = D (s^2 + wz^2) / (s^2 + w^2)``
  (undamped) has a zero pair at ``wz = w sqrt(1 - 1/d)`` below the resonance, poles and zeros
  interlace, and integral feedback on ``G + D`` damps the mode with the phase of a collocated
  pair (Aphale et al. 2007, Sec. 3).  ``d <= 1`` puts a zero in the right half plane: every
  integral gain then destabilises the loop, and such a design is refused.
* **Integral feedback**: ``v' = Gamma (tau_s + D v - tau*)`` and ``tau_a = tau* + v``, where
  ``tau*`` is the outer SMC's command (the torque the link should receive).  At steady state
  ``tau_s = tau*`` (the reference enters so that the inner loop is unit-gain at DC).  The loop
  ``1 + Gamma d (s^2 + wz^2) / (s (s^2 + w^2)) = 0`` is the integral-force-feedback root locus;
  its damping is largest, ``(w - wz) / (2 wz)``, at ``Gamma d = w sqrt(w / wz)`` (Preumont,
  *Vibration Control of Active Structures*, 3rd ed., Springer 2011, Sec. 7.3.2), which sets
  ``Gamma* = w sqrt(w / wz) / d``.
* **Design rule** from the transmission's own parameters: ``D = -d``, ``Gamma = gamma Gamma*``,
  with the gains ``d`` (``dfeed``, default 2: zeros at ``w / sqrt 2``, damping ratio 0.21 on the
  continuous locus) and ``gamma`` (default 1: the maximum-damping gain).  The law reads kt, bt and
  Jm of the simulated transmission (``ref`` rows 5-7) at every step, so one gain set fits any
  transmission; the design check uses the nominal transmission :data:`DESIGN_TRANSMISSION`.
* **Discretisation**: ``v' = -Gamma d v + Gamma (tau_s - tau*)`` exactly for a held input
  (``irc_method="zoh"``, the default), ``v[k] = a v[k-1] + (1 - a) (tau_s[k] - tau*[k]) / d``,
  ``a = exp(-Gamma d Ts)``, or by forward Euler (``"euler"``: ``a = 1 - Gamma d Ts``, the usual
  digital integrator, unstable for a large gamma: refused), updated with this step's measurement
  before the torque is sent (no extra sample of delay).

With a rigid transmission (``ref`` row kt = 0) the inner loop is off: the law is the outer SMC
``tau* = tau_eq + K sat(s / phi)``, bit for bit (``tests/control/test_irc.py``).

Controller state: ``cs[j]`` holds ``v`` of joint j.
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
from exo_gym.fields import R_BT, R_DTHETA_M, R_JM, R_KT, R_THETA_M
from exo_gym.physics.plant import transmission_params

__all__ = ["IRCInnerGains", "DESIGN_TRANSMISSION", "transmission", "irc_parameters",
           "inner_loop_matrix", "inner_loop_design", "check_irc_design", "SPEC"]

LAM, K, PHI, DFEED, GAMMA = 0, 1, 2, 3, 4   # gain rows

#: The nominal transmission of the design check: the ``stress`` preset's (locked-link resonance
#: 23 Hz, motor inertia 0.02/0.02/0.01 kg m^2, damping ratio 0.05; exo_gym.sim.scenario.PRESETS,
#: which tests/control/test_irc.py holds these to: a controller sits below the scenarios).
DESIGN_TRANSMISSION = {"resonance_hz": (23.0, 23.0, 23.0),
                       "motor_inertia": (0.02, 0.02, 0.01),
                       "damping": 0.05}


@dataclass(frozen=True)
class IRCInnerGains(Gains):
    """Outer SMC (Table 3 lam, K, phi) and the IRC inner loop's design ratios d and gamma."""

    lam: float | tuple = (60.0, 65.0, 50.0)
    K: float | tuple = (5.0, 6.5, 5.0)
    phi: float | tuple = 0.02
    dfeed: float | tuple = 2.0
    gamma: float | tuple = 1.0
    controller = "irc"


transmission = transmission_params
"""(kt, bt, Jm) per joint, as built by (:func:`exo_gym.physics.plant.transmission_params`)."""


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def _gain(d, gamma, kt, jm):
    """Gamma d of the design rule (the integrator's pole, 1/s); requires d > 1."""
    w = math.sqrt(kt / jm)
    wz = w * math.sqrt(1.0 - 1.0 / d)
    return gamma * w * math.sqrt(w / wz)


def irc_parameters(d: float, gamma: float, kt: float, jm: float) -> dict:
    """D, Gamma and the frequencies of the design rule for one joint."""
    if not d > 1.0:
        raise ValueError(f"dfeed={d:g}: the feed-through D = -dfeed G(0) must lie below -G(0) "
                         f"(dfeed > 1), else G + D has a right-half-plane zero and integral "
                         f"feedback destabilises the transmission")
    w = math.sqrt(kt / jm)
    wz = w * math.sqrt(1.0 - 1.0 / d)
    gamma_opt = w * math.sqrt(w / wz) / d
    return {"D": -d, "Gamma": gamma * gamma_opt, "Gamma_opt": gamma_opt, "w": w, "wz": wz,
            "damping_locus_max": (w - wz) / (2.0 * wz)}


def integrator_pole(gd_ts: float, method: str = "zoh") -> float:
    """``a`` of ``v[k] = a v[k-1] + (1 - a) e[k] / d`` for ``Gamma d Ts = gd_ts``."""
    if method not in METHODS:
        raise ValueError(f"irc_method must be one of {list(METHODS)}, got {method!r}")
    return math.exp(-gd_ts) if method == "zoh" else 1.0 - gd_ts


def inner_loop_matrix(d: float, gamma: float, kt: float, bt: float, jm: float, ts: float,
                      delay: bool = False, method: str = "zoh") -> np.ndarray:
    """Discrete closed-loop matrix of the inner loop on the locked-link transmission.

    State ``(theta_m - q, dtheta_m - dq, v[k-1])``; the plant is sampled exactly for the
    held torque, the law is the kernel's.  ``delay``: the torque is applied one sample late
    (the ``realistic``/``stress`` computation delay); ``method``: the integrator's
    discretisation (``"zoh"`` exact, ``"euler"`` forward Euler).
    """
    from scipy.linalg import expm

    p = irc_parameters(d, gamma, kt, jm)
    a_c = np.array([[0.0, 1.0, 0.0], [-kt / jm, -bt / jm, 1.0 / jm], [0.0, 0.0, 0.0]])
    e = expm(a_c * ts)
    ad, bd = e[:2, :2], e[:2, 2]
    c = np.array([kt, bt])
    a = integrator_pole(p["Gamma"] * d * ts, method)
    b = (1.0 - a) / d
    m = np.zeros((3, 3))
    if delay:       # x+ = Ad x + Bd v[k-1]
        m[:2, :2] = ad
        m[:2, 2] = bd
    else:           # x+ = Ad x + Bd v[k],  v[k] = a v[k-1] + b C x
        m[:2, :2] = ad + b * np.outer(bd, c)
        m[:2, 2] = a * bd
    m[2, :2] = b * c
    m[2, 2] = a
    return m


def inner_loop_design(gains, ts: float, transmission_params=None, delay: bool = False,
                      method: str = "zoh") -> list[dict]:
    """Per joint: the design rule's values and the discrete closed loop's spectral radius and
    the damping ratio of its least-damped mode, on ``transmission_params`` ((kt, bt, Jm), default
    :data:`DESIGN_TRANSMISSION`)."""
    kt, bt, jm = transmission_params or transmission(**DESIGN_TRANSMISSION)
    d, gm = gains.per_joint("dfeed"), gains.per_joint("gamma")
    out = []
    for j in range(3):
        p = irc_parameters(float(d[j]), float(gm[j]), float(kt[j]), float(jm[j]))
        if not math.isfinite(p["Gamma"] * d[j] * ts):
            raise ValueError(f"IRC inner loop: gamma={gm[j]:g} (joint {j}) overflows at dt={ts:g}")
        eig = np.linalg.eigvals(inner_loop_matrix(float(d[j]), float(gm[j]), float(kt[j]), float(bt[j]),
                                                  float(jm[j]), ts, delay, method))
        rho = float(np.max(np.abs(eig)))
        with np.errstate(divide="ignore", invalid="ignore"):
            sc = np.log(eig.astype(complex)) / ts     # continuous-time equivalents of the poles
            zeta = -sc.real / np.abs(sc)
        osc = np.abs(sc.imag) > 1e-9
        p.update(spectral_radius=rho, damping=float(np.min(zeta[osc])) if osc.any() else 1.0)
        out.append(p)
    return out


def check_irc_design(gains, ts: float, transmission_params=None, method: str = "zoh") -> None:
    """Raise ``ValueError`` (naming the gains and the reason) if the inner loop is unstable on the
    nominal transmission at control period ``ts``."""
    for j, p in enumerate(inner_loop_design(gains, ts, transmission_params, method=method)):
        if not p["spectral_radius"] < 1.0:
            raise ValueError(
                f"IRC inner loop unstable for joint {j} with dfeed={-p['D']:g}, "
                f"gamma={p['Gamma'] / p['Gamma_opt']:g} at Ts={ts:g} on the nominal transmission "
                f"({p['w'] / (2 * math.pi):.3g} Hz): spectral radius {p['spectral_radius']:.3f} >= 1 "
                f"(integrator pole Gamma d = {p['Gamma'] * -p['D']:.4g} 1/s is too fast for the "
                f"sampling, {method}); lower gamma or shorten dt"
                + (", or use irc_method='zoh'" if method != "zoh" else ""))


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def irc_inner_prepare(gains, ts, method, pre):
    pre[0] = float(method)      # the integrator's discretisation (0 exact, 1 forward Euler)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def irc_inner_law(gains, nom, qm, dqm, ref, cs, pre, ts, tau, s, e, de):
    smc_equivalent(gains[LAM], nom, qm, dqm, ref, tau, s, e, de)
    for j in range(3):
        tau[j] += gains[K, j] * sat(s[j] / gains[PHI, j])     # tau*: the outer SMC
        kt = ref[R_KT, j]
        if kt > 0.0:
            d = gains[DFEED, j]
            gd_ts = _gain(d, gains[GAMMA, j], kt, ref[R_JM, j]) * ts
            a = math.exp(-gd_ts) if pre[0] == 0.0 else 1.0 - gd_ts
            tau_s = kt * (ref[R_THETA_M, j] - qm[j]) + ref[R_BT, j] * (ref[R_DTHETA_M, j] - dqm[j])
            v = a * cs[j] + (1.0 - a) * (tau_s - tau[j]) / d
            cs[j] = v
            tau[j] += v


def _check(gains, ts, method):
    check_irc_design(gains, ts, method=method)


def stable_bounds(bounds: dict, user_bounds: dict, base, ts: float, method: str) -> dict:
    """Euler integrator: shrink gamma's default upper bound until the box's far corners are stable
    (a user bound that is not is refused); the exact discretisation needs nothing."""
    if method != "euler" or "gamma" not in bounds:
        return bounds
    d_lo, d_hi = bounds.get("dfeed", (float(np.min(base.per_joint("dfeed"))),
                                      float(np.max(base.per_joint("dfeed")))))
    g_lo, g_hi = bounds["gamma"]

    def stable(g_top) -> bool:
        try:
            for d in (d_lo, d_hi):
                check_irc_design(IRCInnerGains(dfeed=d, gamma=g_top), ts, method="euler")
        except ValueError:
            return False
        return True

    if stable(g_hi):
        return bounds
    if "gamma" in user_bounds:
        raise ValueError(f"bounds[gamma]: the Euler IRC inner loop is unstable at gamma={g_hi:g} "
                         f"(dt={ts:g}); lower it or use irc_method='zoh'")
    base_g = float(np.max(base.per_joint("gamma")))
    for g_top in np.geomspace(g_hi, max(g_lo, base_g), 60)[1:]:
        if stable(g_top):
            return {**bounds, "gamma": (g_lo, float(g_top))}
    raise ValueError(f"bounds: no stable box for the Euler IRC inner loop contains gamma={base_g:g} "
                     f"(dt={ts:g}); use irc_method='zoh'")


def _design_report(gains, ts, method):
    loops = inner_loop_design(gains, ts, method=method)
    rho = max(p["spectral_radius"] for p in loops)
    return {"irc_inner_loop_stable": {"bound": "spectral radius < 1 (nominal transmission)",
                                      "value": rho, "ok": rho < 1.0},
            "irc_inner_loop_damping": {"bound": "information", "value": min(p["damping"] for p in loops),
                                       "ok": True}}


def irc_python(g, tau_eq, s, ts, state):
    """The plain-Python loop has a rigid transmission: the inner loop is off, the outer SMC acts."""
    return tau_eq + g["K"] * np.clip(s / g["phi"], -1.0, 1.0)


def irc_inner_c_code(method: str) -> dict:
    """The C99 pieces of this law for :mod:`exo_gym.export.c`: v is its state; the transmission
    (kt, bt, Jm) and the motor encoder (theta_m, dtheta_m) are inputs the device writes into
    ``c->in`` (the kernel's ``ref`` rows 3-7), zero after ``exo_ctrl_init``: a rigid transmission,
    the inner loop off."""
    if method not in METHODS:
        raise ValueError(f"irc_method must be one of {list(METHODS)}, got {method!r}")
    pole = "exp(-gd_ts)" if method == "zoh" else "1.0 - gd_ts"
    return {
        "doc": ["tau* = tau_eq + K sat(s / phi) (outer SMC); with a flexible transmission (kt > 0)",
                "tau_s = kt (theta_m - q) + bt (dtheta_m - dq),",
                "v[k] = a v[k-1] + (1 - a) (tau_s - tau*) / d,",
                "tau = tau* + v, a = " + ("exp(-Gamma d Ts)" if method == "zoh" else "1 - Gamma d Ts")
                + ", Gamma d = gamma w sqrt(w / wz), w = sqrt(kt / Jm), wz = w sqrt(1 - 1/d)",
                "(integral resonant control: Aphale, Fleming and Moheimani 2007; Preumont 2011, Sec. 7.3.2)"],
        "gains": {"lam": "Lambda: slope of the sliding surface s = de + Lambda e (1/s)",
                  "K": "switching gain (Nm)", "phi": "boundary-layer width (rad/s)",
                  "dfeed": "feed-through ratio d of D = -d G(0) (> 1)",
                  "gamma": "integral gain over the maximum-damping gain"},
        "state": "exo_real v[3];   /* IRC integrator v (Nm) per joint, zero at reset */",
        "inputs": ["/* transmission: stiffness kt (Nm/rad), damping bt (Nm s/rad), motor inertia jm",
                   " * (kg m^2); kt = 0 is a rigid one, the inner loop off */",
                   "exo_real kt[3], bt[3], jm[3];",
                   "/* motor encoder: angle theta_m (rad), rate dtheta_m (rad/s), before every step */",
                   "exo_real theta_m[3], dtheta_m[3];"],
        "init": """\
    for (int j = 0; j < 3; ++j)
        c->in.kt[j] = c->in.bt[j] = c->in.jm[j] = c->in.theta_m[j] = c->in.dtheta_m[j] = 0.0;
""",
        "helpers": """\
/* Gamma d of the design rule (1/s): gamma w sqrt(w / wz), w = sqrt(kt / Jm), wz = w sqrt(1 - 1/d) */
static inline exo_real exo_irc_gain(exo_real d, exo_real gamma, exo_real kt, exo_real jm)
{
    const exo_real w = sqrt(kt / jm);
    const exo_real wz = w * sqrt(1.0 - 1.0 / d);
    return gamma * w * sqrt(w / wz);
}
""",
        "reset": """\
    for (int j = 0; j < 3; ++j)
        c->state.v[j] = 0.0;
""",
        "law": f"""\
    exo_real s[3];   /* sliding variable s = de + Lambda e */
    /* tau = tau_eq: the equivalent term with the nominal model */
    exo_smc_equivalent(&c->model, c->gains.lam, q, dq, rd, tau, s);
    for (int j = 0; j < 3; ++j) {{
        /* tau* = tau_eq + K sat(s / phi): the outer SMC */
        tau[j] += c->gains.K[j] * exo_sat(s[j] / c->gains.phi[j]);
        const exo_real kt = c->in.kt[j];
        if (kt > 0.0) {{
            const exo_real d = c->gains.dfeed[j];
            const exo_real gd_ts = exo_irc_gain(d, c->gains.gamma[j], kt, c->in.jm[j]) * c->ts;
            const exo_real a = {pole};
            /* the spring torque, collocated with the actuator */
            const exo_real tau_s = kt * (c->in.theta_m[j] - q[j]) + c->in.bt[j] * (c->in.dtheta_m[j] - dq[j]);
            /* v[k] = a v[k-1] + (1 - a) (tau_s - tau*) / d, then tau = tau* + v[k] */
            const exo_real v = a * c->state.v[j] + (1.0 - a) * (tau_s - tau[j]) / d;
            c->state.v[j] = v;
            tau[j] += v;
        }}
    }}
""",
    }


SPEC = ControllerSpec(
    name="irc", label="SMC + IRC inner loop", colour="tab:brown", gains=IRCInnerGains,
    bounds={"lam": (10.0, 300.0), "K": (0.5, 50.0), "phi": (0.002, 0.2), "dfeed": (1.1, 20.0),
            "gamma": (0.05, 3.0)},
    law=irc_inner_law, prepare=irc_inner_prepare, state_width=3, check=_check,
    adjust_bounds=stable_bounds, python_law=irc_python,
    design_report=_design_report, c_code=irc_inner_c_code,
    description="outer SMC with integral resonant control of each flexible transmission",
    reference="Aphale, Fleming and Moheimani, Smart Mater. Struct. 16 (2007) 439; Preumont (2011) "
              "Sec. 7.3.2 for the gain")
