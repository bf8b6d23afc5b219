"""The compiled closed loop against the plain-Python reference, and its own consistency."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from exo_gym import fields as fl
from exo_gym.control import CONTROLLERS
from exo_gym.control.registry import get_controller
from exo_gym.physics.model import LegParams
from exo_gym.physics.reference import FourierGait, TabulatedReference
from exo_gym.sim.config import SimConfig
from exo_gym.sim.metrics import Metrics
from exo_gym.sim.pyref import simulate_python
from exo_gym.sim.scenario import Scenario

DURATION = 0.4

CASES = {
    "smc": ("smc", {}),
    "stsmc": ("stsmc", {}),
    "stsmc-offset": ("stsmc", {"initial_offset_deg": (0.2, -0.3, 0.1)}),
    "smc_irc": ("smc_irc", {}),
    "smc_irc-plant_payload": ("smc_irc", {"plant": LegParams().with_payload(0.5)}),
    "smc-friction": ("smc", {"plant": LegParams(fv=(0.3, 0.2, 0.1), fc=(0.2, 0.1, 0.05)),
                             "nominal": LegParams(fv=(0.3, 0.2, 0.1), fc=(0.2, 0.1, 0.05))}),
    "stsmc-sine": ("stsmc", {"reference": "sine", "initial_offset_deg": 0.2}),
    "smc_irc-euler-offset": ("smc_irc", {"irc_method": "euler", "initial_offset_deg": 0.5}),
}


def _tabulated():
    phase = np.linspace(0.0, 1.0, 20, endpoint=False)
    return TabulatedReference(phase, np.degrees(FourierGait(1.0).evaluate(phase)[0]), gait_period=2.0)


@pytest.mark.parametrize("case", list(CASES) + ["smc-tabulated"])
def test_kernel_equals_python_reference_step_by_step(case):
    controller, kw = CASES.get(case, ("smc", {"reference": _tabulated()}))
    py = simulate_python(controller, duration=DURATION, **kw)
    res = SimConfig(controller=controller, duration=DURATION, **kw).run()
    assert not res.failed and not py["failed"]
    assert res.q.shape == py["q"].shape == (200, 3)
    tau_scale = np.abs(py["tau"]).max()
    np.testing.assert_allclose(res.q, py["q"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.dq, py["dq"], rtol=0, atol=1e-9 * np.abs(py["dq"]).max())
    np.testing.assert_allclose(res.q_d, py["q_d"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.tau, py["tau"], rtol=0, atol=1e-9 * tau_scale)
    np.testing.assert_allclose(res.s, py["s"], rtol=0, atol=1e-9 * np.abs(py["s"]).max())
    m = res.metrics
    np.testing.assert_allclose(m.rmse_deg, py["rmse_deg"], rtol=1e-7)
    np.testing.assert_allclose(m.chattering_index, py["chattering_index"], rtol=1e-7)
    np.testing.assert_allclose(m.control_energy, py["control_energy"], rtol=1e-9)


@pytest.mark.parametrize("reference", ["fourier", "sine", "tabulated"])
@pytest.mark.parametrize("controller", list(CONTROLLERS))
def test_default_start_is_exactly_on_the_reference(controller, reference):
    """s[0] = 0 exactly, as the kernel sees q_d(0): ST-SMC's first sign(s) must not be rounding noise."""
    ref = _tabulated() if reference == "tabulated" else reference
    res = SimConfig(controller=controller, reference=ref, duration=0.01).run()
    assert np.array_equal(res.s[0], np.zeros(3))
    assert np.array_equal(res.q[0], res.q_d[0])


def _assert_metrics_identical(a: Metrics, b: Metrics) -> None:
    for f in dataclasses.fields(Metrics):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, (list, str)):
            assert x == y, f.name
        else:
            assert np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True), f.name


# per gain: factors on the Table 3 value for a scaled and a detuned set
SCALED = {"lam": 1.2, "K": 0.8, "phi": 1.1, "k1": 0.9, "k2": 1.3, "wn": 0.7, "zeta": 1.0,
          "wc": 0.8, "dfeed": 1.2, "gamma": 0.7, "kp": 1.3, "kd": 0.9}
DETUNED = {"lam": 0.5, "K": 1.5, "phi": 2.0, "k1": 1.0, "k2": 1.0, "wn": 1.5, "zeta": 0.5,
           "wc": 3.0, "dfeed": 0.6, "gamma": 2.0, "kp": 0.5, "kd": 1.5}


def _gain_sets(controller):
    gains = get_controller(controller).gains
    base = gains().to_array()
    out = [base]
    for factors in (SCALED, DETUNED):
        arr = base.copy()
        for name in gains.gain_names():
            arr[gains.row(name)] *= factors[name]
        out.append(arr)
    return np.stack(out)


@pytest.mark.parametrize("controller", list(CONTROLLERS))
def test_batch_equals_single_runs_bit_for_bit(controller):
    cfg = SimConfig(controller=controller, duration=1.5, initial_offset_deg=(0.5, -0.5, 0.2))
    garr = _gain_sets(controller)
    batch = cfg.run_batch(garr, seeds=[None] * len(garr), record=True)
    for i, g in enumerate(garr):
        single = cfg.run(get_controller(controller).gains.from_array(g))
        _assert_metrics_identical(batch.metrics[i], single.metrics)
        assert np.array_equal(batch.q[i], single.q)
        assert np.array_equal(batch.tau[i], single.tau)
        assert np.array_equal(batch.s[i], single.s)


@pytest.mark.parametrize("controller", ["smc_irc", "stsmc"])
def test_every_way_of_running_a_batch_gives_the_same_bits(controller, monkeypatch):
    """run_batch and run_batch_rows on one thread, on the calling thread alone with two threads
    (a short call), and by numba's prange loop on two threads (a long call: the kernel's
    PARALLEL_MIN_STEPS decides) end in the same states bit for bit, on a realistic scenario with a
    failing row and rows out of step."""
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("needs two numba threads")
    cfg = SimConfig(controller=controller, scenario="realistic", duration=0.6)
    kn = cfg.kernel
    seeds = list(range(6))
    garr = np.stack([cfg.gains_array()[1]] * 6)
    garr[4] *= 1e6                                          # this row blows up and fails
    inputs = cfg.batch_inputs(seeds)[:5]
    stops = np.array([cfg.n_steps, 120, 1, 0, cfg.n_steps, 299], dtype=np.int64)   # row 3 stays put

    def run(entry, stop):
        states, plant, nom, exo, noise = (a.copy() for a in inputs)
        rec = np.zeros((6, 5, 0, 3))
        entry(states, stop, cfg.cfg, garr, plant, nom, exo, noise, cfg.ref_args(), rec)
        return states

    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        want = (run(kn.run_batch, cfg.n_steps), run(kn.run_batch_rows, stops))
        assert want[0][4, fl.S_FAIL] != 0 and want[0][0, fl.S_FAIL] == 0
        numba.set_num_threads(2)
        for threshold in (10**12, 0, 1):          # the calling thread; prange; prange
            monkeypatch.setattr(kn, "PARALLEL_MIN_STEPS", threshold)
            got = (run(kn.run_batch, cfg.n_steps), run(kn.run_batch_rows, stops))
            for w, g in zip(want, got, strict=True):
                assert w.tobytes() == g.tobytes(), threshold
    finally:
        numba.set_num_threads(before)
    assert np.array_equal(want[1][:, fl.S_K], np.minimum(stops, [cfg.n_steps, 120, 1, 0, 0, 299])
                          + np.array([0, 0, 0, 0, want[1][4, fl.S_K], 0]))


@pytest.mark.parametrize("controller", list(CONTROLLERS))
def test_resumed_run_equals_one_run_bit_for_bit(controller):
    # irc's inner loop acts only on a flexible transmission: resume it there
    scenario = Scenario(name="flex", flexible=True, resonance_hz=23.0) if controller == "irc" else "nominal"
    cfg = SimConfig(controller=controller, duration=1.5, scenario=scenario)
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
    assert int(whole[fl.S_K]) == n
    width = get_controller(controller).state_width
    assert width == 0 or whole[fl.S_CTRL:fl.S_CTRL + width].any()  # the resumed state is not trivial
    assert np.array_equal(whole, parts)
    for a, b in zip(rec_whole, rec_parts, strict=True):
        assert np.array_equal(a, b)


@pytest.mark.parametrize("controller", list(CONTROLLERS))
def test_metrics_do_not_depend_on_recording(controller):
    cfg = SimConfig(controller=controller, duration=2.0)
    _assert_metrics_identical(cfg.run(record=True).metrics, cfg.run(record=False).metrics)


def _assert_finite_metrics(m: Metrics) -> None:
    for name in ("rmse_deg", "chattering_index", "control_energy", "ci_per_s", "hf_share", "s_p2p",
                 "max_error_deg", "max_torque"):
        assert np.all(np.isfinite(getattr(m, name))), name


def test_huge_initial_offset_fails_cleanly():
    res = SimConfig(controller="smc_irc", duration=1.0, initial_offset_deg=(45.0, 0.0, 0.0)).run()
    m = res.metrics
    assert m.failed and m.fail_reason == "tracking error bound exceeded" and m.fail_time == 0.0
    _assert_finite_metrics(m)
    assert res.q.shape == (0, 3)


@pytest.mark.parametrize("controller,gains", [
    ("smc", {"K": 1e9}),
    ("smc", {"lam": 1e6}),
    ("stsmc", {"k1": 1e9, "k2": 1e9}),
    ("smc_irc", {"K": 1e12, "phi": 1e-9}),
])
def test_absurd_gains_fail_cleanly(controller, gains):
    cfg = SimConfig(controller=controller, duration=1.0, initial_offset_deg=0.5)
    res = cfg.run(gains)
    m = res.metrics
    assert m.failed and m.fail_reason in fl.FAIL_REASONS.values() and m.fail_reason
    assert 0.0 <= m.fail_time < 1.0 and m.steps < cfg.n_steps
    _assert_finite_metrics(m)
    assert np.all(np.isfinite(res.q)) and np.all(np.isfinite(res.tau))
    # the same through the unvalidated batch path, next to a sane episode
    _, sane = cfg.gains_array()
    _, bad = cfg.gains_array(gains)
    batch = cfg.run_batch(np.stack([sane, bad]), seeds=[None, None])
    assert list(batch.metrics.failed) == [False, True]
    _assert_finite_metrics(batch.metrics)
