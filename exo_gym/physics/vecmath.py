"""sin, cos and tanh that LLVM can vectorise: branch-free arithmetic, no libm call.

The PyPI llvmlite is not built with Intel's SVML, so a loop that calls ``math.sin``
runs one libm call per element and never uses the vector units.  The SIMD batch kernel
(``benchmarks/simd/kernel_lanes.py`` of a source checkout) evaluates the model's
trigonometry and the plant's smooth Coulomb friction with these instead; every branch is
a select, so a loop over episodes compiles to packed ``pd`` instructions.

* :func:`sincos`: Cody-Waite reduction by pi/2 in three parts (fdlibm's ``pio2_1`` has
  33 bits, so ``n * pio2_1`` is exact for ``|n| < 2**20``), then fdlibm's
  ``__kernel_sin`` / ``__kernel_cos`` minimax polynomials on [-pi/4, pi/4], with
  fdlibm's compensated ``1 - z/2`` for cos.  Accurate to about one ulp for
  ``|x| < 1e5`` (``tests/physics/test_vecmath.py`` measures the bound against libm);
  the kernel's angles are a few radians, and a state beyond 1e6 is a failed episode.
* :func:`tanh`: ``tanh|x| = -m / (2 + m)`` with ``m = expm1(-2|x|)``; ``expm1`` is a
  Taylor polynomial near 0 (no cancellation for small ``x``) and ``exp - 1`` beyond,
  with ``exp`` by reduction to ``r = y - n ln 2`` and ``2**n`` built from the bits of
  ``n`` by exact multiplications (no bit casts, no table).

Compiled with the kernel's floating-point flags (:data:`exo_gym._jit.FASTMATH`: no
reassociation, so the compensated sums stay as written).
"""

from __future__ import annotations

import math

from numba import njit

from exo_gym._jit import FASTMATH

__all__ = ["sincos", "tanh", "expm1_neg"]

_TWO_OVER_PI = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e+00      # first 33 bits of pi/2
_PIO2_2 = 6.07710050630396597660e-11      # next 33 bits
_PIO2_3 = 2.02226624871116645580e-21      # the rest
# fdlibm k_sin.c / k_cos.c
_S1 = -1.66666666666666324348e-01
_S2 = 8.33333333332248946124e-03
_S3 = -1.98412698298579493134e-04
_S4 = 2.75573137070700676789e-06
_S5 = -2.50507602534068634195e-08
_S6 = 1.58969099521155010221e-10
_C1 = 4.16666666666666019037e-02
_C2 = -1.38888888888741095749e-03
_C3 = 2.48015872894767294178e-05
_C4 = -2.75573143513906633035e-07
_C5 = 2.08757232129817482790e-09
_C6 = -1.13596475577881948265e-11

_LN2_HI = 6.93147180369123816490e-01      # fdlibm's split of ln 2: n * LN2_HI is exact
_LN2_LO = 1.90821492927058770002e-10
_INV_LN2 = 1.44269504088896338700e+00


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def sincos(x):
    """``(sin x, cos x)`` without a libm call or a branch (see the module docstring)."""
    n = math.floor(x * _TWO_OVER_PI + 0.5)
    r = x - n * _PIO2_1
    r = r - n * _PIO2_2
    r = r - n * _PIO2_3
    z = r * r
    v = z * r
    s = r + v * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
    cr = z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6)))))
    hz = 0.5 * z
    w = 1.0 - hz
    c = w + (((1.0 - w) - hz) + cr)
    half = math.floor(n * 0.5)
    odd = (n - 2.0 * half) != 0.0                       # quadrant 1 or 3: sin and cos swap
    neg = (half - 2.0 * math.floor(half * 0.5)) != 0.0  # quadrant 2 or 3: both change sign
    ss = c if odd else s
    cc = -s if odd else c
    ss = -ss if neg else ss
    cc = -cc if neg else cc
    return ss, cc


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def _pow2_neg(m):
    """``2**-m`` for an integer-valued float ``0 <= m < 64``, exactly, from the bits of ``m``."""
    out = 1.0
    f = 0.5
    for _ in range(6):
        bit = m - 2.0 * math.floor(m * 0.5)
        out = out * f if bit != 0.0 else out
        m = math.floor(m * 0.5)
        f = f * f
    return out


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def expm1_neg(y):
    """``exp(y) - 1`` for ``y <= 0`` (``y`` below -40 gives -1 to double precision)."""
    y = max(y, -40.0)
    # near 0: Taylor series of expm1 to y^14 (|y| < 0.35: truncation below 1e-17 relative)
    t = 1.0 / 87178291200.0                     # 1/14!; Horner on 1/n!, n = 13 .. 1
    t = t * y + 1.6059043836821613e-10
    t = t * y + 2.08767569878681e-09
    t = t * y + 2.505210838544172e-08
    t = t * y + 2.755731922398589e-07
    t = t * y + 2.7557319223985893e-06
    t = t * y + 2.48015873015873e-05
    t = t * y + 0.0001984126984126984
    t = t * y + 0.001388888888888889
    t = t * y + 0.008333333333333333
    t = t * y + 0.041666666666666664
    t = t * y + 0.16666666666666666
    t = t * y + 0.5
    t = t * y + 1.0
    t = t * y
    # elsewhere: exp(y) = 2^n exp(r), |r| <= ln2 / 2, then minus 1 (no cancellation: exp(y) < 0.71)
    n = math.floor(y * _INV_LN2 + 0.5)
    r = (y - n * _LN2_HI) - n * _LN2_LO
    er = 1.6059043836821613e-10                # 1/13!; Horner on 1/n!, n = 12 .. 0
    er = er * r + 2.08767569878681e-09
    er = er * r + 2.505210838544172e-08
    er = er * r + 2.755731922398589e-07
    er = er * r + 2.7557319223985893e-06
    er = er * r + 2.48015873015873e-05
    er = er * r + 0.0001984126984126984
    er = er * r + 0.001388888888888889
    er = er * r + 0.008333333333333333
    er = er * r + 0.041666666666666664
    er = er * r + 0.16666666666666666
    er = er * r + 0.5
    er = er * r + 1.0
    er = er * r + 1.0
    # written out, not looped over a tuple: a tuple read at a loop index compiles to a switch,
    # which keeps the kernel's loop scalar
    big = er * _pow2_neg(-n) - 1.0
    return t if y > -0.34657359027997264 else big


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def tanh(x):
    """``tanh x`` without a libm call or a branch (see the module docstring)."""
    m = expm1_neg(-2.0 * abs(x))
    t = -m / (2.0 + m)
    return -t if x < 0.0 else t
