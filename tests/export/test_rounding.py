"""What feeds sign(s) rounds as plain IEEE arithmetic, in the kernel as in the C export.

The C export is compiled without contraction into fused multiply-adds, the kernel's numba code
with ``contract`` except where :data:`exo_gym._jit.NO_CONTRACT` is declared: the reference and the
sliding variable.  Python's own float arithmetic rounds every operation, as the C does, and
``math.sin``/``math.cos`` are the C library's, as the kernel's are: so the kernel's q_d, dq_d,
ddq_d and s must equal these plain-Python evaluations of the same formulas bit for bit.  (With
``contract`` the kernel's dq_d(0) differed in its last bit, and ST-SMC started on the reference
took another first integrator step than the C: ``test_c.py``.)  No compiler needed.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

from exo_gym.control.common import smc_equivalent
from exo_gym.physics.model import LegParams
from exo_gym.physics.reference import FourierGait, SineReference, TabulatedReference
from exo_gym.sim.config import SimConfig


def _fourier_python(ref, t: float) -> np.ndarray:
    """exo_gym.physics.reference.ref_eval's Fourier branch, one rounding per operation."""
    a = ref.arrays
    out = np.empty((3, 3))
    w1, s1, c1 = -1.0, 0.0, 1.0
    for j in range(3):
        if a.fw[j] != w1:
            w1 = float(a.fw[j])
            s1, c1 = math.sin(w1 * t), math.cos(w1 * t)
        q, dq, ddq, sn, cs = float(a.c0[j]), 0.0, 0.0, s1, c1
        for h in range(a.fa.shape[1]):
            w = w1 * (h + 1)
            fa, fb = float(a.fa[j, h]), float(a.fb[j, h])
            q += fa * sn + fb * cs
            dq += w * (fa * cs - fb * sn)
            ddq -= w * w * (fa * sn + fb * cs)
            sn, cs = sn * c1 + cs * s1, cs * c1 - sn * s1
        out[:, j] = q, dq, ddq
    return out


def _spline_python(ref, t: float) -> np.ndarray:
    """ref_eval's spline branch, one rounding per operation."""
    a = ref.arrays
    tt = t - a.period * math.floor(t / a.period)
    i = int(np.clip(np.searchsorted(a.px, tt, side="right") - 1, 0, a.px.size - 2))
    x = tt - float(a.px[i])
    out = np.empty((3, 3))
    for j in range(3):
        c3, c2, c1, c0 = (float(a.pc[p, i, j]) for p in range(4))
        out[:, j] = (((c3 * x + c2) * x + c1) * x + c0, (3.0 * c3 * x + 2.0 * c2) * x + c1,
                     6.0 * c3 * x + 2.0 * c2)
    return out


def _times(n: int = 400) -> np.ndarray:
    """t = k Ts of a 10 s episode at 2 ms (the kernel's times), 0 first, plus seeded random steps."""
    rng = np.random.default_rng(7)
    return np.concatenate([[0.0], rng.integers(1, 5000, n) * 0.002])


def test_fourier_and_sine_references_round_as_plain_arithmetic():
    for ref in (FourierGait(), FourierGait(gait_period=1.3), SineReference()):
        t = _times()
        got = np.stack(ref.evaluate(t))            # (3 rows, n, 3 joints)
        want = np.stack([_fourier_python(ref, float(tk)) for tk in t], axis=1)
        np.testing.assert_array_equal(got, want, err_msg=ref.name)


def test_tabulated_reference_rounds_as_plain_arithmetic():
    phase = np.arange(25) / 25
    ref = TabulatedReference(phase, np.degrees(FourierGait().evaluate(phase * 2.0)[0]), gait_period=1.7)
    t = _times()
    got = np.stack(ref.evaluate(t))
    want = np.stack([_spline_python(ref, float(tk)) for tk in t], axis=1)
    np.testing.assert_array_equal(got, want)


def test_sliding_variable_rounds_as_plain_arithmetic():
    """s = de + lam e, with de = dq_d - dq and e = q_d - q, each rounded once (no fma(lam, e, de))."""
    rng = np.random.default_rng(11)
    nom = SimConfig(nominal=LegParams()).nom_vec
    tau, s, e, de = (np.empty(3) for _ in range(4))
    fused = 0
    for _ in range(300):
        lam = rng.uniform(10.0, 300.0, 3)
        qm, dqm = rng.normal(0.0, 0.5, 3), rng.normal(0.0, 2.0, 3)
        ref = np.zeros((8, 3))
        ref[:3] = qm + rng.normal(0.0, 1e-3, 3), dqm + rng.normal(0.0, 1e-2, 3), rng.normal(0.0, 5.0, 3)
        smc_equivalent(lam, nom, qm, dqm, ref, tau, s, e, de)
        for j in range(3):
            ej, dej = float(ref[0, j]) - float(qm[j]), float(ref[1, j]) - float(dqm[j])
            assert s[j] == dej + float(lam[j]) * ej
            exact = float(Fraction(float(lam[j])) * Fraction(ej) + Fraction(dej))   # fma(lam, e, de)
            fused += exact != dej + float(lam[j]) * ej
    assert fused > 50          # the draws tell a fused s from an unfused one
