"""Compiled pieces the sliding-mode laws share: the equivalent term, sat and sign.

Every law of the SMC family evaluates the model-based equivalent term with
the controller's *nominal* model (which may differ from the plant)::

    e = q_d - q,   de = dq_d - dq,   s = de + Lambda e
    tau_eq = M^(q) (ddq_d + Lambda de) + C^(q, dq) dq + G^(q) + F^(dq)

With this sign of e, the stabilising switching term is ``+K sat(s / phi)``
(the paper's printed ``-K sat`` belongs to the opposite error sign).
"""

from __future__ import annotations

from numba import njit

from exo_gym._jit import FASTMATH, NO_CONTRACT
from exo_gym.physics.model import dyn_terms, friction_terms

__all__ = ["sat", "sign", "surface", "smc_equivalent", "no_prepare", "no_init"]


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def sat(x):
    if x > 1.0:
        return 1.0
    if x < -1.0:
        return -1.0
    return x


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def sign(x):
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0


# NO_CONTRACT: s feeds sat and sign, so it rounds as the C export's de + Lambda e does (no fused
# multiply-add: see exo_gym._jit.NO_CONTRACT)
@njit(cache=True, fastmath=NO_CONTRACT, error_model="numpy", forceinline=True, _nrt=False)
def surface(de, lam, e):
    """The sliding variable ``s = de + lam e``, unfused."""
    return de + lam * e


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def smc_equivalent(lam, nom, qm, dqm, ref, tau, s_out, e_out, de_out):
    """Write tau_eq into ``tau`` and e, de, s into the outputs; ``lam`` is the gain row (3,).

    ``de_out`` is written as ``s - lam e``, the error rate the sliding variable
    implies (equal to dq_d - dq up to rounding; this form is the one the env's
    observations and the golden outputs were defined with).

    The SIMD batch kernel of a source checkout's ``benchmarks/simd/`` has the same formula on
    scalars (``benchmarks/simd/laws.py``), and ``tests/benchmarks/test_simd_kernel.py`` holds the
    two to the same numbers.
    """
    e0 = ref[0, 0] - qm[0]
    e1 = ref[0, 1] - qm[1]
    e2 = ref[0, 2] - qm[2]
    de0 = ref[1, 0] - dqm[0]
    de1 = ref[1, 1] - dqm[1]
    de2 = ref[1, 2] - dqm[2]
    a0 = ref[2, 0] + lam[0] * de0
    a1 = ref[2, 1] + lam[1] * de1
    a2 = ref[2, 2] + lam[2] * de2
    m00, m01, m02, m11, m12, m22, h0, h1, h2, g0, g1, g2 = dyn_terms(
        nom, qm[0], qm[1], qm[2], dqm[0], dqm[1], dqm[2])
    f0, f1, f2 = friction_terms(nom, dqm[0], dqm[1], dqm[2])
    tau[0] = m00 * a0 + m01 * a1 + m02 * a2 + h0 + g0 + f0
    tau[1] = m01 * a0 + m11 * a1 + m12 * a2 + h1 + g1 + f1
    tau[2] = m02 * a0 + m12 * a1 + m22 * a2 + h2 + g2 + f2
    e_out[0] = e0
    e_out[1] = e1
    e_out[2] = e2
    s_out[0] = surface(de0, lam[0], e0)
    s_out[1] = surface(de1, lam[1], e1)
    s_out[2] = surface(de2, lam[2], e2)
    for j in range(3):
        de_out[j] = s_out[j] - lam[j] * e_out[j]


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def no_prepare(gains, ts, method, pre):
    """Per-segment precomputation of a controller that needs none."""
    return


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def no_init(gains, cs):
    """Initial controller state of a controller whose state starts at zero (the kernel zeroes it)."""
    return
