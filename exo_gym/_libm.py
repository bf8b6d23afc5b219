"""Elementwise sin, cos, exp and log of float64 arrays through the C library's scalar functions.

numpy picks its transcendental functions by CPU at run time: on a CPU with AVX-512 its float64
``sin``, ``cos``, ``exp`` and ``log`` are SIMD approximations whose last bit differs from the
C library's (measured: equal to libm on AVX2, not on AVX-512).  Anything that feeds a simulation
(scenario draws, reference coefficients, gain maps, tuners' starting points) uses these instead,
so its bytes are the same on every machine, and the same as what the compiled kernel's ``math``
calls return.  For small arrays only: they loop in Python.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["sin", "cos", "exp", "log"]


def _elementwise(fn):
    ufunc = np.frompyfunc(fn, 1, 1)

    def apply(x) -> np.ndarray:
        return np.asarray(ufunc(np.asarray(x, dtype=np.float64)), dtype=np.float64)

    apply.__name__ = fn.__name__
    apply.__doc__ = f"``math.{fn.__name__}`` of every element (float64 array)."
    return apply


sin = _elementwise(math.sin)
cos = _elementwise(math.cos)
exp = _elementwise(math.exp)
log = _elementwise(math.log)
