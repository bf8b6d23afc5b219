"""The plug-in API, through the adaptive SMC of examples/custom_controller.py.

A controller registered from outside the package must carry its own state through the
kernel (against a hand computation and the plain-Python reference loop), the batch path
(bit for bit) and the env's gain changes (the adapted gain is not reset).  The shell commands
the example prints must work when pasted, after a plug-in run of the same file.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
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
    """The example loaded as a plug-in (``exo-gym --plugin`` loads it so), then forgotten: the
    registry as the other tests expect it ("all" means the built-in controllers)."""
    from exo_gym.control import plugins, registry

    mod = plugins.load_file(PATH)
    yield mod
    registry._REGISTRY.pop(mod.NAME, None)
    sys.modules.pop(mod.__name__, None)
    plugins._FILES.pop(str(PATH), None)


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


def _python(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "MPLBACKEND": "Agg",
           "PYTHONPATH": os.pathsep.join([str(PATH.parents[1]), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=900)


@pytest.mark.slow
def test_the_printed_commands_work_when_pasted(tmp_path):
    """A plug-in run of (a copy of) the example first, leaving numba cache entries beside it, then
    the example as a script (which must not load them), then each command it printed, pasted in
    its working folder: they run, and the pasted tune finds the example's gains."""
    copy = tmp_path / PATH.name
    copy.write_text(PATH.read_text())
    first = _python(["-m", "exo_gym.cli", "--plugin", copy.name, "simulate", "--controller", "adaptive_smc",
                     "--duration", "0.2"], tmp_path)
    assert first.returncode == 0, first.stderr
    script = _python([copy.name, "--smoke", "--out", "example-tune"], tmp_path)
    assert script.returncode == 0, script.stderr[-3000:]
    out = script.stdout
    assert "Table 3" not in out and str(tmp_path) not in out     # no label it is not, no temp path
    commands = [ln.split("`")[1] for ln in out.splitlines() if ln.startswith("re-run: `")]
    commands += [ln.strip() for ln in out.splitlines() if ln.startswith("  exo-gym ")]
    assert len(commands) == 3 and all(c.startswith(f"exo-gym --plugin {copy.name} ") for c in commands)
    for c in commands:
        argv = shlex.split(c)
        p = _python(["-m", "exo_gym.cli", *argv[1:]], tmp_path)
        assert p.returncode == 0, f"{c}\n{p.stderr[-3000:]}"
    (rerun,) = (tmp_path / "runs").glob("tune-*/result.json")
    assert json.loads(rerun.read_text())["gains"] == \
        json.loads((tmp_path / "example-tune" / "result.json").read_text())["gains"]
