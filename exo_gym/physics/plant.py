"""The plant between the command and the links: actuator, transmission, wearer, rigid body.

State ``x`` (15,): q (3), dq (3), the actuator's torque tau_act (3), and for a
flexible transmission the motor angle theta_m (3) and its rate (3).

* **Actuator lag** (bandwidth ``wa > 0``): ``d tau_act / dt = wa (tau_in - tau_act)``;
  an ideal actuator (``wa = 0`` on every joint) passes ``tau_in`` straight on.
* **Rigid transmission**: the link receives the actuator torque through a dead
  band (``width`` Nm).
* **Flexible transmission** (series elastic): motor inertia Jm driven by the
  actuator torque, a spring kt and damper bt to the link, and a dead zone
  (backlash, rad) on the deflection ``theta_m - q``.
* **Wearer**: a passive visco-elastic joint torque ``-k (q - rest) - b dq`` plus
  the exogenous torque ``dext`` (muscle activity, spasms), and with the joint-limits
  channel on, a stiff, damped end stop beyond each joint's range of motion (:func:`end_stop`).
* **Rigid body**: ``M(q) ddq + C(q, dq) dq + G(q) + F(dq) = u`` (:func:`accel`).

One right-hand side per transmission kind, both on 15-tuples so the state stays
in registers, and one RK4 per transmission kind (:func:`rk4_rigid`, :func:`rk4_flexible`) with
the input held over the step.  Every function here is compiled once by numba and inlined by LLVM
(``forceinline``: numba's own inliner re-types a callee at every call site, and four calls of the
right-hand side per RK4 step made the kernel take minutes to compile), and each declares the
kernel's floating-point flags, since an undeclared callee takes the flags of whichever caller
happens to compile it first (numba#7168) and results would then depend on compile order.
``par`` packs the channel constants (:func:`plant_params`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from exo_gym._jit import FASTMATH
from exo_gym.fields import (
    C_ACT_BW,
    C_BACKLASH,
    C_BT,
    C_HRI_B,
    C_HRI_K,
    C_HRI_REST,
    C_JM,
    C_KT,
    C_ROM,
    C_ROM_B,
    C_ROM_K,
    S_ROM_HI,
    S_ROM_LO,
)
from exo_gym.physics.model import accel

__all__ = ["deadzone", "rhs_rigid", "rhs_flexible", "rk4_rigid", "rk4_flexible", "rk4_rigid_vec",
           "plant_params", "end_stop", "NPLANT"]

# par layout: wearer stiffness, damping, rest angle; actuator bandwidth; dead zone; kt, bt, Jm;
# the wearer's end stops: on (1) or off, lower and upper joint limits, stiffness, damping
P_HRI_K, P_HRI_B, P_HRI_REST, P_ACT_BW, P_DEAD, P_KT, P_BT, P_JM = 0, 3, 6, 9, 12, 15, 18, 21
P_ROM, P_ROM_LO, P_ROM_HI, P_ROM_K, P_ROM_B = 24, 25, 28, 31, 34
NPLANT = 37


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def deadzone(v, width):
    if v > width:
        return v - width
    if v < -width:
        return v + width
    return 0.0


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def plant_params(cfg, state):
    """The channel constants of ``par`` (layout ``P_*`` above) read from the kernel's ``cfg`` and
    an episode's ``state`` (:data:`exo_gym.fields.CFG_FIELDS`, :data:`~exo_gym.fields.STATE_FIELDS`)."""
    return (cfg[C_HRI_K], cfg[C_HRI_K + 1], cfg[C_HRI_K + 2],
            cfg[C_HRI_B], cfg[C_HRI_B + 1], cfg[C_HRI_B + 2],
            cfg[C_HRI_REST], cfg[C_HRI_REST + 1], cfg[C_HRI_REST + 2],
            cfg[C_ACT_BW], cfg[C_ACT_BW + 1], cfg[C_ACT_BW + 2],
            cfg[C_BACKLASH], cfg[C_BACKLASH + 1], cfg[C_BACKLASH + 2],
            cfg[C_KT], cfg[C_KT + 1], cfg[C_KT + 2],
            cfg[C_BT], cfg[C_BT + 1], cfg[C_BT + 2],
            cfg[C_JM], cfg[C_JM + 1], cfg[C_JM + 2],
            cfg[C_ROM],
            state[S_ROM_LO], state[S_ROM_LO + 1], state[S_ROM_LO + 2],
            state[S_ROM_HI], state[S_ROM_HI + 1], state[S_ROM_HI + 2],
            cfg[C_ROM_K], cfg[C_ROM_K + 1], cfg[C_ROM_K + 2],
            cfg[C_ROM_B], cfg[C_ROM_B + 1], cfg[C_ROM_B + 2])


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def end_stop(q, dq, lo, hi, k, b):
    """The wearer's end-stop torque on a joint at ``q``, ``dq``: a spring ``k`` and a damper ``b``
    beyond the limits ``lo < hi``, that pushes the joint back and never pulls it in (the damper
    alone would hold a joint that leaves the stop: a contact, not a glue)."""
    if q > hi:
        t = -k * (q - hi) - b * dq
        return t if t < 0.0 else 0.0
    if q < lo:
        t = k * (lo - q) - b * dq
        return t if t > 0.0 else 0.0
    return 0.0


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def _actuator(par, x, tin, lag):
    """Torque out of the actuator and the lag's derivatives."""
    if lag:
        ta0, ta1, ta2 = x[6], x[7], x[8]
        d6 = par[P_ACT_BW] * (tin[0] - ta0)
        d7 = par[P_ACT_BW + 1] * (tin[1] - ta1)
        d8 = par[P_ACT_BW + 2] * (tin[2] - ta2)
    else:
        ta0, ta1, ta2 = tin[0], tin[1], tin[2]
        d6 = d7 = d8 = 0.0
    return ta0, ta1, ta2, d6, d7, d8


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def _links(p, par, x, t0, t1, t2, dext, vec=False):
    """Link accelerations under the transmitted torque, the wearer's torque and dext."""
    u0 = t0 + dext[0] - par[P_HRI_K] * (x[0] - par[P_HRI_REST]) - par[P_HRI_B] * x[3]
    u1 = t1 + dext[1] - par[P_HRI_K + 1] * (x[1] - par[P_HRI_REST + 1]) - par[P_HRI_B + 1] * x[4]
    u2 = t2 + dext[2] - par[P_HRI_K + 2] * (x[2] - par[P_HRI_REST + 2]) - par[P_HRI_B + 2] * x[5]
    if par[P_ROM] > 0.0:
        u0 += end_stop(x[0], x[3], par[P_ROM_LO], par[P_ROM_HI], par[P_ROM_K], par[P_ROM_B])
        u1 += end_stop(x[1], x[4], par[P_ROM_LO + 1], par[P_ROM_HI + 1], par[P_ROM_K + 1], par[P_ROM_B + 1])
        u2 += end_stop(x[2], x[5], par[P_ROM_LO + 2], par[P_ROM_HI + 2], par[P_ROM_K + 2], par[P_ROM_B + 2])
    return accel(p, x[0], x[1], x[2], x[3], x[4], x[5], u0, u1, u2, vec)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def rhs_rigid(p, par, x, tin, dext, lag, dead, vec=False):
    """Rigid transmission: the actuator torque, through a dead band if ``dead``, drives the link
    (``vec``: the model's vectorisable trigonometry, see :func:`exo_gym.physics.model.dyn_terms`)."""
    ta0, ta1, ta2, d6, d7, d8 = _actuator(par, x, tin, lag)
    if dead:
        ta0 = deadzone(ta0, par[P_DEAD])
        ta1 = deadzone(ta1, par[P_DEAD + 1])
        ta2 = deadzone(ta2, par[P_DEAD + 2])
    a0, a1, a2 = _links(p, par, x, ta0, ta1, ta2, dext, vec)
    return (x[3], x[4], x[5], a0, a1, a2, d6, d7, d8, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def _springs(par, x, dead):
    """The transmission torques of the three joints (one function: a joint index passed as a
    constant would compile a copy per joint)."""
    d0 = x[9] - x[0]
    d1 = x[10] - x[1]
    d2 = x[11] - x[2]
    if dead:
        d0 = deadzone(d0, par[P_DEAD])
        d1 = deadzone(d1, par[P_DEAD + 1])
        d2 = deadzone(d2, par[P_DEAD + 2])
    return (par[P_KT] * d0 + par[P_BT] * (x[12] - x[3]),
            par[P_KT + 1] * d1 + par[P_BT + 1] * (x[13] - x[4]),
            par[P_KT + 2] * d2 + par[P_BT + 2] * (x[14] - x[5]))


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def rhs_flexible(p, par, x, tin, dext, lag, dead):
    """Series-elastic transmission: the actuator drives the motor inertia, the spring the link."""
    ta0, ta1, ta2, d6, d7, d8 = _actuator(par, x, tin, lag)
    tl0, tl1, tl2 = _springs(par, x, dead)
    a0, a1, a2 = _links(p, par, x, tl0, tl1, tl2, dext, False)
    return (x[3], x[4], x[5], a0, a1, a2, d6, d7, d8, x[12], x[13], x[14],
            (ta0 - tl0) / par[P_JM], (ta1 - tl1) / par[P_JM + 1], (ta2 - tl2) / par[P_JM + 2])


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def _axpy(x, h, d):
    return (x[0] + h * d[0], x[1] + h * d[1], x[2] + h * d[2], x[3] + h * d[3],
            x[4] + h * d[4], x[5] + h * d[5], x[6] + h * d[6], x[7] + h * d[7],
            x[8] + h * d[8], x[9] + h * d[9], x[10] + h * d[10], x[11] + h * d[11],
            x[12] + h * d[12], x[13] + h * d[13], x[14] + h * d[14])


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def _rk4_sum(x, w, d1, d2, d3, d4):
    return (x[0] + w * (d1[0] + 2.0 * (d2[0] + d3[0]) + d4[0]),
            x[1] + w * (d1[1] + 2.0 * (d2[1] + d3[1]) + d4[1]),
            x[2] + w * (d1[2] + 2.0 * (d2[2] + d3[2]) + d4[2]),
            x[3] + w * (d1[3] + 2.0 * (d2[3] + d3[3]) + d4[3]),
            x[4] + w * (d1[4] + 2.0 * (d2[4] + d3[4]) + d4[4]),
            x[5] + w * (d1[5] + 2.0 * (d2[5] + d3[5]) + d4[5]),
            x[6] + w * (d1[6] + 2.0 * (d2[6] + d3[6]) + d4[6]),
            x[7] + w * (d1[7] + 2.0 * (d2[7] + d3[7]) + d4[7]),
            x[8] + w * (d1[8] + 2.0 * (d2[8] + d3[8]) + d4[8]),
            x[9] + w * (d1[9] + 2.0 * (d2[9] + d3[9]) + d4[9]),
            x[10] + w * (d1[10] + 2.0 * (d2[10] + d3[10]) + d4[10]),
            x[11] + w * (d1[11] + 2.0 * (d2[11] + d3[11]) + d4[11]),
            x[12] + w * (d1[12] + 2.0 * (d2[12] + d3[12]) + d4[12]),
            x[13] + w * (d1[13] + 2.0 * (d2[13] + d3[13]) + d4[13]),
            x[14] + w * (d1[14] + 2.0 * (d2[14] + d3[14]) + d4[14]))


# Two RK4s that differ only in the right-hand side they name: passing the right-hand side as an
# argument makes numba compile it as a first-class function, which it cannot cache to disk.
@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def rk4_rigid(p, par, x, tin, dext, lag, dead, h, nsub):
    """``nsub`` classical RK4 steps of ``h`` of :func:`rhs_rigid` with the input ``tin``, ``dext`` held."""
    for _ in range(nsub):
        d1 = rhs_rigid(p, par, x, tin, dext, lag, dead, False)
        d2 = rhs_rigid(p, par, _axpy(x, 0.5 * h, d1), tin, dext, lag, dead, False)
        d3 = rhs_rigid(p, par, _axpy(x, 0.5 * h, d2), tin, dext, lag, dead, False)
        d4 = rhs_rigid(p, par, _axpy(x, h, d3), tin, dext, lag, dead, False)
        x = _rk4_sum(x, h / 6.0, d1, d2, d3, d4)
    return x


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def rk4_flexible(p, par, x, tin, dext, lag, dead, h, nsub):
    """``nsub`` classical RK4 steps of ``h`` of :func:`rhs_flexible` with the input ``tin``, ``dext`` held."""
    for _ in range(nsub):
        d1 = rhs_flexible(p, par, x, tin, dext, lag, dead)
        d2 = rhs_flexible(p, par, _axpy(x, 0.5 * h, d1), tin, dext, lag, dead)
        d3 = rhs_flexible(p, par, _axpy(x, 0.5 * h, d2), tin, dext, lag, dead)
        d4 = rhs_flexible(p, par, _axpy(x, h, d3), tin, dext, lag, dead)
        x = _rk4_sum(x, h / 6.0, d1, d2, d3, d4)
    return x


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def rk4_rigid_vec(p, par, x, tin, dext, lag, dead, h, nsub):
    """:func:`rk4` of :func:`rhs_rigid` with the vectorisable trigonometry, for the SIMD batch kernel.

    The right-hand side is named here rather than passed in: numba inlines a function it
    reaches as a global, and only a fully inlined loop body vectorises across episodes.
    """
    for _ in range(nsub):
        d1 = rhs_rigid(p, par, x, tin, dext, lag, dead, True)
        d2 = rhs_rigid(p, par, _axpy(x, 0.5 * h, d1), tin, dext, lag, dead, True)
        d3 = rhs_rigid(p, par, _axpy(x, 0.5 * h, d2), tin, dext, lag, dead, True)
        d4 = rhs_rigid(p, par, _axpy(x, h, d3), tin, dext, lag, dead, True)
        x = _rk4_sum(x, h / 6.0, d1, d2, d3, d4)
    return x


def transmission_params(resonance_hz, motor_inertia,
                        damping: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(kt, bt, Jm) per joint of a flexible transmission: the spring that puts the locked-link
    resonance ``sqrt(kt / Jm)`` at ``resonance_hz`` and the damper of damping ratio ``damping``."""
    jm = np.broadcast_to(np.asarray(motor_inertia, dtype=float), (3,)).copy()
    kt = jm * (2 * math.pi * np.broadcast_to(np.asarray(resonance_hz, dtype=float), (3,))) ** 2
    bt = 2 * damping * np.sqrt(kt * jm)
    return kt, bt, jm
