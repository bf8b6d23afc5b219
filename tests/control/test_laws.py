"""The SMC and ST-SMC laws against a numpy hand computation, and each kernel against its law.

The laws are called as the kernel calls them,
``law(gains, nom, qm, dqm, ref, cs, pre, ts, tau, s, e, de)``, with the gain array in
the controller's own row order (the SMC + IRC law: ``test_smc_irc.py``).  Then one
kernel step per controller checks that the
kernel :func:`exo_gym.sim.compiled.kernel_for` generated inlines that controller's law
(and no other) and carries its state in ``state[S_CTRL:]``.
"""

from __future__ import annotations

import numpy as np
import pytest

from exo_gym import fields as fl
from exo_gym.control import SMCGains, STSMCGains, irc_matrices
from exo_gym.control.registry import get_controller
from exo_gym.control.smc import smc_law
from exo_gym.control.stsmc import stsmc_law
from exo_gym.physics.model import LegModel
from exo_gym.sim.compiled import kernel_for
from exo_gym.sim.config import SimConfig
from tests.control.handcalc import NOMINAL, TS, inputs, step, tau_eq


def test_smc_step_by_hand():
    q, dq, ref, e, de = inputs(0)
    g = SMCGains(phi=(0.02, 0.03, 0.01))
    garr = g.to_array()
    tau, s, e_out, de_out = step(smc_law, garr, q, dq, ref, np.zeros(fl.NCTRL_STATE), np.zeros(fl.NPRE))
    lam, k, phi = (g.per_joint(n) for n in ("lam", "K", "phi"))
    s_hand = de + lam * e
    np.testing.assert_allclose(s, s_hand, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(e_out, e, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(de_out, de, rtol=1e-10, atol=1e-13)
    sat = np.clip(s_hand / phi, -1, 1)
    assert sat[0] == 1.0 and -1 < sat[1] < 0 and sat[2] == -1.0  # all three regimes exercised
    np.testing.assert_allclose(tau, tau_eq(LegModel(NOMINAL), q, dq, ref, lam, de) + k * sat,
                               rtol=1e-12, atol=1e-12)


def test_stsmc_step_by_hand():
    q, dq, ref, e, de = inputs(1)
    g = STSMCGains()
    v0 = np.array([0.3, -0.2, 0.1])
    cs = np.zeros(fl.NCTRL_STATE)
    cs[:3] = v0                                  # stsmc keeps v in cs[0:3]
    tau, s, _, _ = step(stsmc_law, g.to_array(), q, dq, ref, cs, np.zeros(fl.NPRE))
    lam, k1, k2 = (g.per_joint(n) for n in ("lam", "k1", "k2"))
    s_hand = de + lam * e
    u = k1 * np.sqrt(np.abs(s_hand)) * np.sign(s_hand) + v0  # uses v[k], not v[k+1]
    np.testing.assert_allclose(tau, tau_eq(LegModel(NOMINAL), q, dq, ref, lam, de) + u,
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(cs[:3], v0 + TS * k2 * np.sign(s_hand), rtol=1e-14, atol=1e-15)
    assert not cs[3:].any()                      # the rest of the controller block is untouched


def _hand_first_step(controller, g, s):
    """(switching part of tau[0], controller state after step 0) from a zero controller state."""
    cs = np.zeros(fl.NCTRL_STATE)
    if controller == "smc":
        return g.per_joint("K") * np.clip(s / g.per_joint("phi"), -1, 1), cs
    if controller == "stsmc":
        cs[:3] = TS * g.per_joint("k2") * np.sign(s)
        return g.per_joint("k1") * np.sqrt(np.abs(s)) * np.sign(s), cs
    w = g.per_joint("K") * np.clip(s / g.per_joint("phi"), -1, 1)
    for j in range(3):
        _, bd = irc_matrices(g.per_joint("wn")[j], g.per_joint("zeta")[j], TS)
        cs[2 * j:2 * j + 2] = bd * w[j]         # y[0] = 0: the torque has no switching part yet
    return np.zeros(3), cs


@pytest.mark.parametrize("controller", ["smc", "stsmc", "smc_irc"])
def test_each_kernel_inlines_its_own_law(controller):
    """One kernel step from an offset start equals that controller's law, worked by hand."""
    cfg = SimConfig(controller=controller, duration=0.01, initial_offset_deg=(0.3, -0.2, 0.05))
    kernel = kernel_for(controller)
    assert kernel is cfg.kernel and kernel.CONTROLLER == controller
    g, garr = cfg.gains_array()
    st, pv, exo, noise, _ = cfg.episode_inputs(None)
    q, dq = st[fl.S_X:fl.S_X + 3].copy(), st[fl.S_X + 3:fl.S_X + 6].copy()
    rec = np.zeros((5, cfg.n_steps, 3))
    kernel.run_segment(st, 1, cfg.cfg, garr, pv, cfg.nom_vec, exo, noise, cfg.ref_args(), rec)
    assert st[fl.S_K] == 1 and st[fl.S_FAIL] == 0
    qd, dqd, ddqd = (a[0] for a in cfg.ref.evaluate(0.0))
    lam = g.per_joint("lam")
    e, de = qd - q, dqd - dq
    s = de + lam * e
    assert np.all(np.abs(s) > 1e-3)              # a start off the reference: the law has work to do
    switching, cs = _hand_first_step(controller, g, s)
    eq = tau_eq(LegModel(cfg.nominal_params), q, dq, np.stack([qd, dqd, ddqd]), lam, de)
    np.testing.assert_allclose(rec[4, 0], s, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(rec[3, 0], eq + switching, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(st[fl.S_CTRL:fl.S_CTRL + fl.NCTRL_STATE], cs, rtol=1e-10, atol=1e-14)
    width = get_controller(controller).state_width
    assert not st[fl.S_CTRL + width:fl.S_CTRL + fl.NCTRL_STATE].any()


def test_kernels_are_one_per_controller():
    kernels = {c: kernel_for(c) for c in ("smc", "stsmc", "smc_irc")}
    assert len({id(k) for k in kernels.values()}) == 3
    assert all(kernel_for(c) is k for c, k in kernels.items())   # generated once, then cached
