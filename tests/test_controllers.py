"""Control laws against hand computations, gain validation and the IRC filter discretisation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import cont2discrete

import exo_gym as eg
from exo_gym.control import (
    CONTROLLERS,
    CTRL_IRC,
    CTRL_SMC,
    CTRL_STSMC,
    GAIN_NAMES,
    IRCGains,
    SMCGains,
    STSMCGains,
    check_irc_stable,
    control_law,
    irc_matrices,
    irc_spectral_radius,
    irc_stable_mask,
    make_gains,
)
from exo_gym.physics.model import LegModel, LegParams, pack

TS = 0.002
# nominal model with friction and a payload, so that each term of tau_eq matters
NOMINAL = LegParams(fv=(0.3, 0.2, 0.1), fc=(0.4, 0.2, 0.1)).with_payload(0.4)
# per joint: saturated positive, inside the boundary layer, saturated negative
S_TARGET = np.array([0.05, -0.01, -0.3])


def _inputs(seed: int = 0):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-1.5, 1.5, 3)
    dq = rng.uniform(-3, 3, 3)
    lam = np.array([60.0, 65.0, 50.0])
    e = rng.uniform(-0.01, 0.01, 3)
    de = S_TARGET - lam * e
    ref = np.empty((3, 3))
    ref[0] = q + e
    ref[1] = dq + de
    ref[2] = rng.uniform(-20, 20, 3)
    return q, dq, ref, e, de


def _tau_eq(q, dq, ref, lam, de):
    m = LegModel(NOMINAL)
    return (m.mass_matrix(q) @ (ref[2] + lam * de) + m.coriolis_matrix(q, dq) @ dq + m.gravity(q)
            + m.friction(dq))


def _step(ctrl, gains, q, dq, ref, xf, vst, ad, bd):
    tau, s, e = np.empty(3), np.empty(3), np.empty(3)
    control_law(ctrl, gains, pack(NOMINAL), q, dq, ref, xf, vst, ad, bd, TS, tau, s, e)
    return tau, s, e


def test_smc_step_by_hand():
    q, dq, ref, e, de = _inputs(0)
    g = SMCGains(phi=(0.02, 0.03, 0.01))
    garr = g.to_array()
    tau, s, e_out = _step(CTRL_SMC, garr, q, dq, ref, np.zeros((3, 2)), np.zeros(3),
                          np.zeros((3, 2, 2)), np.zeros((3, 2)))
    lam, k, phi = (g.per_joint(n) for n in ("lam", "K", "phi"))
    s_hand = de + lam * e
    np.testing.assert_allclose(s, s_hand, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(e_out, e, rtol=1e-12, atol=1e-15)
    sat = np.clip(s_hand / phi, -1, 1)
    assert sat[0] == 1.0 and -1 < sat[1] < 0 and sat[2] == -1.0  # all three regimes exercised
    np.testing.assert_allclose(tau, _tau_eq(q, dq, ref, lam, de) + k * sat, rtol=1e-12, atol=1e-12)


def test_stsmc_step_by_hand():
    q, dq, ref, e, de = _inputs(1)
    g = STSMCGains()
    v0 = np.array([0.3, -0.2, 0.1])
    vst = v0.copy()
    tau, s, _ = _step(CTRL_STSMC, g.to_array(), q, dq, ref, np.zeros((3, 2)), vst,
                      np.zeros((3, 2, 2)), np.zeros((3, 2)))
    lam, k1, k2 = (g.per_joint(n) for n in ("lam", "k1", "k2"))
    s_hand = de + lam * e
    u = k1 * np.sqrt(np.abs(s_hand)) * np.sign(s_hand) + v0  # uses v[k], not v[k+1]
    np.testing.assert_allclose(tau, _tau_eq(q, dq, ref, lam, de) + u, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(vst, v0 + TS * k2 * np.sign(s_hand), rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("method", ["zoh", "euler"])
def test_smc_irc_step_by_hand(method):
    q, dq, ref, e, de = _inputs(2)
    g = IRCGains(wn=(40.0, 60.0, 80.0), zeta=(2.0, 3.0, 1.0))  # distinct per joint: indexing shows
    mats = [irc_matrices(g.per_joint("wn")[j], g.per_joint("zeta")[j], TS, method) for j in range(3)]
    ad = np.array([m[0] for m in mats])
    bd = np.array([m[1] for m in mats])
    x0 = np.array([[0.5, 10.0], [-0.7, 3.0], [0.2, -8.0]])  # (y, y') per joint
    xf = x0.copy()
    tau, s, _ = _step(CTRL_IRC, g.to_array(), q, dq, ref, xf, np.zeros(3), ad, bd)
    lam, k, phi = (g.per_joint(n) for n in ("lam", "K", "phi"))
    w = k * np.clip((de + lam * e) / phi, -1, 1)
    # the torque carries y[k]; w[k] enters the filter state for the next step
    np.testing.assert_allclose(tau, _tau_eq(q, dq, ref, lam, de) + x0[:, 0], rtol=1e-12, atol=1e-12)
    for j in range(3):
        np.testing.assert_allclose(xf[j], ad[j] @ x0[j] + bd[j] * w[j], rtol=1e-13, atol=1e-13)


BAD_GAINS = [-1.0, 0.0, math.nan, math.inf, (1.0, 2.0), (1.0, -1.0, 1.0), (1.0, math.nan, 1.0), "fast",
             np.ones((3, 1))]


@pytest.mark.parametrize("cls", [SMCGains, STSMCGains, IRCGains])
@pytest.mark.parametrize("bad", BAD_GAINS, ids=repr)
def test_bad_gain_raises_naming_it(cls, bad):
    for name in cls().names():
        with pytest.raises(ValueError, match=rf"gain {name} must"):
            cls(**{name: bad})
        with pytest.raises(ValueError, match=rf"gain {name} must"):
            make_gains(cls.controller, {name: bad})


def test_gain_names_and_defaults():
    assert GAIN_NAMES == ("lam", "K", "phi", "k1", "k2", "wn", "zeta")
    assert set(CONTROLLERS) == {"smc", "stsmc", "smc_irc"}
    t3 = {"lam": [60, 65, 50], "K": [5, 6.5, 5], "phi": [0.02] * 3, "k1": [10, 12.5, 10],
          "k2": [20, 30, 20], "wn": [60] * 3, "zeta": [3] * 3}
    for cls in (SMCGains, STSMCGains, IRCGains):
        g = cls()
        for name in g.names():
            np.testing.assert_array_equal(g.per_joint(name), t3[name])
        assert cls.from_array(g.to_array()) == g
    with pytest.raises(ValueError, match="unknown gain"):
        make_gains("smc", {"k1": 3.0})
    with pytest.raises(ValueError, match="unknown gain"):
        make_gains("stsmc", K=3.0)
    with pytest.raises(ValueError, match="controller must be"):
        make_gains("pid")


def test_unstable_euler_filter_is_refused_zoh_accepted():
    with pytest.raises(ValueError, match="unstable"):
        check_irc_stable(400.0, 3.0, 0.002, "euler")
    check_irc_stable(400.0, 3.0, 0.002, "zoh")
    check_irc_stable(60.0, 3.0, 0.002, "euler")  # Table 3 is fine with Euler at 2 ms
    with pytest.raises(ValueError, match="unstable"):
        eg.simulate("smc_irc", duration=0.1, irc_method="euler", wn=400.0, zeta=3.0)
    res = eg.simulate("smc_irc", duration=0.1, irc_method="zoh", wn=400.0, zeta=3.0)
    assert not res.failed
    with pytest.raises(ValueError, match="irc_method"):
        irc_matrices(60.0, 3.0, 0.002, "tustin-ish")


def _continuous(wn, zeta):
    a = np.array([[0.0, 1.0], [-wn**2, -2 * zeta * wn]])
    b = np.array([[0.0], [wn**2]])
    return a, b, np.array([[1.0, 0.0]]), np.zeros((1, 1))


@pytest.mark.parametrize("wn", [1.0, 60.0, 400.0, 3000.0])
@pytest.mark.parametrize("zeta", [0.05, 0.7, 3.0, 10.0])
@pytest.mark.parametrize("ts", [0.0005, 0.002, 0.01])
def test_zoh_matrices_equal_scipy(wn, zeta, ts):
    ad_ref, bd_ref, *_ = cont2discrete(_continuous(wn, zeta), ts, method="zoh")
    ad, bd = irc_matrices(wn, zeta, ts, "zoh")
    # compare in the dimensionless coordinates (y, y' / wn), where every entry is O(1) at most
    s = np.diag([1.0, wn])
    si = np.linalg.inv(s)
    np.testing.assert_allclose(si @ ad @ s, si @ ad_ref @ s, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(si @ bd, si @ bd_ref[:, 0], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("wn,zeta,ts", [(60.0, 3.0, 0.002), (20.0, 0.5, 0.01), (400.0, 3.0, 0.002)])
def test_euler_matrices_are_eqs_20_21(wn, zeta, ts):
    ad, bd = irc_matrices(wn, zeta, ts, "euler")
    rng = np.random.default_rng(3)
    for _ in range(20):
        y, dy, w = rng.normal(size=3)
        dy_new = dy + ts * (-2 * zeta * wn * dy - wn**2 * y + wn**2 * w)   # Eq. (20)
        y_new = y + ts * dy_new                                             # Eq. (21)
        np.testing.assert_allclose(ad @ np.array([y, dy]) + bd * w, [y_new, dy_new], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("method", ["zoh", "euler"])
@pytest.mark.parametrize("wn,zeta", [(60.0, 3.0), (30.0, 0.7), (100.0, 1.5)])
def test_filter_has_unit_dc_gain(method, wn, zeta):
    ad, bd = irc_matrices(wn, zeta, TS, method)
    x_ss = np.linalg.solve(np.eye(2) - ad, bd)
    assert x_ss[0] == pytest.approx(1.0, rel=1e-10)
    assert x_ss[1] == pytest.approx(0.0, abs=1e-10)
    x = np.zeros(2)
    for _ in range(5000):  # 10 s step response
        x = ad @ x + bd * 2.5
    assert x[0] == pytest.approx(2.5, rel=1e-8)


@pytest.mark.parametrize("method", ["zoh", "euler"])
def test_stable_mask_agrees_with_spectral_radius(method):
    wn, zeta = np.meshgrid(np.linspace(1.0, 1500.0, 40), np.geomspace(0.02, 12.0, 30))
    mask = irc_stable_mask(wn, zeta, TS, method)
    rho = np.vectorize(lambda a, b: irc_spectral_radius(a, b, TS, method))(wn, zeta)
    clear = np.abs(rho - 1.0) > 1e-9
    np.testing.assert_array_equal(mask[clear], rho[clear] < 1.0)
    if method == "euler":
        assert mask.any() and not mask.all()  # the grid crosses the stability boundary
    else:
        assert mask.all()
