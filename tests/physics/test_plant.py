"""The plant between command and links: actuator lag, dead band, series-elastic transmission,
wearer torque and the RK4 step, each against a numpy hand computation with :class:`LegModel`."""

from __future__ import annotations

import numpy as np
import pytest

from exo_gym.physics.model import LegModel, LegParams
from exo_gym.physics.plant import NPLANT, deadzone, rhs_flexible, rhs_rigid, rk4_rigid

PARAMS = LegParams(fv=(0.3, 0.2, 0.1), fc=(0.2, 0.1, 0.05))
HRI_K, HRI_B, HRI_REST = np.array([5.0, 3.0, 2.0]), np.array([0.3, 0.2, 0.1]), np.array([0.1, -0.2, 0.05])
ACT_BW, DEAD = np.array([60.0, 90.0, 120.0]), np.array([0.4, 0.3, 0.2])
KT, BT, JM = np.array([800.0, 600.0, 300.0]), np.array([2.0, 1.5, 1.0]), np.array([0.05, 0.04, 0.02])


def _par(hri=True, dead=DEAD):
    k, b = (HRI_K, HRI_B) if hri else (np.zeros(3), np.zeros(3))
    # the joint-limits channel off (its flag, then limits, stiffness, damping)
    par = np.concatenate([k, b, HRI_REST, ACT_BW, dead, KT, BT, JM, [0.0], -np.ones(3), np.ones(3),
                          np.zeros(3), np.zeros(3)])
    assert par.shape == (NPLANT,)
    return tuple(float(v) for v in par)


def _state(seed):
    rng = np.random.default_rng(seed)
    q, dq = rng.uniform(-1.0, 1.0, 3), rng.uniform(-2.0, 2.0, 3)
    tau_act = rng.uniform(-10.0, 10.0, 3)
    theta_m = q + rng.uniform(-0.01, 0.01, 3)
    return q, dq, tau_act, theta_m, dq + rng.uniform(-0.5, 0.5, 3), rng.uniform(-10.0, 10.0, 3)


def _wearer(q, dq):
    return -HRI_K * (q - HRI_REST) - HRI_B * dq


def _dz(v, w):
    return np.sign(v) * np.maximum(np.abs(v) - w, 0.0)


def test_deadzone():
    assert deadzone(1.0, 0.3) == pytest.approx(0.7)
    assert deadzone(-1.0, 0.3) == pytest.approx(-0.7)
    assert deadzone(0.2, 0.3) == 0.0 and deadzone(-0.3, 0.3) == 0.0
    assert deadzone(0.5, 0.0) == 0.5


@pytest.mark.parametrize("lag", [False, True])
@pytest.mark.parametrize("dead", [False, True])
def test_rigid_right_hand_side(lag, dead):
    model = LegModel(PARAMS)
    q, dq, tau_act, _, _, tin = _state(1)
    dext = np.array([0.5, -0.3, 0.2])
    x = (*q, *dq, *tau_act, *np.zeros(6))
    d = np.array(rhs_rigid(model.packed, _par(), x, tuple(tin), tuple(dext), lag, dead))
    drive = tau_act if lag else tin                       # a lagging actuator passes its own state
    if dead:
        drive = _dz(drive, DEAD)
    np.testing.assert_array_equal(d[:3], dq)
    np.testing.assert_allclose(d[3:6], model.forward_dynamics(q, dq, drive + dext + _wearer(q, dq)),
                               rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(d[6:9], ACT_BW * (tin - tau_act) if lag else 0.0, rtol=1e-14)
    np.testing.assert_array_equal(d[9:], 0.0)


@pytest.mark.parametrize("dead", [False, True])
def test_flexible_right_hand_side(dead):
    model = LegModel(PARAMS)
    q, dq, tau_act, _, dtheta_m, tin = _state(2)
    backlash = np.array([0.004, 0.003, 0.002])            # rad: the knee's deflection lies inside
    theta_m = q + np.array([0.01, -0.002, -0.006])
    dext = np.array([-0.4, 0.1, 0.3])
    x = (*q, *dq, *tau_act, *theta_m, *dtheta_m)
    d = np.array(rhs_flexible(model.packed, _par(dead=backlash), x, tuple(tin), tuple(dext), True, dead))
    defl = _dz(theta_m - q, backlash) if dead else theta_m - q
    spring = KT * defl + BT * (dtheta_m - dq)
    np.testing.assert_allclose(d[3:6], model.forward_dynamics(q, dq, spring + dext + _wearer(q, dq)),
                               rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(d[6:9], ACT_BW * (tin - tau_act), rtol=1e-14)
    np.testing.assert_array_equal(d[9:12], dtheta_m)
    np.testing.assert_allclose(d[12:], (tau_act - spring) / JM, rtol=1e-12)


def test_rk4_equals_a_numpy_rk4_of_the_leg():
    model = LegModel(PARAMS)
    q, dq, _, _, _, tin = _state(3)
    h, nsub = 5e-4, 4
    x = rk4_rigid(model.packed, _par(hri=False), (*q, *dq, *np.zeros(9)), tuple(tin), (0.0, 0.0, 0.0),
            False, False, h, nsub)

    def f(qq, vv):
        return vv, model.forward_dynamics(qq, vv, tin)

    for _ in range(nsub):
        k1 = f(q, dq)
        k2 = f(q + 0.5 * h * k1[0], dq + 0.5 * h * k1[1])
        k3 = f(q + 0.5 * h * k2[0], dq + 0.5 * h * k2[1])
        k4 = f(q + h * k3[0], dq + h * k3[1])
        q = q + h / 6 * (k1[0] + 2 * (k2[0] + k3[0]) + k4[0])
        dq = dq + h / 6 * (k1[1] + 2 * (k2[1] + k3[1]) + k4[1])
    np.testing.assert_allclose(x[:3], q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(x[3:6], dq, rtol=0, atol=1e-10)


def test_rk4_actuator_lag_follows_its_exponential():
    model = LegModel()
    tin, tau0 = np.array([4.0, -2.0, 1.0]), np.array([-1.0, 3.0, 0.0])
    h, nsub = 5e-4, 40
    x = rk4_rigid(model.packed, _par(hri=False), (0.3, 0.2, -0.1, 0.0, 0.0, 0.0, *tau0, *np.zeros(6)),
            tuple(tin), (0.0, 0.0, 0.0), True, False, h, nsub)
    exact = tin + (tau0 - tin) * np.exp(-ACT_BW * h * nsub)
    assert np.all(np.abs(exact - tau0) > 0.5)               # the actuator really moved
    # RK4's error on y' = -a y is (a h)^5 / 120 per step: ~1e-6 here, where Euler's would be ~1e-2
    np.testing.assert_allclose(x[6:9], exact, rtol=0, atol=1e-5)
