"""The plug-in API, through the adaptive SMC of examples/custom_controller.py.

A controller registered from outside the package must carry its own state through the
kernel (against a hand computation and the plain-Python reference loop), the batch path
(bit for bit) and the env's gain changes (the adapted gain is not reset).
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import exo_gym
from exo_gym import fields as fl
from exo_gym.control.registry import controller_names, get_controller
from exo_gym.sim.config import SimConfig
from exo_gym.sim.pyref import simulate_python

PATH = Path(__file__).resolve().parents[2] / "examples" / "custom_controller.py"


@pytest.fixture(scope="module")
def cc():
    if "custom_controller" not in sys.modules:
        spec = importlib.util.spec_from_file_location("custom_controller", PATH)
        mod = importlib.util.module_from_spec(spec)
        sys.modules["custom_controller"] = mod
        spec.loader.exec_module(mod)
    yield sys.modules["custom_controller"]
    # leave the registry as the other tests expect it: "all" means the built-in controllers
    from exo_gym.control import registry

    registry._REGISTRY.pop(sys.modules["custom_controller"].NAME, None)
    sys.modules.pop("custom_controller", None)


def test_registered_everywhere(cc):
    assert cc.NAME in controller_names()
    assert get_controller(cc.NAME) is cc.SPEC
    assert get_controller(cc.NAME).gain_names == ("lam", "K0", "phi", "gamma")


def test_one_step_by_hand(cc):
    """Step 0 from an offset start: tau = tau_eq + K0 sat(s/phi), then K1 = K0 + Ts gamma |s| (|s| > phi)."""
    cfg = SimConfig(controller=cc.NAME, duration=0.004, initial_offset_deg=2.0)
    g, garr = cfg.gains_array({"K0": 2.0, "gamma": 50.0, "phi": 0.01})
    smc = SimConfig(controller="smc", duration=0.004, initial_offset_deg=2.0)
    _, sarr = smc.gains_array({"K": 2.0, "phi": 0.01})
    st, pv, exo, noise, _ = cfg.episode_inputs(None)
    st_smc = st.copy()
    rec, rec_smc = np.zeros((5, 2, 3)), np.zeros((5, 2, 3))
    cfg.kernel.run_segment(st, 1, cfg.cfg, garr, pv, cfg.nom_vec, exo, noise, cfg.ref_args(), rec)
    smc.kernel.run_segment(st_smc, 1, smc.cfg, sarr, pv, smc.nom_vec, exo, noise, smc.ref_args(), rec_smc)
    # the first command equals the fixed-gain SMC's with K = K0
    np.testing.assert_array_equal(rec[3, 0], rec_smc[3, 0])
    s0 = rec[4, 0]
    assert np.all(np.abs(s0) > 0.01)            # outside the layer: K grows
    k1 = st[fl.S_CTRL:fl.S_CTRL + 3]
    np.testing.assert_allclose(k1, 2.0 + cfg.dt * 50.0 * np.abs(s0), rtol=1e-15)


def test_kernel_equals_python_reference(cc):
    kw = dict(duration=1.0, gains={"gamma": 50.0})
    ref = simulate_python(cc.NAME, **kw)
    res = exo_gym.simulate(cc.NAME, **kw)
    assert not ref["failed"] and not res.failed
    np.testing.assert_allclose(res.tau, ref["tau"], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(res.q, ref["q"], rtol=1e-9, atol=1e-12)


def test_batch_equals_single_bit_for_bit(cc):
    cfg = SimConfig(controller=cc.NAME, scenario="realistic", duration=1.0)
    gains = [cfg.gains_array({"gamma": g})[1] for g in (5.0, 20.0, 80.0)]
    batch = cfg.run_batch(np.stack(gains), [3, 4, 5])
    for i, (garr, seed) in enumerate(zip(gains, [3, 4, 5], strict=True)):
        single = cfg.run(get_controller(cc.NAME).gains.from_array(garr), seed=seed, record=False)
        np.testing.assert_array_equal(batch.metrics.rmse_deg[i], single.metrics.rmse_deg)
        np.testing.assert_array_equal(batch.metrics.chattering_index[i], single.metrics.chattering_index)


def test_env_gain_change_keeps_the_adapted_gain(cc):
    env = gym.make("exo_gym:ExoLeg-v0", controller=cc.NAME, mode="schedule", duration=1.0,
                   params="K0,gamma")
    env.reset(seed=0)
    env.step(np.zeros(2, np.float32))
    core = env.unwrapped.core
    k_before = core.states[0, fl.S_CTRL:fl.S_CTRL + 3].copy()
    env.step(np.array([-1.0, 0.0], np.float32))     # K0 to its lower bound (K's floor drops too)
    k_after = core.states[0, fl.S_CTRL:fl.S_CTRL + 3]
    k0_new = core.action_to_gains(np.array([-1.0, 0.0])).per_joint("K0")
    # K went on from where it was (the rate over one interval is small), not reset to the new K0
    assert np.all(np.abs(k_after - k_before) < 0.05)
    assert np.all(np.abs(k_after - k0_new) > 0.4)
    env.close()
