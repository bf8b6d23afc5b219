"""The scalar C yardstick is the kernel's loop: it agrees with ``run_segment`` on the same inputs.

Both loops do the same arithmetic in the same order with the same libm, but not bit for bit:
numba contracts a * b + c into FMAs and turns repeated divisions into reciprocal products
(``exo_gym._jit.FASTMATH``), the yardstick build does neither.  Measured here (gcc 12.2,
:data:`~benchmarks.c_yardstick.SCALAR_FLAGS`): realistic 10 s episodes agree to <= 5.4e-13 relative
in every accumulator and state field.  The nominal loop amplifies a rounding difference about
tenfold per 50 control steps (numba against itself with q0 moved by 1e-16 rad ends 1e-2 apart
after 10 s, as far as the C loop does), so nominal is compared over 0.3 s (150 steps, every
accumulator active), where it agrees to <= 1e-10.
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from benchmarks.c_yardstick import (
    SCALAR_FLAGS,
    Yardstick,
    bench_yardstick,
    build_yardstick,
    c_source,
    scalar_kernel_rate,
    yardstick_rate,
)
from exo_gym import fields as fl
from exo_gym.sim.config import SimConfig
from exo_gym.sim.scenario import Scenario

# every state field: the accumulators, the plant and controller state, the step and the failure
FIELDS = [f.name for f in fl.STATE_FIELDS]
ACCUMULATORS = [f.name for f in fl.STATE_FIELDS if f"A_{f.name.upper()}" in fl.CONSTANTS]
RTOL_REALISTIC = 2e-12      # measured <= 5.4e-13 over seeds 0-7
# measured <= 9.5e-11 (nominal, no initial offset: e = q_d - q is so small that its rounding is
# a large share of it; <= 2.5e-13 with an offset and <= 7.8e-14 realistic)
RTOL_SHORT = 1e-9


@pytest.fixture(scope="module")
def yard() -> Yardstick:
    y = build_yardstick()
    if y is None:
        pytest.skip("no C compiler")
    return y


def _kernel_state(sim: SimConfig, garr: np.ndarray, seed) -> np.ndarray:
    st, pv, exo, noise, _ = sim.episode_inputs(seed)
    sim.kernel.run_segment(st, sim.n_steps, sim.cfg, garr, pv, sim.nom_vec, exo, noise, sim.ref_args(),
                           np.zeros((5, 0, 3)))
    return st


def _worst(a: np.ndarray, b: np.ndarray) -> tuple[float, str]:
    """Largest relative difference over the state fields, and the field it is in.

    Accumulators (``A_*``) elementwise; the other fields (plant and filter states, the last e, de,
    s, which pass through zero) relative to the field's largest entry.
    """
    worst, where = 0.0, ""
    for name in FIELDS:
        u, v = np.atleast_1d(a[fl.state_slice(name)]), np.atleast_1d(b[fl.state_slice(name)])
        same = (u == v)                     # covers the +-inf that smin/smax start from
        scale = np.maximum(np.abs(u), np.abs(v))
        if name not in ACCUMULATORS:
            scale = np.full_like(scale, scale[np.isfinite(scale)].max(initial=0.0))
        r = np.where(same, 0.0, np.abs(u - v) / np.where(scale > 0, scale, 1.0))
        if r.max() > worst:
            worst, where = float(r.max()), name
    return worst, where


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_realistic_episode_agrees(yard, seed):
    sim = SimConfig(controller="smc_irc", scenario="realistic")
    garr = sim.gains_array()[1]
    ref = _kernel_state(sim, garr, seed)
    got = yard.run_episode(sim, garr, seed)
    assert ref[fl.S_K] == sim.n_steps and ref[fl.S_FAIL] == 0.0      # a whole episode was compared
    assert ref[fl.A_NHF] > 0 and np.all(np.isfinite(ref[fl.state_slice("smin")]))
    worst, where = _worst(ref, got)
    assert worst <= RTOL_REALISTIC, f"{where}: {worst:.2e}"


@pytest.mark.parametrize("scenario", ["nominal", "realistic"])
@pytest.mark.parametrize("offset", [0.0, 0.3])
def test_short_episode_agrees(yard, scenario, offset):
    # 0.3 s: the HF share and the last-second extremes count from step 0, and the nominal loop has
    # not yet amplified the FMA/reciprocal rounding differences
    sim = SimConfig(controller="smc_irc", scenario=scenario, duration=0.3, initial_offset_deg=offset)
    assert sim.cfg[fl.C_HF_START] == 0 and sim.cfg[fl.C_LAST_START] == 0
    garr = sim.gains_array()[1]
    for seed in (0, 1):
        worst, where = _worst(_kernel_state(sim, garr, seed), yard.run_episode(sim, garr, seed))
        assert worst <= RTOL_SHORT, f"{where}: {worst:.2e}"


def test_changed_gains_and_euler_filter_agree(yard):
    sim = SimConfig(controller="smc_irc", scenario="realistic", duration=2.0, irc_method="euler")
    garr = sim.gains_array(lam=(40.0, 50.0, 45.0), K=(4.0, 5.0, 3.0), wn=30.0, zeta=1.5)[1]
    worst, where = _worst(_kernel_state(sim, garr, 7), yard.run_episode(sim, garr, 7))
    assert worst <= RTOL_REALISTIC, f"{where}: {worst:.2e}"


@pytest.mark.parametrize("kind,channels,offset", [
    ("saturation", {"torque_limit": (8.0, 8.0, 8.0)}, 2.0),
    ("tracking", {"error_bound_deg": 0.5, "actuator_bandwidth_hz": (5.0, 5.0, 5.0)}, 0.0),
    ("dead band", {"torque_deadband": (0.5, 0.3, 0.2), "hri_stiffness": (5.0, 3.0, 2.0)}, 2.0),
])
def test_failures_and_channels_agree(yard, kind, channels, offset):
    # the failures happen mid-episode (0.37 s and 0.09 s here), after many steps were accumulated
    sim = SimConfig(controller="smc_irc", scenario=Scenario(**channels), duration=1.0,
                    initial_offset_deg=offset)
    garr = sim.gains_array()[1]
    ref = _kernel_state(sim, garr, None)
    got = yard.run_episode(sim, garr, None)
    if kind != "dead band":
        assert ref[fl.S_FAIL] == {"saturation": 3.0, "tracking": 2.0}[kind] and ref[fl.S_K] > 20
    assert (got[fl.S_FAIL], got[fl.S_FAIL_T], got[fl.S_K]) == (ref[fl.S_FAIL], ref[fl.S_FAIL_T], ref[fl.S_K])
    worst, where = _worst(ref, got)
    assert worst <= RTOL_SHORT, f"{where}: {worst:.2e}"


def test_a_wrong_loop_would_be_caught(yard):
    # the comparison has teeth: an input the yardstick is not given (the plant's Coulomb friction
    # zeroed) moves the realistic metrics far beyond the tolerance
    sim = SimConfig(controller="smc_irc", scenario="realistic", duration=1.0)
    garr = sim.gains_array()[1]
    inp = yard.inputs(sim, garr, 0)
    inp.arrays[2][17:20] = 0.0       # plant vector: P_FC
    st = inp.state0.copy()
    yard.run(st, inp)
    assert _worst(_kernel_state(sim, garr, 0), st)[0] > 1e3 * RTOL_SHORT


def test_out_of_scope_is_refused(yard):
    garr = SimConfig(controller="smc").gains_array()[1]
    with pytest.raises(ValueError, match="smc_irc"):
        yard.run_episode(SimConfig(controller="smc"), garr, None)
    flex = SimConfig(controller="smc_irc", scenario=Scenario(flexible=True), substeps=8)
    with pytest.raises(ValueError, match="rigid"):
        yard.run_episode(flex, flex.gains_array()[1], None)


def test_no_compiler_gives_none(monkeypatch):
    import exo_gym.export.c as export_c

    monkeypatch.setattr(export_c, "find_compiler", lambda: None)
    assert build_yardstick() is None
    assert bench_yardstick() == {"available": False}


def test_source_carries_the_field_offsets():
    src = c_source()
    assert f"#define S_X {fl.S_X}\n" in src and f"#define A_TM2 {fl.A_TM2}\n" in src
    assert f"#define NCTRL_STATE {fl.NCTRL_STATE}\n" in src


@pytest.mark.skipif(shutil.which("objdump") is None, reason="no objdump")
def test_yardstick_build_is_scalar(yard):
    # packed double arithmetic (addpd, mulpd, vfmadd...pd) would mean SIMD; scalar is *sd.  A plain
    # gcc 12 -O2 build has 20 packed ops here (its cheap vectoriser), -O3 -march=native 5
    assert yard.flags == SCALAR_FLAGS
    asm = subprocess.run(["objdump", "-d", str(yard.library)], capture_output=True, text=True).stdout
    # the whole library: the static helpers the compiler did not inline sit beside exo_yard_run
    assert "<exo_yard_run>:" in asm
    ops = [ln.split("\t")[2].split()[0] for ln in asm.splitlines() if ln.count("\t") >= 2]
    arith = ("add", "sub", "mul", "div", "vfmadd", "vfmsub", "vfnmadd")
    packed = [op for op in ops if op.endswith("pd") and op.lstrip("v").startswith(arith)]
    scalar = [op for op in ops if op.endswith("sd") and op.lstrip("v").startswith(arith)]
    assert scalar and not packed, packed[:10]


def test_rates_are_measured_on_prebuilt_inputs(yard):
    sim = SimConfig(controller="smc_irc", scenario="realistic", duration=0.2)
    c = yardstick_rate(sim, episodes=2, repeats=1, yardstick=yard)
    k = scalar_kernel_rate(sim, episodes=2, repeats=1, yardstick=yard)
    assert np.isfinite(c) and c > 0 and np.isfinite(k) and k > 0


def test_bench_reports_extra_runners_against_the_yardstick(yard):
    def make(sim, garr):
        # an extra runner: the scalar kernel again, through the public setup/go protocol
        st0, pv, exo, noise, _ = sim.episode_inputs(0)

        def setup():
            st = st0.copy()

            def go():
                sim.kernel.run_segment(st, sim.n_steps, sim.cfg, garr, pv, sim.nom_vec, exo, noise,
                                       sim.ref_args(), np.zeros((5, 0, 3)))
                return st[fl.S_K]
            return go
        return setup

    out = bench_yardstick(episodes=1, repeats=1, scenarios=("realistic",), rates={"again": make})
    row = out["realistic"]
    assert out["available"] and out["flags"] == " ".join(SCALAR_FLAGS)
    assert row["control_steps"] == 5000 and row["substeps"] == 4
    for key in ("c_steps_per_s", "kernel_steps_per_s", "kernel_over_c", "again_steps_per_s", "again_over_c"):
        assert np.isfinite(row[key]) and row[key] > 0
