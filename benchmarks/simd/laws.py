"""The control laws on one lane of the SIMD batch kernel (:mod:`benchmarks.simd.kernel_lanes`).

Each is its controller's ``law`` (``exo_gym/control/<controller>.py``) for a batch laid out
episode-innermost, written branch-free (selects) so that LLVM vectorises the loop over episodes::

    lanes(G, nom, q0, q1, q2, v0, v1, v2, ref, CS, PRE, ts, b, live)
        -> (tau0, tau1, tau2, s0, s1, s2, e0, e1, e2, de0, de1, de2)

``G`` (NGAIN, 3, B), ``CS`` (NCTRL_STATE, B), ``PRE`` (NPRE, B) hold every episode; ``b`` is this
one, ``nom`` its nominal model as a tuple; the state writes keep the old value when ``live`` is
false (a failed episode's state stays as it failed).  They are a second form of the laws, not
generated from them, so they live here, beside the benchmark that times them, and not in the
package; ``tests/benchmarks/test_simd_kernel.py`` holds them to the per-episode kernel's numbers.
:data:`LAWS` maps a controller name to its lane law (a controller without one has no SIMD kernel).
"""

from __future__ import annotations

import math

from numba import njit

from exo_gym._jit import FASTMATH
from exo_gym.control import smc as _smc
from exo_gym.control import smc_irc as _irc
from exo_gym.control import stsmc as _st
from exo_gym.control.common import sat, sign
from exo_gym.physics.model import dyn_terms, friction_terms

__all__ = ["LAWS", "equivalent_terms", "smc_lanes", "stsmc_lanes", "irc_lanes"]

# gain rows of each controller's (NGAIN, 3) array
SMC_LAM, SMC_K, SMC_PHI = _smc.LAM, _smc.K, _smc.PHI
ST_LAM, ST_K1, ST_K2 = _st.LAM, _st.K1, _st.K2
IRC_LAM, IRC_K, IRC_PHI = _irc.LAM, _irc.K, _irc.PHI


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def equivalent_terms(l0, l1, l2, nom, q0, q1, q2, v0, v1, v2, ref, vec=False):
    """The equivalent term on scalars: ``(tau_eq (3), s (3), e (3), de (3))`` as one 12-tuple.

    ``l0, l1, l2`` are Lambda per joint, ``q``, ``v`` the measured angles and rates, ``ref``
    the (NREF, 3) reference rows.  ``de`` is returned as ``s - Lambda e``, the error rate the
    sliding variable implies (equal to dq_d - dq up to rounding; this form is the one the
    env's observations and the golden outputs were defined with).  ``vec``: the model's
    vectorisable trigonometry (the batch kernel's, see :func:`exo_gym.physics.model.dyn_terms`).

    :func:`exo_gym.control.common.smc_equivalent` is the same formula through arrays, for the
    per-episode kernel (whose golden outputs depend on which multiply-adds LLVM fuses).
    """
    e0 = ref[0, 0] - q0
    e1 = ref[0, 1] - q1
    e2 = ref[0, 2] - q2
    de0 = ref[1, 0] - v0
    de1 = ref[1, 1] - v1
    de2 = ref[1, 2] - v2
    a0 = ref[2, 0] + l0 * de0
    a1 = ref[2, 1] + l1 * de1
    a2 = ref[2, 2] + l2 * de2
    m00, m01, m02, m11, m12, m22, h0, h1, h2, g0, g1, g2 = dyn_terms(nom, q0, q1, q2, v0, v1, v2, vec)
    f0, f1, f2 = friction_terms(nom, v0, v1, v2, vec)
    t0 = m00 * a0 + m01 * a1 + m02 * a2 + h0 + g0 + f0
    t1 = m01 * a0 + m11 * a1 + m12 * a2 + h1 + g1 + f1
    t2 = m02 * a0 + m12 * a1 + m22 * a2 + h2 + g2 + f2
    s0 = de0 + l0 * e0
    s1 = de1 + l1 * e1
    s2 = de2 + l2 * e2
    return (t0, t1, t2, s0, s1, s2, e0, e1, e2, s0 - l0 * e0, s1 - l1 * e1, s2 - l2 * e2)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def smc_lanes(G, nom, q0, q1, q2, v0, v1, v2, ref, CS, PRE, ts, b, live):
    """:func:`exo_gym.control.smc.smc_law` on lane ``b`` of the batch kernel."""
    r = equivalent_terms(G[SMC_LAM, 0, b], G[SMC_LAM, 1, b], G[SMC_LAM, 2, b], nom, q0, q1, q2, v0, v1, v2,
                         ref, True)
    return (r[0] + G[SMC_K, 0, b] * sat(r[3] / G[SMC_PHI, 0, b]),
            r[1] + G[SMC_K, 1, b] * sat(r[4] / G[SMC_PHI, 1, b]),
            r[2] + G[SMC_K, 2, b] * sat(r[5] / G[SMC_PHI, 2, b]),
            r[3], r[4], r[5], r[6], r[7], r[8], r[9], r[10], r[11])


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def _st_lane_joint(G, CS, s, ts, b, j, live):
    v = CS[j, b]
    sg = sign(s)
    CS[j, b] = v + ts * G[ST_K2, j, b] * sg if live else v
    return G[ST_K1, j, b] * math.sqrt(abs(s)) * sg + v


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def stsmc_lanes(G, nom, q0, q1, q2, v0, v1, v2, ref, CS, PRE, ts, b, live):
    """:func:`exo_gym.control.stsmc.stsmc_law` on lane ``b`` of the batch kernel."""
    r = equivalent_terms(G[ST_LAM, 0, b], G[ST_LAM, 1, b], G[ST_LAM, 2, b], nom, q0, q1, q2, v0, v1, v2,
                         ref, True)
    u0 = _st_lane_joint(G, CS, r[3], ts, b, 0, live)
    u1 = _st_lane_joint(G, CS, r[4], ts, b, 1, live)
    u2 = _st_lane_joint(G, CS, r[5], ts, b, 2, live)
    return (r[0] + u0, r[1] + u1, r[2] + u2, r[3], r[4], r[5], r[6], r[7], r[8], r[9], r[10], r[11])


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def _irc_lane_joint(G, CS, PRE, s, b, j, live):
    """Filter output y of joint j on lane b (added to tau_eq), and the filter's update."""
    w = G[IRC_K, j, b] * sat(s / G[IRC_PHI, j, b])
    y = CS[2 * j, b]
    dy = CS[2 * j + 1, b]
    o = 6 * j
    ny = PRE[o, b] * y + PRE[o + 1, b] * dy + PRE[o + 4, b] * w
    ndy = PRE[o + 2, b] * y + PRE[o + 3, b] * dy + PRE[o + 5, b] * w
    CS[2 * j, b] = ny if live else y
    CS[2 * j + 1, b] = ndy if live else dy
    return y


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def irc_lanes(G, nom, q0, q1, q2, v0, v1, v2, ref, CS, PRE, ts, b, live):
    """:func:`exo_gym.control.smc_irc.irc_law` on lane ``b`` of the batch kernel."""
    r = equivalent_terms(G[IRC_LAM, 0, b], G[IRC_LAM, 1, b], G[IRC_LAM, 2, b], nom, q0, q1, q2, v0, v1, v2,
                         ref, True)
    y0 = _irc_lane_joint(G, CS, PRE, r[3], b, 0, live)
    y1 = _irc_lane_joint(G, CS, PRE, r[4], b, 1, live)
    y2 = _irc_lane_joint(G, CS, PRE, r[5], b, 2, live)
    return (r[0] + y0, r[1] + y1, r[2] + y2, r[3], r[4], r[5], r[6], r[7], r[8], r[9], r[10], r[11])


#: controller name -> its lane law
LAWS = {"smc": smc_lanes, "stsmc": stsmc_lanes, "smc_irc": irc_lanes}
