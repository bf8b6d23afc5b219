"""Classical SMC with a boundary layer (Hamza et al. 2026, Eq. (12)-(14); Table 3 gains).

    tau = tau_eq + K sat(s / phi)

with the equivalent term of :func:`exo_gym.control.common.smc_equivalent`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from exo_gym._jit import FASTMATH
from exo_gym.control.common import sat, smc_equivalent
from exo_gym.control.gains import Gains
from exo_gym.control.registry import ControllerSpec

LAM, K, PHI = 0, 1, 2   # gain rows


@dataclass(frozen=True)
class SMCGains(Gains):
    """Classical SMC with boundary layer (Table 3 defaults)."""

    lam: float | tuple = (60.0, 65.0, 50.0)
    K: float | tuple = (5.0, 6.5, 5.0)
    phi: float | tuple = 0.02
    controller = "smc"


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def smc_law(gains, nom, qm, dqm, ref, cs, pre, ts, tau, s, e, de):
    smc_equivalent(gains[LAM], nom, qm, dqm, ref, tau, s, e, de)
    for j in range(3):
        tau[j] += gains[K, j] * sat(s[j] / gains[PHI, j])


def smc_python(g, tau_eq, s, ts, state):
    return tau_eq + g["K"] * np.clip(s / g["phi"], -1.0, 1.0)


def smc_c_code(method: str) -> dict:
    """The C99 pieces of this law for :mod:`exo_gym.export.c` (no state, nothing to prepare)."""
    return {
        "doc": ["tau = tau_eq + K sat(s / phi)   (Hamza et al. 2026, Eqs. (12)-(14))"],
        "gains": {"lam": "Lambda: slope of the sliding surface s = de + Lambda e (1/s)",
                  "K": "switching gain (Nm)", "phi": "boundary-layer width (rad/s)"},
        "law": """\
    exo_real s[3];   /* sliding variable s = de + Lambda e */
    /* tau = tau_eq: the equivalent term with the nominal model */
    exo_smc_equivalent(&c->model, c->gains.lam, q, dq, rd, tau, s);
    /* tau += K sat(s / phi): the switching term with a boundary layer */
    for (int j = 0; j < 3; ++j)
        tau[j] += c->gains.K[j] * exo_sat(s[j] / c->gains.phi[j]);
""",
    }


SPEC = ControllerSpec(
    name="smc", label="SMC", colour="tab:red", gains=SMCGains,
    bounds={"lam": (10.0, 300.0), "K": (0.5, 50.0), "phi": (0.002, 0.2)},
    law=smc_law, python_law=smc_python, c_code=smc_c_code,
    description="classical sliding-mode control with a boundary layer",
    reference="Hamza et al., Appl. Sci. 2026, 16(1), 410, Eqs. (12)-(14)")
