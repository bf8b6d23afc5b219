"""SMC + IRC: its law against a hand computation, the filter's discretisations (exact ZOH
against scipy, the paper's Euler Eqs. (20)-(21)), unit DC gain, and the stability checks
that refuse an unstable design."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import cont2discrete

import exo_gym as eg
from exo_gym import fields as fl
from exo_gym.control import IRCGains, check_irc_stable, irc_matrices, irc_stable_mask
from exo_gym.control.registry import METHODS
from exo_gym.control.smc_irc import irc_law, irc_prepare, irc_spectral_radius
from exo_gym.physics.model import LegModel
from tests.control.handcalc import NOMINAL, TS, inputs, step, tau_eq


@pytest.mark.parametrize("method", ["zoh", "euler"])
def test_smc_irc_step_by_hand(method):
    q, dq, ref, e, de = inputs(2)
    g = IRCGains(wn=(40.0, 60.0, 80.0), zeta=(2.0, 3.0, 1.0))  # distinct per joint: indexing shows
    garr = g.to_array()
    mats = [irc_matrices(g.per_joint("wn")[j], g.per_joint("zeta")[j], TS, method) for j in range(3)]
    ad = np.array([m[0] for m in mats])
    bd = np.array([m[1] for m in mats])
    pre = np.zeros(fl.NPRE)
    irc_prepare(garr, TS, METHODS[method], pre)
    for j in range(3):  # prepare packs joint j's Ad00, Ad01, Ad10, Ad11, Bd0, Bd1
        np.testing.assert_array_equal(pre[6 * j:6 * j + 6], [*ad[j].ravel(), *bd[j]])
    x0 = np.array([[0.5, 10.0], [-0.7, 3.0], [0.2, -8.0]])  # (y, y') per joint
    cs = np.zeros(fl.NCTRL_STATE)
    cs[:6] = x0.ravel()                          # (y, y') of joint j at cs[2j], cs[2j + 1]
    tau, _, _, _ = step(irc_law, garr, q, dq, ref, cs, pre)
    lam, k, phi = (g.per_joint(n) for n in ("lam", "K", "phi"))
    w = k * np.clip((de + lam * e) / phi, -1, 1)
    # the torque carries y[k]; w[k] enters the filter state for the next step
    np.testing.assert_allclose(tau, tau_eq(LegModel(NOMINAL), q, dq, ref, lam, de) + x0[:, 0],
                               rtol=1e-12, atol=1e-12)
    for j in range(3):
        np.testing.assert_allclose(cs[2 * j:2 * j + 2], ad[j] @ x0[j] + bd[j] * w[j], rtol=1e-13, atol=1e-13)
    assert not cs[6:].any()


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
