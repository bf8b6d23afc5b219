"""SMC + first-order low-pass filter: one step against a hand computation, the kernel against
the plain-Python loop, and the refusal of an unstable (Euler) filter."""

from __future__ import annotations

import math

import numpy as np
import pytest

import exo_gym as eg
from exo_gym import fields as fl
from exo_gym.control.gainspace import GainSpace
from exo_gym.control.registry import METHODS, get_controller
from exo_gym.control.smc_lpf import LPFGains, check_lpf_stable, lpf_law, lpf_pole, lpf_prepare
from exo_gym.physics.model import LegModel
from exo_gym.sim.config import SimConfig
from exo_gym.sim.pyref import simulate_python
from tests.control.handcalc import NOMINAL, TS, inputs, step, tau_eq


def _ref8(ref):
    out = np.zeros((fl.NREF, 3))
    out[:3] = ref
    return out


@pytest.mark.parametrize("method", ["zoh", "euler"])
def test_smc_lpf_step_by_hand(method):
    q, dq, ref, e, de = inputs(3)
    g = LPFGains(wc=(5.0, 10.0, 40.0), phi=(0.02, 0.03, 0.01))   # distinct per joint
    garr = g.to_array()
    pre = np.zeros(fl.NPRE)
    lpf_prepare(garr, TS, METHODS[method], pre)
    wc = g.per_joint("wc")
    a = np.exp(-wc * TS) if method == "zoh" else 1.0 - wc * TS
    np.testing.assert_allclose(pre[:3], a, rtol=1e-15)
    y0 = np.array([0.4, -1.2, 2.5])
    cs = np.zeros(fl.NCTRL_STATE)
    cs[:3] = y0
    tau, s, _, _ = step(lpf_law, garr, q, dq, _ref8(ref), cs, pre)
    lam, k, phi = (g.per_joint(n) for n in ("lam", "K", "phi"))
    w = k * np.clip((de + lam * e) / phi, -1, 1)
    # the torque carries y[k]; w[k] enters the filter for the next step
    np.testing.assert_allclose(tau, tau_eq(LegModel(NOMINAL), q, dq, ref, lam, de) + y0, rtol=1e-12,
                               atol=1e-12)
    np.testing.assert_allclose(cs[:3], a * y0 + (1 - a) * w, rtol=1e-13, atol=1e-13)
    assert not cs[3:].any()


def test_default_cutoff_is_the_dominant_pole_of_the_papers_filter():
    wn, zeta = 60.0, 3.0
    slow = -zeta * wn + wn * math.sqrt(zeta**2 - 1)      # the paper's filter's slow pole
    assert LPFGains().wc == pytest.approx(wn / (2 * zeta))
    assert abs(slow) == pytest.approx(LPFGains().wc, rel=0.04)


@pytest.mark.parametrize("kw", [{}, {"irc_method": "euler", "initial_offset_deg": 0.3},
                                {"reference": "sine"}])
def test_kernel_equals_python_reference_step_by_step(kw):
    py = simulate_python("smc_lpf", duration=0.4, **kw)
    res = SimConfig(controller="smc_lpf", duration=0.4, **kw).run()
    assert not res.failed and not py["failed"]
    np.testing.assert_allclose(res.q, py["q"], rtol=0, atol=1e-9)
    # the slow filter (10 rad/s) leaves the loop lightly damped inside the boundary layer, where
    # the gain K / phi = 250 Nm s/rad multiplies s: rounding differences of 1e-10 rad in q show
    # as ~1e-8 in s and tau (the paper's three pass at 1e-9; the q check above is the strict one)
    np.testing.assert_allclose(res.tau, py["tau"], rtol=0, atol=1e-8 * np.abs(py["tau"]).max())
    np.testing.assert_allclose(res.s, py["s"], rtol=0, atol=1e-7 * np.abs(py["s"]).max())
    np.testing.assert_allclose(res.metrics.chattering_index, py["chattering_index"], rtol=1e-7)


def test_unstable_euler_filter_is_refused_zoh_accepted():
    with pytest.raises(ValueError, match="unstable.*wc=1100"):
        check_lpf_stable(1100.0, 0.002, "euler")
    check_lpf_stable(1100.0, 0.002, "zoh")
    assert np.all(np.abs(lpf_pole(1e6, 0.002, "zoh")) < 1)
    with pytest.raises(ValueError, match="low-pass filter unstable"):
        eg.simulate("smc_lpf", duration=0.1, irc_method="euler", wc=1100.0)
    assert not eg.simulate("smc_lpf", duration=0.1, wc=1100.0).failed


def test_euler_gain_box_stays_stable():
    space = GainSpace("smc_lpf", "wc", dt=0.004, irc_method="euler")
    assert space.bounds["wc"][1] < 2 / 0.004
    get_controller("smc_lpf").validate(space.to_gains([1.0]), 0.004, "euler")
    with pytest.raises(ValueError, match="bounds\\[wc\\]"):
        GainSpace("smc_lpf", "wc", dt=0.004, irc_method="euler", bounds={"wc": (1.0, 600.0)})
