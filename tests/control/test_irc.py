"""SMC + integral resonant control of the transmission: the inner loop's step against a hand
computation, the design rule, the reduction to the outer SMC with a rigid transmission, the
kernel against the plain-Python loop, and the refusal of an unstable inner-loop design."""

from __future__ import annotations

import math

import numpy as np
import pytest

import exo_gym as eg
from exo_gym import fields as fl
from exo_gym.control.irc import (
    DESIGN_TRANSMISSION,
    IRCInnerGains,
    check_irc_design,
    inner_loop_design,
    inner_loop_matrix,
    irc_inner_law,
    irc_parameters,
    transmission,
)
from exo_gym.control.registry import make_gains
from exo_gym.physics.model import LegModel
from exo_gym.sim.config import SimConfig
from exo_gym.sim.pyref import simulate_python
from exo_gym.sim.scenario import PRESETS
from tests.control.handcalc import NOMINAL, TS, inputs, step, tau_eq

KT, BT, JM = transmission(**DESIGN_TRANSMISSION)


def _ref8(ref, theta_m, dtheta_m, kt=KT, bt=BT, jm=JM):
    out = np.zeros((fl.NREF, 3))
    out[:3] = ref
    out[fl.R_THETA_M], out[fl.R_DTHETA_M] = theta_m, dtheta_m
    out[fl.R_KT], out[fl.R_BT], out[fl.R_JM] = kt, bt, jm
    return out


def test_irc_inner_loop_step_by_hand():
    q, dq, ref, e, de = inputs(5)
    g = IRCInnerGains(dfeed=(1.5, 2.0, 4.0), gamma=(0.5, 1.0, 2.0))    # distinct per joint
    theta_m = q + np.array([0.01, -0.02, 0.005])
    dtheta_m = dq + np.array([0.3, -0.1, 0.2])
    v0 = np.array([0.7, -0.4, 1.1])
    cs = np.zeros(fl.NCTRL_STATE)
    cs[:3] = v0
    tau, s, _, _ = step(irc_inner_law, g.to_array(), q, dq, _ref8(ref, theta_m, dtheta_m), cs,
                        np.zeros(fl.NPRE))
    lam, k, phi = (g.per_joint(n) for n in ("lam", "K", "phi"))
    tau_star = tau_eq(LegModel(NOMINAL), q, dq, ref, lam, de) + k * np.clip((de + lam * e) / phi, -1, 1)
    d, gm = g.per_joint("dfeed"), g.per_joint("gamma")
    w = np.sqrt(KT / JM)
    wz = w * np.sqrt(1 - 1 / d)
    big_gamma = gm * w * np.sqrt(w / wz) / d            # Gamma = gamma Gamma*, Preumont's optimum
    a = np.exp(-big_gamma * d * TS)
    tau_s = KT * (theta_m - q) + BT * (dtheta_m - dq)   # the collocated measurement
    v = a * v0 + (1 - a) * (tau_s - tau_star) / d
    np.testing.assert_allclose(cs[:3], v, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(tau, tau_star + v, rtol=1e-12, atol=1e-12)
    assert not cs[3:].any()


def test_rigid_transmission_row_turns_the_inner_loop_off():
    q, dq, ref, e, de = inputs(6)
    cs = np.zeros(fl.NCTRL_STATE)
    cs[:3] = 5.0
    tau, _, _, _ = step(irc_inner_law, IRCInnerGains().to_array(), q, dq,
                        _ref8(ref, q + 0.1, dq, kt=0.0, bt=0.0, jm=0.0), cs, np.zeros(fl.NPRE))
    lam, k, phi = (IRCInnerGains().per_joint(n) for n in ("lam", "K", "phi"))
    hand = tau_eq(LegModel(NOMINAL), q, dq, ref, lam, de) + k * np.clip((de + lam * e) / phi, -1, 1)
    np.testing.assert_allclose(tau, hand, rtol=1e-12, atol=1e-12)
    assert np.all(cs[:3] == 5.0)


@pytest.mark.parametrize("scenario", ["nominal", "realistic"])
def test_irc_with_rigid_transmission_equals_its_outer_smc_bit_for_bit(scenario):
    g = IRCInnerGains(lam=(50.0, 70.0, 40.0), K=(4.0, 7.0, 3.0), phi=0.03, dfeed=1.3, gamma=2.0)
    smc = make_gains("smc", {"lam": g.lam, "K": g.K, "phi": g.phi})
    seeds = [None] if scenario == "nominal" else [3, 4]
    runs = {}
    for ctrl, gains in (("irc", g), ("smc", smc)):
        cfg = SimConfig(controller=ctrl, scenario=scenario, duration=1.0)
        runs[ctrl] = [cfg.run(gains, seed=s) for s in seeds]
    for a, b in zip(runs["irc"], runs["smc"], strict=True):
        for name in ("q", "dq", "tau", "s"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        np.testing.assert_array_equal(a.metrics.chattering_index, b.metrics.chattering_index)


def test_kernel_equals_python_reference_step_by_step():
    py = simulate_python("irc", duration=0.4, initial_offset_deg=0.2)
    res = SimConfig(controller="irc", duration=0.4, initial_offset_deg=0.2).run()
    assert not res.failed and not py["failed"]
    np.testing.assert_allclose(res.q, py["q"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.tau, py["tau"], rtol=0, atol=1e-9 * np.abs(py["tau"]).max())
    np.testing.assert_allclose(res.s, py["s"], rtol=0, atol=1e-9 * np.abs(py["s"]).max())


def test_design_transmission_is_the_stress_preset():
    cfg = SimConfig(controller="irc", scenario="stress", duration=0.1)
    np.testing.assert_allclose(KT, cfg.cfg[fl.cfg_slice("kt")], rtol=1e-12)
    np.testing.assert_allclose(BT, cfg.cfg[fl.cfg_slice("bt")], rtol=1e-12)
    np.testing.assert_allclose(JM, cfg.cfg[fl.cfg_slice("jm")], rtol=1e-12)
    sc = PRESETS["stress"]
    assert DESIGN_TRANSMISSION["damping"] == sc.transmission_damping
    assert DESIGN_TRANSMISSION["resonance_hz"] == sc.resonance_hz
    assert DESIGN_TRANSMISSION["motor_inertia"] == sc.motor_inertia


def test_design_rule_values():
    p = irc_parameters(2.0, 1.0, KT[0], JM[0])
    w = math.sqrt(KT[0] / JM[0])
    assert p["D"] == -2.0
    assert p["wz"] == pytest.approx(w / math.sqrt(2))
    assert p["Gamma"] * 2.0 == pytest.approx(w * 2 ** 0.25)
    assert p["damping_locus_max"] == pytest.approx((math.sqrt(2) - 1) / 2)
    loops = inner_loop_design(IRCInnerGains(), TS)
    assert all(lp["spectral_radius"] < 1 for lp in loops)


def test_inner_loop_matrix_agrees_with_python_control():
    control = pytest.importorskip("control")
    d, gm, ts = 2.0, 1.0, TS
    kt, bt, jm = KT[0], BT[0], JM[0]
    p = irc_parameters(d, gm, kt, jm)
    plant = control.ss([[0.0, 1.0], [-kt / jm, -bt / jm]], [[0.0], [1.0 / jm]], [[kt, bt]], [[0.0]])
    pd = control.c2d(plant, ts, method="zoh")
    a = math.exp(-p["Gamma"] * d * ts)
    # v[k] = a v[k-1] + b (y[k] - r[k]): V(z) / E(z) = b z / (z - a); u = r + v, r = 0
    ctrl = control.tf([(1 - a) / d, 0.0], [1.0, -a], ts)
    closed = control.feedback(pd, ctrl, sign=+1)       # u = +C y
    want = np.sort_complex(control.poles(closed))
    got = np.sort_complex(np.linalg.eigvals(inner_loop_matrix(d, gm, kt, bt, jm, ts)))
    np.testing.assert_allclose(got, want, atol=1e-9)


def test_feedthrough_above_minus_dc_gain_is_refused():
    with pytest.raises(ValueError, match="dfeed > 1"):
        check_irc_design(IRCInnerGains(dfeed=0.9), TS)
    with pytest.raises(ValueError, match="dfeed > 1"):
        eg.simulate("irc", duration=0.1, dfeed=0.9)
    with pytest.raises(ValueError, match="dfeed > 1"):
        eg.simulate("irc", duration=0.1, dfeed=(2.0, 1.0, 2.0))


def test_unstable_sampled_inner_loop_is_refused():
    # forward-Euler integrator with a fast integral gain: the sampled loop leaves the unit circle
    g = IRCInnerGains(dfeed=2.0, gamma=8.0)
    assert max(lp["spectral_radius"] for lp in inner_loop_design(g, TS, method="euler")) >= 1.0
    with pytest.raises(ValueError, match="IRC inner loop unstable for joint 0.*spectral radius"):
        check_irc_design(g, TS, method="euler")
    with pytest.raises(ValueError, match="IRC inner loop unstable"):
        eg.simulate("irc", duration=0.1, irc_method="euler", dfeed=2.0, gamma=8.0)
    check_irc_design(g, TS, method="zoh")          # the exact integrator is stable there
    assert not eg.simulate("irc", duration=0.1, dfeed=2.0, gamma=8.0).failed


def test_euler_gain_box_stays_stable():
    from exo_gym.control.gainspace import GainSpace

    with pytest.raises(ValueError, match="bounds\\[gamma\\]"):
        GainSpace("irc", "dfeed,gamma", irc_method="euler", bounds={"gamma": (0.1, 10.0)})
    space = GainSpace("irc", "dfeed,gamma", irc_method="euler", bounds={"dfeed": (1.1, 20.0)})
    for corner in ([1, 1], [-1, 1], [1, -1], [-1, -1]):
        check_irc_design(space.to_gains(corner), TS, method="euler")


def test_euler_step_uses_the_forward_euler_integrator():
    from exo_gym.control.irc import irc_inner_prepare

    q, dq, ref, e, de = inputs(7)
    g = IRCInnerGains(gamma=0.5)
    pre = np.zeros(fl.NPRE)
    irc_inner_prepare(g.to_array(), TS, 1, pre)
    cs = np.zeros(fl.NCTRL_STATE)
    theta_m, dtheta_m = q + 0.01, dq
    tau, _, _, _ = step(irc_inner_law, g.to_array(), q, dq, _ref8(ref, theta_m, dtheta_m), cs, pre)
    lam, k, phi = (g.per_joint(n) for n in ("lam", "K", "phi"))
    tau_star = tau_eq(LegModel(NOMINAL), q, dq, ref, lam, de) + k * np.clip((de + lam * e) / phi, -1, 1)
    p = [irc_parameters(2.0, 0.5, KT[j], JM[j]) for j in range(3)]
    gd_ts = np.array([pj["Gamma"] * 2.0 * TS for pj in p])
    tau_s = KT * (theta_m - q) + BT * (dtheta_m - dq)
    np.testing.assert_allclose(cs[:3], gd_ts * (tau_s - tau_star) / 2.0, rtol=1e-12, atol=1e-12)


def _flex():
    from exo_gym.sim.scenario import Scenario

    return Scenario(name="flex", flexible=True, resonance_hz=23.0, motor_inertia=(0.02, 0.02, 0.01))


def test_inner_loop_state_resumes_and_batches_bit_for_bit():
    """On a flexible transmission the inner loop's state is live: a run resumed in pieces, and a
    batch, equal one run bit for bit."""
    cfg = SimConfig(controller="irc", duration=1.0, scenario=_flex(), initial_offset_deg=0.3)
    _, garr = cfg.gains_array()
    n = cfg.n_steps

    def run(stops):
        st, pv, exo, noise, _ = cfg.episode_inputs(None)
        rec = np.zeros((5, n, 3))
        for k_stop in stops:
            cfg.kernel.run_segment(st, k_stop, cfg.cfg, garr, pv, cfg.nom_vec, exo, noise, cfg.ref_args(),
                                   rec)
        return st, rec

    whole, rec_whole = run([n])
    parts, rec_parts = run([1, 137, 138, 400, n])
    assert whole[fl.S_CTRL:fl.S_CTRL + 3].any()          # v of the inner loop is not trivial
    assert np.array_equal(whole, parts) and np.array_equal(rec_whole, rec_parts)
    other = IRCInnerGains(dfeed=1.3, gamma=2.0).to_array()
    batch = cfg.run_batch(np.stack([garr, other]), seeds=[None, None], record=True)
    single = cfg.run(IRCInnerGains(dfeed=1.3, gamma=2.0))
    assert np.array_equal(batch.tau[1], single.tau) and np.array_equal(batch.q[1], single.q)


def test_inner_loop_damps_the_transmission_where_smc_alone_does_not():
    """With the 23 Hz transmission and no other disturbance, Table 3's SMC alone loses the link
    (tracking error bound) within 2 s; with the inner loop at its default design it tracks."""
    runs = {c: SimConfig(controller=c, duration=2.0, scenario=_flex()).run(record=False).metrics
            for c in ("smc", "irc")}
    assert runs["smc"].failed and runs["smc"].fail_reason == "tracking error bound exceeded"
    assert not runs["irc"].failed and np.all(runs["irc"].rmse_deg < 3.0)
