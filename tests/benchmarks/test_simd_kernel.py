"""The SIMD batch kernel (benchmarks/simd/kernel_lanes.py) against the per-episode kernel.

The two do the same arithmetic up to the rounding of sin/cos/tanh (exo_gym.physics.vecmath,
a few ulp) and to which multiply-adds LLVM fuses.  How far that carries depends on the
episode: on ``realistic`` (sensor noise, quantisation, actuator lag) a 10 s episode stays
within about 1e-12 relative in every metric; the nominal Table 3 closed loop is chaotic
(a 1e-16 change of the initial angle moves its 10 s RMSE by about 1e-2), so there the bound
holds on short episodes only.  The bounds below are stated once and measured here.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from benchmarks import simd
from benchmarks.simd import lanes_inputs, lanes_kernel, lanes_kernel_for, lanes_states
from exo_gym import fields as fl
from exo_gym.sim.config import SimConfig
from tests.timing import baseline

#: the checkout: the child process imports ``benchmarks`` from it
ROOT = Path(__file__).resolve().parents[2]

#: Relative agreement of every metric, realistic 10 s episodes (measured: <= 2.1e-12 on max|e| with ST-SMC,
#: <= 9.2e-13 with SMC + IRC, <= 3e-13 on RMSE, <= 1.2e-15 on the torque metrics).
REALISTIC_BOUND = 5e-12
#: Short nominal episodes: e = q_d - q is tiny there, so its rounding is a large share of it.
SHORT_BOUND = 1e-9

#: SIMD compiles (a minute or more per controller): the slow tier
pytestmark = pytest.mark.slow

METRICS = ("rmse_deg", "chattering_index", "control_energy", "ci_per_s", "hf_share", "s_p2p",
           "max_error_deg", "max_torque")


def _both(sim: SimConfig, garrs: np.ndarray, seeds) -> tuple:
    """(per-episode kernel states, SIMD kernel states) of the same batch."""
    states, plant, nom, exo, noise, _ = sim.batch_inputs(seeds)
    ref = states.copy()
    rec = np.zeros((len(seeds), 5, 0, 3))
    sim.kernel.run_batch(ref, sim.n_steps, sim.cfg, garrs, plant, nom, exo, noise, sim.ref_args(), rec)
    lanes = lanes_kernel_for(sim.spec)
    args = lanes_inputs(lanes, states, garrs, plant, nom, exo, noise)
    lanes.run_lanes(args[0], sim.n_steps, sim.cfg, *args[1:], sim.ref_args())
    return ref, lanes_states(args[0], len(seeds))


def _rel(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = np.abs(a - b) / np.maximum(np.abs(a), 1e-300)
    d[a == b] = 0.0
    return float(d.max())


def _spread_gains(sim: SimConfig, b: int) -> np.ndarray:
    _, g = sim.gains_array()
    garrs = np.repeat(g[None], b, 0)
    garrs[:, 0, :] *= (1.0 + 0.1 * np.linspace(-1.0, 1.0, b))[:, None]   # Lambda +-10 %: lanes differ
    return garrs


@pytest.mark.parametrize("controller", ["smc", "smc_irc", "stsmc"])
def test_realistic_episodes_agree_with_the_per_episode_kernel(controller):
    sim = SimConfig(controller=controller, scenario="realistic")
    seeds = list(range(40))          # not a multiple of the 32 lanes: the padding is dropped
    garrs = _spread_gains(sim, len(seeds))
    ref, got = _both(sim, garrs, seeds)
    from exo_gym.sim.metrics import from_states

    m0, m1 = from_states(ref, sim.dt), from_states(got, sim.dt)
    assert np.array_equal(m0.failed, m1.failed) and np.array_equal(m0.steps, m1.steps)
    for name in METRICS:
        assert _rel(getattr(m0, name), getattr(m1, name)) < REALISTIC_BOUND, name


@pytest.mark.parametrize("scenario,offset", [("nominal", 0.3), ("realistic", 0.0)])
def test_every_state_field_agrees_on_short_episodes(scenario, offset):
    # 0.3 s: the high-frequency and last-second windows start at step 0, so every accumulator runs
    sim = SimConfig(controller="smc_irc", scenario=scenario, duration=0.3, initial_offset_deg=offset)
    seeds = list(range(8))
    ref, got = _both(sim, _spread_gains(sim, 8), seeds)
    for f in fl.STATE_FIELDS:
        sl = fl.state_slice(f.name)
        a, b = ref[:, sl], got[:, sl]
        scale = np.maximum(np.abs(a).max(axis=0, keepdims=True), 1e-300)
        assert np.max(np.abs(a - b) / scale) < SHORT_BOUND, f.name


def test_failures_have_the_same_reason_step_and_time():
    # a torque limit far below what the gains ask for (reason 3), and a tight error bound (reason 2)
    sim = SimConfig(controller="smc", scenario="realistic", duration=2.0)
    garrs = _spread_gains(sim, 16)
    garrs[8:, 1, :] *= 40.0               # large K: saturation for half the batch
    cfg = sim.cfg.copy()
    cfg[fl.C_TAU_MAX:fl.C_TAU_MAX + 3] = 6.0
    cfg[fl.C_ERR_BOUND] = np.deg2rad(0.5)
    sim.__dict__["cfg"] = cfg
    ref, got = _both(sim, garrs, list(range(16)))
    assert np.any(ref[:, fl.S_FAIL] != 0)
    for name in ("fail", "k", "fail_t"):
        i = fl.offset("state", name)
        assert np.array_equal(ref[:, i], got[:, i]), name


def test_a_blown_up_episode_fails_as_non_finite_and_the_others_run_on():
    sim = SimConfig(controller="smc", scenario="nominal", duration=0.5)
    garrs = _spread_gains(sim, 32)
    garrs[3, 2, :] = 1e-300               # phi -> 0: K sat(s / phi) with s / phi overflowing is fine...
    garrs[5, 1, :] = 1e300                # ...but K = 1e300 sends a huge torque: reason 1
    ref, got = _both(sim, garrs, list(range(32)))
    assert ref[5, fl.S_FAIL] == got[5, fl.S_FAIL] == 1.0
    assert ref[5, fl.S_K] == got[5, fl.S_K]
    alive = got[:, fl.S_FAIL] == 0
    assert alive.sum() >= 30 and np.all(got[alive, fl.S_K] == sim.n_steps)
    assert np.all(np.isfinite(got[:, fl.A_E2:fl.A_E2 + 3]))


def test_an_episode_does_not_depend_on_the_rest_of_its_batch():
    sim = SimConfig(controller="smc_irc", scenario="realistic", duration=1.0)
    garrs = _spread_gains(sim, 45)
    seeds = list(range(45))
    _, whole = _both(sim, garrs, seeds)
    _, part = _both(sim, garrs[7:12], seeds[7:12])
    assert np.array_equal(whole[7:12], part)   # same lane arithmetic: bit for bit


def test_run_batch_uses_the_simd_kernel_where_it_applies(monkeypatch):
    sim = SimConfig(controller="smc_irc", scenario="realistic", duration=0.2)
    assert not hasattr(sim, "lanes_kernel")           # the package's batches: the per-episode kernel
    garrs = _spread_gains(sim, 10)
    per_episode = sim.run_batch(garrs, list(range(10))).metrics
    monkeypatch.setenv("EXO_GYM_BATCH_KERNEL", "simd")  # the old opt-in: no longer read by the package
    still = sim.run_batch(garrs, list(range(10))).metrics
    for name in METRICS:
        assert np.array_equal(getattr(per_episode, name), getattr(still, name)), name
    assert lanes_kernel(sim) is not None
    assert lanes_kernel(SimConfig(controller="smc_irc", scenario="stress")) is None   # flexible
    assert lanes_kernel(SimConfig(controller="ctc")) is None                          # no lanes law
    simd_m = simd.run_batch(sim, garrs, list(range(10))).metrics
    for name in METRICS:
        assert _rel(getattr(per_episode, name), getattr(simd_m, name)) < REALISTIC_BOUND, name
    recorded = simd.run_batch(sim, garrs[:2], [0, 1], record=True)   # recording: per-episode kernel
    assert recorded.q.shape == (2, sim.n_steps, 3)


def test_the_loop_over_episodes_compiles_to_packed_vector_instructions(tmp_path):
    # numba shows no assembly for cached code: compile afresh in a child process
    code = textwrap.dedent("""
        import re, numpy as np
        from exo_gym.sim.config import SimConfig
        from benchmarks.simd import lanes_inputs, lanes_kernel_for
        sim = SimConfig(controller="smc_irc", scenario="realistic", duration=0.01)
        lanes = lanes_kernel_for(sim.spec)
        st, pl, nom, exo, noise, _ = sim.batch_inputs(list(range(4)))
        g = np.repeat(sim.gains_array()[1][None], 4, 0)
        a = lanes_inputs(lanes, st, g, pl, nom, exo, noise)
        pre = np.zeros((24, lanes.LANES))
        lanes._lanes(a[0][0], 1, sim.cfg, a[1][0], a[2][0], a[3][0], a[4][0], a[5][0], a[6], a[7],
                     sim.ref_args(), pre)
        asm = lanes._lanes.inspect_asm(lanes._lanes.signatures[0])
        packed = len(re.findall(r"\\bv\\w+pd\\s[^\\n]*[yz]mm", asm))
        print("PACKED", packed)
    """)
    env = dict(os.environ, EXO_GYM_KERNEL_DIR=str(tmp_path), EXO_GYM_QUIET_COMPILE="1",
               PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    # a hang guard: 900 s on an idle machine, stretched on a loaded one (tests/timing.py)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=baseline().guard(900))
    assert out.returncode == 0, out.stderr[-2000:]
    packed = int(out.stdout.split("PACKED")[1])
    # measured: about 2,700 packed zmm instructions (AVX-512); a scalar build has none
    assert packed > 1000, out.stdout


def test_lanes_kernel_is_none_for_a_controller_without_a_lanes_law():
    assert lanes_kernel_for("irc") is None
