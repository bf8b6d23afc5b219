"""Computed-torque PD: one step against a hand computation and the kernel against the
plain-Python loop."""

from __future__ import annotations

import numpy as np
import pytest

from exo_gym import fields as fl
from exo_gym.control.ctc import CTCGains, ctc_law
from exo_gym.physics.model import LegModel, LegParams
from exo_gym.sim.config import SimConfig
from exo_gym.sim.pyref import simulate_python
from tests.control.handcalc import NOMINAL, inputs, step


def test_ctc_step_by_hand():
    q, dq, ref, e, de = inputs(4)
    g = CTCGains(kp=(400.0, 900.0, 2500.0), kd=(40.0, 60.0, 100.0))
    ref8 = np.zeros((fl.NREF, 3))
    ref8[:3] = ref
    cs = np.zeros(fl.NCTRL_STATE)
    tau, s, e_out, de_out = step(ctc_law, g.to_array(), q, dq, ref8, cs, np.zeros(fl.NPRE))
    kp, kd = g.per_joint("kp"), g.per_joint("kd")
    model = LegModel(NOMINAL)
    hand = (model.mass_matrix(q) @ (ref[2] + kd * de + kp * e) + model.coriolis_matrix(q, dq) @ dq
            + model.gravity(q) + model.friction(dq))
    np.testing.assert_allclose(tau, hand, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(e_out, e, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(de_out, de, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(s, de + kp / kd * e, rtol=1e-12, atol=1e-13)
    assert not cs.any()


def test_defaults_are_critically_damped_at_half_of_table3_lam():
    g = CTCGains()
    lam = np.array([60.0, 65.0, 50.0])
    np.testing.assert_allclose(g.per_joint("kd"), 2 * (lam / 2))
    np.testing.assert_allclose(g.per_joint("kp"), (lam / 2) ** 2)


@pytest.mark.parametrize("kw", [{}, {"initial_offset_deg": (0.2, -0.3, 0.1)},
                                {"plant": LegParams().with_payload(0.5)}])
def test_kernel_equals_python_reference_step_by_step(kw):
    py = simulate_python("ctc", duration=0.4, **kw)
    res = SimConfig(controller="ctc", duration=0.4, **kw).run()
    assert not res.failed and not py["failed"]
    np.testing.assert_allclose(res.q, py["q"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.dq, py["dq"], rtol=0, atol=1e-9 * np.abs(py["dq"]).max())
    np.testing.assert_allclose(res.tau, py["tau"], rtol=0, atol=1e-9 * np.abs(py["tau"]).max())
    np.testing.assert_allclose(res.s, py["s"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.metrics.control_energy, py["control_energy"], rtol=1e-9)
