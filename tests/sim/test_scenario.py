"""Disturbance channels of exo_gym.sim.scenario and their effect through the kernel.

Each channel: on changes the episode, off (with its other settings changed)
leaves it bit for bit equal to the nominal one.  Determinism across calls and
across the single and batch paths; torque limits; injected divergences end as
failed episodes with finite metrics; serialisation and validation; and the
physics of the channels (muscle torque RMS and bandwidth, spasm rate,
transmission resonance, velocity estimate, passive joint torque, dead band).
"""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np
import pytest

from exo_gym import fields as fl
from exo_gym.control import SMCGains
from exo_gym.physics.model import LegModel, LegParams
from exo_gym.physics.reference import SineReference
from exo_gym.sim.config import SimConfig
from exo_gym.sim.metrics import Metrics
from exo_gym.sim.scenario import PRESETS, Scenario, get_scenario

CONTROLLERS = ("smc", "stsmc", "smc_irc")
DUR = 1.0

#: channel -> (settings that switch it on, settings that leave it off but change its other knobs)
CHANNELS = {
    "mass": (dict(mass_range=0.2), dict(mass_range=0.0)),
    "inertia": (dict(inertia_range=0.2), dict(inertia_range=0.0)),
    "com": (dict(com_range=0.2), dict(com_range=0.0)),
    "payload": (dict(payload_max=2.0), dict(payload_max=0.0, payload_link=2)),
    "friction": (dict(plant_viscous=0.5, plant_coulomb=0.3), dict(plant_viscous=0.0, plant_coulomb=0.0)),
    "hri_passive": (dict(hri_stiffness=(5.0, 3.0, 2.0), hri_damping=0.3),
                    dict(hri_stiffness=0.0, hri_damping=0.0, hri_rest_deg=(40.0, -10.0, 5.0))),
    "muscle": (dict(muscle_rms=2.0), dict(muscle_rms=0.0, muscle_bandwidth_hz=7.0)),
    "spasm": (dict(spasm_rate_hz=3.0), dict(spasm_rate_hz=0.0, spasm_amplitude=8.0, spasm_duration_s=0.1)),
    "noise": (dict(noise_std_deg=0.05), dict(noise_std_deg=0.0, velocity_cutoff_hz=20.0)),
    "quantisation": (dict(encoder_counts=4096), dict(encoder_counts=0, velocity_cutoff_hz=20.0)),
    "delay": (dict(delay=True), dict(delay=False)),
    "torque_limit": (dict(torque_limit=(15.0, 8.0, 4.0), saturation_time_s=5.0), dict(torque_limit=1e9)),
    "actuator_lag": (dict(actuator_bandwidth_hz=30.0), dict(actuator_bandwidth_hz=0.0)),
    "deadband": (dict(torque_deadband=0.5), dict(torque_deadband=0.0)),
    "flexible": (dict(flexible=True, resonance_hz=120.0),
                 dict(flexible=False, resonance_hz=7.0, motor_inertia=0.5, transmission_damping=0.3)),
    "failure_criteria": (dict(error_bound_deg=1e-3), dict(error_bound_deg=89.0, saturation_time_s=0.01)),
}


def _run(controller, scenario, seed=5, duration=DUR, **kw):
    return SimConfig(controller=controller, scenario=scenario, duration=duration, **kw).run(seed=seed)


def _metrics_equal(a: Metrics, b: Metrics) -> bool:
    for f in fields(Metrics):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, (str, list)):
            if x != y:
                return False
        elif not np.array_equal(x, y, equal_nan=True):
            return False
    return True


def _results_equal(a, b) -> bool:
    return _metrics_equal(a.metrics, b.metrics) and all(
        np.array_equal(getattr(a, s), getattr(b, s)) for s in ("q", "dq", "tau", "s"))


@pytest.fixture(scope="module")
def nominal_runs():
    return {c: _run(c, "nominal") for c in CONTROLLERS}


# --- each channel: on changes, off is bit-exact nominal ------------------------------


@pytest.mark.parametrize("channel", list(CHANNELS))
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_channel_off_is_exactly_nominal(channel, controller, nominal_runs):
    off = Scenario(name="off", **CHANNELS[channel][1])
    assert _results_equal(_run(controller, off), nominal_runs[controller])


@pytest.mark.parametrize("channel", list(CHANNELS))
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_channel_on_changes_the_episode(channel, controller, nominal_runs):
    on = Scenario(name="on", **CHANNELS[channel][0])
    r, n = _run(controller, on), nominal_runs[controller]
    assert not np.array_equal(r.tau, n.tau[:len(r.tau)]) or len(r.tau) != len(n.tau)
    if channel == "failure_criteria":
        assert r.failed and r.metrics.fail_reason == "tracking error bound exceeded"
    else:
        assert not r.failed
        assert not np.array_equal(r.metrics.rmse_deg, n.metrics.rmse_deg)


def test_backlash_changes_the_flexible_episode_and_zero_backlash_does_not():
    flex = Scenario(flexible=True, resonance_hz=120.0)
    base = _run("smc_irc", flex)
    assert _results_equal(_run("smc_irc", flex.replace(backlash_deg=0.0)), base)
    r = _run("smc_irc", flex.replace(backlash_deg=0.2))
    assert not r.failed and not np.array_equal(r.metrics.rmse_deg, base.metrics.rmse_deg)


def test_nominal_preset_ignores_the_seed(nominal_runs):
    for c in CONTROLLERS:
        assert _results_equal(_run(c, "nominal", seed=123), nominal_runs[c])


def test_channels_draw_from_independent_streams():
    """Switching one random channel on leaves the others' realisations unchanged."""
    p = LegParams()
    a = Scenario(noise_std_deg=0.05, mass_range=0.2).draw(9, p, 500, 0.002)
    b = Scenario(noise_std_deg=0.05, mass_range=0.2, muscle_rms=2.0, spasm_rate_hz=1.0,
                 payload_max=1.0).draw(9, p, 500, 0.002)
    np.testing.assert_array_equal(a.noise, b.noise)
    np.testing.assert_array_equal(a.observation[:9], b.observation[:9])
    m = Scenario(muscle_rms=2.0).draw(9, p, 500, 0.002)
    s = Scenario(spasm_rate_hz=1.0).draw(9, p, 500, 0.002)
    np.testing.assert_array_equal(b.exo, m.exo + s.exo)


def test_mismatch_draws_stay_in_their_ranges():
    sc = Scenario(mass_range=0.2, inertia_range=0.1, com_range=0.3, payload_max=1.5, payload_link=2)
    p = LegParams()
    obs = np.array([sc.draw(s, p, 2, 0.002).observation for s in range(300)])
    for sl, r in ((slice(0, 3), 0.2), (slice(3, 6), 0.1), (slice(6, 9), 0.3)):
        assert np.all(np.abs(obs[:, sl]) <= r) and np.abs(obs[:, sl]).max() > 0.8 * r
    assert np.all((obs[:, 9] >= 0) & (obs[:, 9] <= 1.5))
    d = sc.draw(4, p, 2, 0.002)
    assert d.plant.m1 == pytest.approx(p.m1 * (1 + d.observation[0]))
    assert d.plant.m2 == pytest.approx(p.m2 * (1 + d.observation[1]) + d.observation[9])


# --- determinism -----------------------------------------------------------------------


@pytest.mark.parametrize("preset", ["realistic", "stress"])
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_same_seed_same_episode_on_every_path(preset, controller):
    seeds = [11, 12, 13]
    a = _run(controller, preset, seed=12)
    b = _run(controller, preset, seed=12)  # a fresh SimConfig: no shared draw cache
    assert _results_equal(a, b)
    assert not _metrics_equal(a.metrics, _run(controller, preset, seed=13).metrics)
    cfg = SimConfig(controller=controller, scenario=preset, duration=DUR)
    _, g = cfg.gains_array()
    batch = cfg.run_batch(np.repeat(g[None], 3, axis=0), seeds).metrics
    single = cfg.run_batch(g[None], [12]).metrics
    assert _metrics_equal(batch[1], a.metrics)
    assert _metrics_equal(single[0], a.metrics)
    for i, s in enumerate(seeds):
        assert _metrics_equal(batch[i], cfg.run(seed=s, record=False).metrics)


def test_recorded_batch_equals_single_recording():
    cfg = SimConfig(controller="stsmc", scenario="realistic", duration=DUR)
    _, g = cfg.gains_array()
    br = cfg.run_batch(np.repeat(g[None], 2, axis=0), [3, 4], record=True)
    r = cfg.run(seed=4)
    np.testing.assert_array_equal(br.tau[1], r.tau)
    np.testing.assert_array_equal(br.q[1], r.q)


# --- torque limits and failures ----------------------------------------------------------


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_torque_limits_are_respected(controller):
    lim = np.array([12.0, 6.0, 3.0])
    sc = PRESETS["realistic"].replace(torque_limit=tuple(lim), saturation_time_s=5.0)
    r = _run(controller, sc, duration=2.0)
    assert not r.failed
    assert np.all(np.abs(r.tau) <= lim)
    assert np.all(r.metrics.max_torque <= lim)
    assert np.any(np.isclose(np.abs(r.tau), lim).any(axis=0))  # the limit is reached


def _finite_metrics(m: Metrics) -> bool:
    return all(np.all(np.isfinite(getattr(m, k))) for k in
               ("rmse_deg", "chattering_index", "control_energy", "ci_per_s", "hf_share", "s_p2p",
                "max_error_deg", "max_torque"))


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_huge_mismatch_is_a_failed_episode(controller):
    p = LegParams()
    heavy = p.replace(m1=50 * p.m1, m2=50 * p.m2, m3=50 * p.m3)
    m = SimConfig(controller, plant=heavy, nominal=p, duration=2.0).run(record=False).metrics
    assert m.failed and m.fail_reason and 0 < m.fail_time < 2.0
    assert _finite_metrics(m)


def test_failures_inside_a_batch_leave_healthy_episodes_alone():
    cfg = SimConfig("smc", duration=DUR)
    _, g = cfg.gains_array()
    _, wild = cfg.gains_array(SMCGains(K=1e12, phi=1e-6))  # diverges: a numerical blow-up
    m = cfg.run_batch(np.stack([g, wild, g]), [0, 1, 2]).metrics
    assert m.failed.tolist() == [False, True, False]
    assert m.fail_reason[1].startswith("numerical blow-up")
    assert _finite_metrics(m)
    assert _metrics_equal(m[0], cfg.run(record=False).metrics)
    heavy = SimConfig("stsmc", duration=DUR, scenario=Scenario(payload_max=100.0))
    _, g = heavy.gains_array()
    m = heavy.run_batch(np.repeat(g[None], 4, axis=0), range(4)).metrics
    assert m.failed.all() and all(m.fail_reason) and _finite_metrics(m)


def test_tiny_torque_limit_fails_with_a_reason():
    m = SimConfig("smc", duration=DUR, scenario=Scenario(torque_limit=0.5)).run(record=False).metrics
    assert m.failed and m.fail_reason == "tracking error bound exceeded" and _finite_metrics(m)
    sc = Scenario(torque_limit=0.5, saturation_time_s=0.02)
    m = SimConfig("smc", duration=DUR, scenario=sc).run(record=False).metrics
    assert m.failed and m.fail_reason == "actuator torque limit exceeded too long"
    assert 0.02 <= m.fail_time <= 0.024


# --- serialisation and validation ----------------------------------------------------------


def _custom() -> Scenario:
    return Scenario(name="custom-all", mass_range=0.1, inertia_range=0.2, com_range=0.3, payload_max=2.0,
                    payload_link=2, plant_viscous=(0.1, 0.2, 0.3), plant_coulomb=0.2,
                    hri_stiffness=(5.0, 3.0, 2.0), hri_damping=0.1, hri_rest_deg=(1.0, -2.0, 3.0),
                    muscle_rms=(2.0, 1.5, 0.5), muscle_bandwidth_hz=3.0, spasm_rate_hz=0.1,
                    spasm_amplitude=(9.0, 8.0, 4.0), spasm_duration_s=0.2, noise_std_deg=0.02,
                    encoder_counts=65536, velocity_cutoff_hz=30.0, delay=True,
                    torque_limit=(40.0, math.inf, 15.0), actuator_bandwidth_hz=(20.0, 25.0, 30.0),
                    flexible=True, resonance_hz=(20.0, 25.0, 30.0), transmission_damping=0.1,
                    motor_inertia=0.03, backlash_deg=0.1, error_bound_deg=20.0, saturation_time_s=0.5,
                    observable=False)


@pytest.mark.parametrize("sc", [*PRESETS.values(), _custom()], ids=[*PRESETS, "custom"])
def test_json_round_trip(sc, tmp_path):
    assert Scenario.from_json(sc.to_json()) == sc
    path = tmp_path / "scenario.json"
    sc.to_json(path)
    assert Scenario.from_json(path) == sc
    assert get_scenario(str(path)) == sc
    assert Scenario.from_dict(sc.to_dict()) == sc


def test_json_numbers_are_normalised():
    sc = Scenario.from_dict({"payload_link": 3.0, "encoder_counts": 4096.0, "mass_range": 0,
                             "torque_limit": None})
    assert sc.payload_link == 3 and isinstance(sc.payload_link, int)
    assert isinstance(sc.encoder_counts, int) and isinstance(sc.mass_range, float)
    assert sc.torque_limit == (math.inf,) * 3
    assert Scenario.from_json(sc.to_json()) == sc == Scenario(encoder_counts=4096)


BAD = [("noise_std_deg", -0.1), ("noise_std_deg", (0.1, -0.1, 0.0)), ("muscle_rms", -1.0),
       ("muscle_bandwidth_hz", 0.0), ("velocity_cutoff_hz", -5.0), ("actuator_bandwidth_hz", -1.0),
       ("resonance_hz", 0.0), ("motor_inertia", 0.0), ("mass_range", 1.0), ("mass_range", -0.1),
       ("inertia_range", 1.5), ("com_range", math.nan), ("payload_max", -1.0), ("payload_link", 1),
       ("spasm_rate_hz", -1.0), ("spasm_duration_s", 0.0), ("encoder_counts", -1),
       ("encoder_counts", 10.5), ("torque_limit", 0.0), ("torque_limit", math.nan),
       ("transmission_damping", -0.1), ("error_bound_deg", 0.0), ("saturation_time_s", -1.0),
       ("hri_stiffness", "stiff"), ("hri_rest_deg", math.inf), ("plant_viscous", (1.0, 2.0)),
       ("delay", "yes"), ("flexible", 1), ("mass_range", "0.2"), ("name", 3)]


@pytest.mark.parametrize("field,value", BAD, ids=[f"{f}={v!r}" for f, v in BAD])
def test_bad_values_are_refused_naming_the_field(field, value):
    with pytest.raises(ValueError, match=f"scenario.{field}"):
        Scenario(**{field: value})
    with pytest.raises(ValueError, match=field):
        Scenario.from_dict({field: value})


def test_unknown_keys_and_bad_specs_are_refused(tmp_path):
    with pytest.raises(ValueError, match="sensor_noise"):
        Scenario.from_dict({"sensor_noise": 0.1})
    with pytest.raises(ValueError, match="sensor_noise"):
        PRESETS["realistic"].replace(sensor_noise=0.1)
    with pytest.raises(ValueError, match="backlash_deg"):
        Scenario(backlash_deg=0.1)
    with pytest.raises(ValueError, match="JSON"):
        Scenario.from_json("{not json")
    with pytest.raises(ValueError, match="JSON object"):
        Scenario.from_dict([1, 2])
    with pytest.raises(ValueError, match="does not exist"):
        get_scenario(str(tmp_path / "missing.json"))
    with pytest.raises(ValueError, match="realistic"):
        get_scenario("realistik")
    with pytest.raises(ValueError, match="resonance_hz"):
        SimConfig(scenario=Scenario(flexible=True, resonance_hz=1000.0))


# --- physics of the channels ---------------------------------------------------------------


def test_muscle_torque_has_the_configured_rms_and_bandwidth():
    from scipy.signal import welch

    rms = np.array([2.0, 1.0, 0.5])
    bw, dt = 3.0, 0.002
    x = Scenario(muscle_rms=tuple(rms), muscle_bandwidth_hz=bw).draw(11, LegParams(), 500_000, dt).exo
    np.testing.assert_allclose(np.sqrt(np.mean(x * x, axis=0)), rms, rtol=0.05)
    lag1 = np.sum(x[1:] * x[:-1], axis=0) / np.sum(x * x, axis=0)
    np.testing.assert_allclose(-np.log(lag1) / (2 * np.pi * dt), bw, rtol=0.05)
    # first-order spectrum: half of the power lies below the corner frequency
    f, p = welch(x, fs=1 / dt, nperseg=2 ** 14, axis=0)
    below = p[f <= bw].sum(axis=0) / p.sum(axis=0)
    np.testing.assert_allclose(below, 0.5, atol=0.04)
    # peaks of a few RMS over an episode, as the paper's 5-10 Nm at RMS 2 Nm
    assert 2.5 * rms[0] < np.abs(x[:5000, 0]).max() < 5 * rms[0]


def test_muscle_torque_starts_in_its_stationary_law():
    sc = Scenario(muscle_rms=2.0, muscle_bandwidth_hz=2.0)
    x = np.array([sc.draw(s, LegParams(), 3, 0.002).exo[:, 0] for s in range(2000)])
    np.testing.assert_allclose(x.std(axis=0), 2.0, rtol=0.06)


def test_spasms_come_at_the_configured_rate_and_size():
    rate, amp, dur, dt, t_end = 0.1, np.array([10.0, 8.0, 4.0]), 0.3, 0.01, 4000.0
    sc = Scenario(spasm_rate_hz=rate, spasm_amplitude=tuple(amp), spasm_duration_s=dur)
    x = sc.draw(2, LegParams(), int(t_end / dt), dt).exo
    active = x != 0
    onsets = np.sum(active[1:] & ~active[:-1], axis=0)
    expected = rate * t_end * math.exp(-rate * dur)  # merged when they overlap
    assert np.all(np.abs(onsets - expected) < 4 * math.sqrt(expected))
    assert np.all(np.abs(x).max(axis=0) <= 2 * amp)
    width = np.sum(active, axis=0) / onsets
    assert np.all((width > 0.9 * dur / dt) & (width < 1.2 * dur / dt))


def _ringing(resonance_hz, duration=4.0):
    """Hip link response after displacing the hip motor, with a nearly passive controller."""
    sc = Scenario(flexible=True, resonance_hz=resonance_hz)
    cfg = SimConfig("smc", reference=SineReference(amplitude_deg=0.0), scenario=sc, duration=duration)
    _, g = cfg.gains_array(SMCGains(lam=1e-6, K=1e-6, phi=1.0))
    st, pv, exo, noise, _ = cfg.episode_inputs(0)
    st[fl.S_X + 9] += 0.01
    n = cfg.n_steps
    rec = np.zeros((5, n, 3))
    cfg.kernel.run_segment(st, n, cfg.cfg, g, pv, cfg.nom_vec, exo, noise, cfg.ref_args(), rec)
    assert st[fl.S_FAIL] == 0
    return rec[0], cfg, sc, st


def _peak_hz(x, dt, f_min):
    """Frequency of the largest spectral peak above ``f_min`` (the slow drift of the
    nearly uncontrolled leg lies below)."""
    spec = np.abs(np.fft.rfft((x - x.mean()) * np.hanning(len(x))))
    k0 = int(np.ceil(f_min * len(x) * dt))
    k = int(np.argmax(spec[k0:])) + k0
    a, b, c = np.log(spec[k - 1:k + 2])
    return (k + 0.5 * (a - c) / (a - 2 * b + c)) / (len(x) * dt)  # parabolic interpolation


def _predicted_modes_hz(cfg, sc, q0):
    """Linearised link + motor modes (gravity included)."""
    model = LegModel()
    m = model.mass_matrix(q0)
    eps = 1e-6
    gq = np.column_stack([(model.gravity(q0 + eps * e) - model.gravity(q0 - eps * e)) / (2 * eps)
                          for e in np.eye(3)])
    kt = np.diag(cfg.cfg[fl.C_KT:fl.C_KT + 3])
    z = np.zeros((3, 3))
    mass = np.block([[m, z], [z, np.diag(sc.motor_inertia)]])
    stiff = np.block([[kt + gq, -kt], [-kt - gq, kt]])
    w2 = np.linalg.eigvals(np.linalg.solve(mass, stiff)).real
    return np.sqrt(w2[w2 > 1.0]) / (2 * np.pi)


@pytest.mark.parametrize("hip_hz", [12.0, 20.0])
def test_flexible_transmission_resonates_near_resonance_hz(hip_hz):
    fr = (hip_hz, 3 * hip_hz, 4 * hip_hz)
    q, cfg, sc, _ = _ringing(fr)
    peak = _peak_hz(q[:, 0], cfg.dt, hip_hz / 2)
    modes = _predicted_modes_hz(cfg, sc, q[0])
    nearest = modes[np.argmin(np.abs(modes - hip_hz))]
    assert peak == pytest.approx(nearest, rel=0.03)
    assert hip_hz <= peak < 1.1 * hip_hz  # the link raises the locked-link sqrt(kt/Jm) a little


def test_flexible_transmission_holds_gravity_from_the_start():
    sc = Scenario(flexible=True, resonance_hz=40.0, backlash_deg=0.5, actuator_bandwidth_hz=30.0)
    cfg = SimConfig("stsmc", reference=SineReference(amplitude_deg=0.0), scenario=sc, duration=0.01)
    r = cfg.run()
    assert np.abs(r.q - r.q_d).max() < 1e-5  # with the gap slack the leg falls 4e-4 rad


def test_velocity_estimate_under_noise_follows_the_true_velocity():
    from scipy.signal import butter, filtfilt

    sd, counts = 0.05, 16384
    cfg = SimConfig("smc_irc", scenario=Scenario(noise_std_deg=sd, encoder_counts=counts), duration=2.0)
    r = cfg.run(seed=7)
    qd, dqd, _ = cfg.ref.evaluate(r.t)
    step = 2 * math.pi / counts
    qm = step * np.floor((r.q + r.draw.noise) / step + 0.5)  # what the controller measured
    dq_est = dqd - r.s + r.gains.per_joint("lam") * (qd - qm)  # from s = de + lam e it saw
    err = (dq_est - r.dq)[10:]
    # finite difference of white noise through the first-order filter exp(-wc Ts)
    a = math.exp(-2 * math.pi * 50.0 * cfg.dt)
    floor = (1 - a) * math.sqrt(math.radians(sd) ** 2 + step ** 2 / 12) / cfg.dt * math.sqrt(2 / (1 + a))
    np.testing.assert_allclose(np.sqrt(np.mean(err ** 2, axis=0)), floor, rtol=0.15)
    assert np.all(np.abs(err.mean(axis=0)) < 0.05 * floor)
    b, aa = butter(2, 10.0, fs=1 / cfg.dt)
    slow = filtfilt(b, aa, dq_est, axis=0) - filtfilt(b, aa, r.dq, axis=0)
    assert np.all(np.sqrt(np.mean(slow[50:-50] ** 2, axis=0)) < 0.1 * np.sqrt(np.mean(r.dq ** 2, axis=0)))


def test_passive_joint_torque_and_dead_band_are_felt_by_the_controller():
    """Holding a posture, ST-SMC's integral supplies k (q - q_rest) and the dead band."""
    ref = SineReference(amplitude_deg=0.0, offset_deg=20.0)
    base = SimConfig("stsmc", reference=ref, duration=2.0).run()
    k = np.array([5.0, 3.0, 2.0])
    hri = SimConfig("stsmc", reference=ref, duration=2.0,
                    scenario=Scenario(hri_stiffness=tuple(k), hri_rest_deg=0.0)).run()
    extra = (hri.tau[500:] - base.tau[500:]).mean(axis=0)
    np.testing.assert_allclose(extra, k * math.radians(20.0), rtol=0.02)
    # hip only: its torque (gravity) is far from zero, the others chatter across the dead band
    db = SimConfig("stsmc", reference=ref, duration=2.0, scenario=Scenario(torque_deadband=0.5)).run()
    extra = (db.tau[500:, 0] - base.tau[500:, 0]).mean()
    assert extra == pytest.approx(0.5 * np.sign(base.tau[500:, 0].mean()), rel=0.02)
