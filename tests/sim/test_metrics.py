"""Metrics: known answers on synthetic signals, and the kernel's running sums against the signals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exo_gym.sim.config import SimConfig
from exo_gym.sim.metrics import (
    chattering_index_signal,
    control_energy_signal,
    cvar,
    from_states,
    hf_share_signal,
    highpass_sos,
    rmse_deg_signal,
)

DT = 0.002
N = 5000
T = np.arange(N) * DT


def test_square_wave_chattering_index_is_2A_per_step():
    amp = np.array([5.0, 6.5, 2.0])
    tau = np.where(np.arange(N) % 2 == 0, 1.0, -1.0)[:, None] * amp + 3.0  # offset does not matter
    np.testing.assert_allclose(chattering_index_signal(tau), 2 * amp * (N - 1), rtol=1e-12)
    assert np.all(hf_share_signal(tau, DT) > 0.999)


def test_constant_torque_energy_and_no_chattering():
    tau = np.tile([4.0, -2.5, 0.0], (N, 1))
    np.testing.assert_allclose(control_energy_signal(tau, DT), [4.0 * N * DT, 2.5 * N * DT, 0.0], rtol=1e-12)
    np.testing.assert_array_equal(chattering_index_signal(tau), 0.0)


def test_ramp_chattering_index_is_total_variation():
    tau = np.linspace(-3.0, 7.0, N)[:, None] * np.ones(3)
    np.testing.assert_allclose(chattering_index_signal(tau), 10.0, rtol=1e-12)


def test_sine_error_rmse_is_amplitude_over_sqrt2():
    amp = np.radians([0.5, 2.0, 0.1])
    e = amp * np.sin(2 * math.pi * 0.5 * T)[:, None]  # five whole periods
    q_d = np.full((N, 3), 0.3)
    np.testing.assert_allclose(rmse_deg_signal(q_d - e, q_d), np.degrees(amp) / math.sqrt(2), rtol=1e-12)


@pytest.mark.parametrize("freq,low,high", [(1.0, 0.0, 1e-6), (5.0, 0.0, 1e-4), (100.0, 0.999, 1.0),
                                           (200.0, 0.9999, 1.0)])
def test_hf_share_of_pure_sines(freq, low, high):
    tau = 10.0 * np.sin(2 * math.pi * freq * T)[:, None] * np.ones(3) + 2.0
    share = hf_share_signal(tau, DT, cutoff_hz=25.0)
    assert np.all((share >= low) & (share <= high))


def test_hf_share_of_a_mixture_is_the_power_share():
    a_low, a_high = 3.0, 1.0
    tau = (a_low * np.sin(2 * math.pi * 1.0 * T) + a_high * np.sin(2 * math.pi * 100.0 * T))[:, None]
    expected = a_high**2 / (a_low**2 + a_high**2)
    assert hf_share_signal(tau, DT)[0] == pytest.approx(expected, rel=1e-3)


def test_highpass_rejects_bad_cutoff():
    with pytest.raises(ValueError, match="hf_cutoff"):
        highpass_sos(300.0, DT)
    with pytest.raises(ValueError, match="hf_cutoff"):
        highpass_sos(0.0, DT)


def test_cvar_is_mean_of_worst_tail():
    x = np.arange(1.0, 11.0)
    assert cvar(x, 0.9) == 10.0
    assert cvar(x, 0.5) == 8.0
    assert cvar(x, 0.0) == pytest.approx(5.5)


@pytest.mark.parametrize("controller", ["smc", "stsmc", "smc_irc"])
def test_kernel_accumulators_equal_signal_functions(controller):
    cfg = SimConfig(controller=controller, duration=3.0, initial_offset_deg=(1.0, -1.0, 0.5))
    res = cfg.run()
    m = res.metrics
    assert not res.failed and m.steps == cfg.n_steps == res.tau.shape[0]
    np.testing.assert_allclose(m.rmse_deg, rmse_deg_signal(res.q, res.q_d), rtol=1e-10)
    np.testing.assert_allclose(m.chattering_index, chattering_index_signal(res.tau), rtol=1e-10)
    np.testing.assert_allclose(m.control_energy, control_energy_signal(res.tau, cfg.dt), rtol=1e-10)
    np.testing.assert_allclose(m.ci_per_s, m.chattering_index / 3.0, rtol=1e-12)
    np.testing.assert_allclose(m.hf_share, hf_share_signal(res.tau, cfg.dt, 25.0, 1.0), rtol=1e-8)
    last = res.s[cfg.n_steps - int(round(1.0 / cfg.dt)):]
    np.testing.assert_allclose(m.s_p2p, last.max(axis=0) - last.min(axis=0), rtol=1e-12)
    np.testing.assert_allclose(m.max_error_deg, np.degrees(np.abs(res.q_d - res.q).max(axis=0)), rtol=1e-12)
    np.testing.assert_allclose(m.max_torque, np.abs(res.tau).max(axis=0), rtol=1e-12)
    # and from_states reads the same accumulators for a batch of one
    st, pv, exo, noise, _ = cfg.episode_inputs(None)
    cfg.kernel.run_segment(st, cfg.n_steps, cfg.cfg, cfg.gains_array()[1], pv, cfg.nom_vec, exo, noise,
                           cfg.ref_args(), np.zeros((5, 0, 3)))
    np.testing.assert_array_equal(from_states(st[None, :], cfg.dt).rmse_deg[0], m.rmse_deg)


@pytest.mark.parametrize("controller", ["smc", "smc_irc"])
def test_torque_variance_is_stable_for_a_large_steady_torque(controller, tmp_path):
    """Holding a leg 50,000 times heavier still: the torque is ~5e5 Nm (below the blow-up bound)
    with a fluctuation of ~5e-3 Nm.  Summing tau and tau^2 (the old accumulators) loses most digits
    of the variance (at 1e6 times heavier it went negative, and the share far outside [0, 1]);
    Welford's update keeps nine."""
    import dataclasses

    from exo_gym import fields as fl
    from exo_gym.physics.model import LegParams

    hold = tmp_path / "hold.csv"
    rows = "".join(f"{p:.1f},30,-40,10\n" for p in np.linspace(0, 0.9, 10))
    hold.write_text("phase,hip,knee,ankle\n" + rows)
    p = LegParams()
    heavy = dataclasses.replace(p, **{k: getattr(p, k) * 5e4 for k in ("m1", "m2", "m3", "I1", "I2", "I3")})
    cfg = SimConfig(controller=controller, duration=3.0, plant=heavy, reference=str(hold),
                    initial_offset_deg=0.5)
    st, pv, exo, noise, _ = cfg.episode_inputs(None)
    rec = np.zeros((5, cfg.n_steps, 3))
    cfg.kernel.run_segment(st, cfg.n_steps, cfg.cfg, cfg.gains_array()[1], pv, cfg.nom_vec, exo, noise,
                           cfg.ref_args(), rec)
    tau = rec[3, int(cfg.cfg[fl.C_HF_START]):]
    assert np.abs(tau).max() > 1e5 and tau.std(axis=0).max() < 1.0      # the hard case
    two_pass = tau.var(axis=0) * tau.shape[0]
    assert st[fl.S_FAIL] == 0
    np.testing.assert_allclose(st[fl.A_TM2:fl.A_TM2 + 3], two_pass, rtol=1e-7)
    naive = np.sum(tau ** 2, axis=0) - np.sum(tau, axis=0) ** 2 / tau.shape[0]
    assert np.max(np.abs(naive / two_pass - 1)) > 1e-3                    # what the old sums gave
    share = from_states(st, cfg.dt).hf_share
    assert np.all((share >= 0) & (share <= 1))
