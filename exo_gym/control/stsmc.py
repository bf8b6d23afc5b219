"""Super-twisting SMC (Hamza et al. 2026, Eq. (15)-(16); Table 3 gains).

    tau = tau_eq + k1 |s|^(1/2) sign(s) + v,   v[k+1] = v[k] + Ts k2 sign(s[k])

Controller state: ``cs[0:3]`` holds the integrator v per joint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from exo_gym._jit import FASTMATH
from exo_gym.control.common import sign, smc_equivalent
from exo_gym.control.gains import Gains
from exo_gym.control.registry import ControllerSpec

LAM, K1, K2 = 0, 1, 2   # gain rows


@dataclass(frozen=True)
class STSMCGains(Gains):
    """Super-twisting SMC (Table 3 defaults)."""

    lam: float | tuple = (60.0, 65.0, 50.0)
    k1: float | tuple = (10.0, 12.5, 10.0)
    k2: float | tuple = (20.0, 30.0, 20.0)
    controller = "stsmc"


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def stsmc_law(gains, nom, qm, dqm, ref, cs, pre, ts, tau, s, e, de):
    smc_equivalent(gains[LAM], nom, qm, dqm, ref, tau, s, e, de)
    for j in range(3):
        sj = s[j]
        tau[j] += gains[K1, j] * math.sqrt(abs(sj)) * sign(sj) + cs[j]
        cs[j] += ts * gains[K2, j] * sign(sj)


def stsmc_python(g, tau_eq, s, ts, state):
    v = state.setdefault("v", np.zeros(3))
    u = g["k1"] * np.sqrt(np.abs(s)) * np.sign(s) + v
    state["v"] = v + ts * g["k2"] * np.sign(s)  # v[k+1] = v[k] + Ts k2 sign(s[k])
    return tau_eq + u


def stsmc_c_code(method: str) -> dict:
    """The C99 pieces of this law for :mod:`exo_gym.export.c`: the integrator v is its state."""
    return {
        "doc": ["tau = tau_eq + k1 |s|^(1/2) sign(s) + v,   v[k+1] = v[k] + Ts k2 sign(s[k])",
                "(Hamza et al. 2026, Eqs. (15)-(16); Levant 1993)"],
        "gains": {"lam": "Lambda: slope of the sliding surface s = de + Lambda e (1/s)",
                  "k1": "proportional super-twisting gain (Nm s^1/2 / rad^1/2)",
                  "k2": "integral super-twisting gain (Nm/s)"},
        "state": "exo_real v[3];   /* super-twisting integrator v (Nm), zero at reset */",
        "reset": """\
    for (int j = 0; j < 3; ++j)
        c->state.v[j] = 0.0;
""",
        "law": """\
    exo_real s[3];   /* sliding variable s = de + Lambda e */
    /* tau = tau_eq: the equivalent term with the nominal model */
    exo_smc_equivalent(&c->model, c->gains.lam, q, dq, rd, tau, s);
    for (int j = 0; j < 3; ++j) {
        /* tau += k1 |s|^(1/2) sign(s) + v[k] */
        tau[j] += c->gains.k1[j] * sqrt(fabs(s[j])) * exo_sign(s[j]) + c->state.v[j];
        /* v[k+1] = v[k] + Ts k2 sign(s[k]) */
        c->state.v[j] += c->ts * c->gains.k2[j] * exo_sign(s[j]);
    }
""",
    }


SPEC = ControllerSpec(
    name="stsmc", label="ST-SMC", colour="tab:blue", gains=STSMCGains,
    bounds={"lam": (10.0, 300.0), "k1": (1.0, 100.0), "k2": (2.0, 300.0)},
    law=stsmc_law, state_width=3, python_law=stsmc_python, c_code=stsmc_c_code,
    description="super-twisting sliding-mode control",
    reference="Hamza et al., Appl. Sci. 2026, 16(1), 410, Eqs. (15)-(16); Levant 1993")
