"""The vectorisable sin, cos and tanh against libm (numpy), over the ranges the kernel uses."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numba import njit

from exo_gym.physics.vecmath import expm1_neg, sincos, tanh


@njit(cache=True)
def _many(x, s, c, t):
    for i in range(x.shape[0]):
        s[i], c[i] = sincos(x[i])
        t[i] = tanh(x[i])


def _ulps(got, want):
    return np.abs(got - want) / np.spacing(np.maximum(np.abs(want), 1e-300))


@pytest.mark.parametrize("lo,hi,sin_ulp,tanh_ulp", [
    (-4 * math.pi, 4 * math.pi, 1.0, 3.0),     # joint angles and the hip offset
    (-1e-3, 1e-3, 1.0, 3.0),                   # near 0: no cancellation
    (-40.0, 40.0, 1.0, 3.0),                   # tanh saturates (friction at speed / eps)
    (-1e5, 1e5, 2.0, 3.0),                     # far out: the three-part reduction holds
])
def test_within_a_few_ulp_of_libm(lo, hi, sin_ulp, tanh_ulp):
    x = np.random.default_rng(0).uniform(lo, hi, 400_000)
    s, c, t = (np.empty_like(x) for _ in range(3))
    _many(x, s, c, t)
    big_s, big_c = np.abs(np.sin(x)) > 1e-3, np.abs(np.cos(x)) > 1e-3
    assert _ulps(s, np.sin(x))[big_s].max(initial=0.0) <= sin_ulp
    assert _ulps(c, np.cos(x))[big_c].max(initial=0.0) <= sin_ulp
    # near a zero of sin or cos an ulp of the result is tiny: bound the absolute error there
    assert np.abs(s - np.sin(x)).max() <= 2.3e-16 and np.abs(c - np.cos(x)).max() <= 2.3e-16
    assert _ulps(t, np.tanh(x)).max() <= tanh_ulp


@given(st.floats(-1e4, 1e4, allow_nan=False))
@settings(max_examples=300, deadline=None)
def test_identities(x):
    s, c, t = np.empty(1), np.empty(1), np.empty(1)
    _many(np.array([x]), s, c, t)
    assert abs(s[0] ** 2 + c[0] ** 2 - 1.0) < 5e-16
    assert -1.0 <= t[0] <= 1.0 and (t[0] == 0.0 or np.sign(t[0]) == np.sign(x))
    s2, c2, t2 = np.empty(1), np.empty(1), np.empty(1)
    _many(np.array([-x]), s2, c2, t2)
    assert s2[0] == -s[0] and c2[0] == c[0] and t2[0] == -t[0]     # odd, even, odd: exactly


@njit(cache=True)
def _expm1(y):
    return expm1_neg(y)


def test_expm1_on_both_sides_of_its_switch():
    y = np.concatenate([-np.geomspace(1e-300, 50.0, 20_000), [0.0]])
    got = np.array([_expm1(v) for v in y])
    want = np.expm1(y)
    assert _ulps(got, want).max() <= 3.0
