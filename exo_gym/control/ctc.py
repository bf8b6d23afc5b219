"""Computed-torque PD control: the no-switching baseline.

    e = q_d - q,   de = dq_d - dq
    tau = M^(q) (ddq_d + Kd de + Kp e) + C^(q, dq) dq + G^(q) + F^(dq)

with the controller's nominal model (as in every law here).  On the nominal model the error
obeys ``dde + Kd de + Kp e = 0``.  The outer PD equals ``M^ Kd s`` with ``s = de + (Kp / Kd) e``:
that ``s`` is what the law reports as its sliding variable, so that the peak-to-peak ``s``
metric compares it with the SMC family's.

Defaults: critically damped error dynamics, ``Kp = w^2``, ``Kd = 2 w`` (Spong, Hutchinson and
Vidyasagar, *Robot Modeling and Control*, Wiley 2006, Sec. 8.3 "computed torque"), with
``w = lam / 2`` per joint from Table 3's lam = 60/65/50 (Hamza et al. 2026): Kd = 60/65/50 1/s and
Kp = 900/1056.25/625 1/s^2, a double error pole at -30/-32.5/-25 rad/s.

Stateless: nothing to prepare, no controller state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from exo_gym._jit import FASTMATH
from exo_gym.control.gains import Gains
from exo_gym.control.registry import ControllerSpec
from exo_gym.physics.model import dyn_terms, friction_terms

__all__ = ["CTCGains", "SPEC"]

KP, KD = 0, 1   # gain rows


@dataclass(frozen=True)
class CTCGains(Gains):
    """Computed-torque PD (critically damped at lam / 2 of Table 3)."""

    kp: float | tuple = (900.0, 1056.25, 625.0)
    kd: float | tuple = (60.0, 65.0, 50.0)
    controller = "ctc"


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True)
def ctc_law(gains, nom, qm, dqm, ref, cs, pre, ts, tau, s, e, de):
    a = np.empty(3)
    for j in range(3):
        e[j] = ref[0, j] - qm[j]
        de[j] = ref[1, j] - dqm[j]
        a[j] = ref[2, j] + gains[KD, j] * de[j] + gains[KP, j] * e[j]
        s[j] = de[j] + (gains[KP, j] / gains[KD, j]) * e[j]
    m00, m01, m02, m11, m12, m22, h0, h1, h2, g0, g1, g2 = dyn_terms(
        nom, qm[0], qm[1], qm[2], dqm[0], dqm[1], dqm[2])
    f0, f1, f2 = friction_terms(nom, dqm[0], dqm[1], dqm[2])
    tau[0] = m00 * a[0] + m01 * a[1] + m02 * a[2] + h0 + g0 + f0
    tau[1] = m01 * a[0] + m11 * a[1] + m12 * a[2] + h1 + g1 + f1
    tau[2] = m02 * a[0] + m12 * a[1] + m22 * a[2] + h2 + g2 + f2


def ctc_python(g, tau_eq, s, ts, state):
    """``tau_eq`` here is ``M^ ddq_d + C^ dq + G^ + F^`` (the plain-Python loop passes lam = 0
    for a controller without lam); ``state["loop"]`` holds M^, e and de of this step, and the
    law puts its ``s`` there."""
    loop = state["loop"]
    loop["s"] = loop["de"] + (g["kp"] / g["kd"]) * loop["e"]    # the sliding variable it reports
    return tau_eq + loop["M"] @ (g["kd"] * loop["de"] + g["kp"] * loop["e"])


def ctc_c_code(method: str) -> dict:
    """The C99 pieces of this law for :mod:`exo_gym.export.c` (no state, nothing to prepare; the
    filter discretisation ``method`` does not concern it).  M^, C^ dq, G^ and F^ are the export's
    shared nominal model (``exo_dyn_terms``, ``exo_friction``), the numba model's coefficients."""
    return {
        "doc": ["tau = M^(q) (ddq_d + Kd de + Kp e) + C^(q, dq) dq + G^(q) + F^(dq)",
                "(computed torque, Spong, Hutchinson and Vidyasagar 2006, Sec. 8.3)"],
        "gains": {"kp": "proportional gain Kp (1/s^2)", "kd": "derivative gain Kd (1/s)"},
        "law": """\
    exo_real a[3], m[6], h[3], g[3], f[3];
    for (int j = 0; j < 3; ++j) {
        const exo_real e = rd[0][j] - q[j], de = rd[1][j] - dq[j];   /* e = q_d - q, de = dq_d - dq */
        /* a = ddq_d + Kd de + Kp e: the acceleration the PD asks for */
        a[j] = rd[2][j] + c->gains.kd[j] * de + c->gains.kp[j] * e;
    }
    exo_dyn_terms(&c->model, q, dq, m, h, g);
    exo_friction(&c->model, dq, f);
    /* tau = M^ a + C^ dq + G^ + F^ */
    tau[0] = m[0] * a[0] + m[1] * a[1] + m[2] * a[2] + h[0] + g[0] + f[0];
    tau[1] = m[1] * a[0] + m[3] * a[1] + m[4] * a[2] + h[1] + g[1] + f[1];
    tau[2] = m[2] * a[0] + m[4] * a[1] + m[5] * a[2] + h[2] + g[2] + f[2];
""",
    }


SPEC = ControllerSpec(
    name="ctc", label="CTC (PD)", colour="tab:gray", gains=CTCGains,
    bounds={"kp": (10.0, 40000.0), "kd": (2.0, 400.0)},
    law=ctc_law, python_law=ctc_python, c_code=ctc_c_code,
    description="computed-torque PD control (no switching term)",
    reference="Spong, Hutchinson and Vidyasagar, Robot Modeling and Control (2006), Sec. 8.3")
