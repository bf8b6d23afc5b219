"""Reference trajectories: exact derivatives, Table 4 values, time scaling, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exo_gym.physics.reference import TABLE4, FourierGait, SineReference, TabulatedReference, make_reference

# Table 4 of the paper, typed from the paper (degrees): theta0, a1, b1, a2, b2, a3, b3, a4, b4
PAPER_TABLE4 = np.array([
    [9.092, -20.86, 6.744, 5.021, 2.101, -0.142, 1.197, 0.130, -0.216],   # hip
    [9.092, -8.99, 7.14, -4.030, 6.110, -1.141, 1.200, 0.213, -0.220],    # knee
    [9.092, -3.99, -7.14, 8.030, 4.110, -4.141, 0.200, 0.013, 0.220],     # ankle
])


def _smooth_cycle(phase):
    """A smooth periodic test gait in degrees, columns hip, knee, ankle."""
    x = 2 * math.pi * np.asarray(phase)
    return np.stack([10 + 20 * np.sin(x) + 5 * np.cos(2 * x),
                     30 - 25 * np.cos(x) + 4 * np.sin(3 * x),
                     -5 + 8 * np.sin(x + 0.3)], axis=1)


def _write_csv(path, header: str, phase, angles):
    rows = [",".join(repr(float(v)) for v in (p, *a)) for p, a in zip(phase, angles, strict=True)]
    lines = [f"{header},hip,knee,ankle", *rows]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def tabulated(tmp_path):
    phase = np.linspace(0.0, 1.0, 40, endpoint=False)
    path = _write_csv(tmp_path / "gait.csv", "phase", phase, _smooth_cycle(phase))
    return TabulatedReference.from_csv(path, gait_period=1.6)


def _references(tab):
    return {"fourier": FourierGait(gait_period=2.0), "fourier_fast": FourierGait(gait_period=1.1),
            "sine": SineReference(amplitude_deg=(20, 30, 10), frequency_hz=(0.5, 0.8, 1.3),
                                  phase_deg=(0, 30, -45)),
            "tabulated": tab}


@pytest.mark.parametrize("kind", ["fourier", "fourier_fast", "sine", "tabulated"])
def test_derivatives_match_finite_differences(kind, tabulated):
    ref = _references(tabulated)[kind]
    t = np.random.default_rng(0).uniform(0.0, 6.0, 200)
    h = 1e-5
    q, dq, ddq = ref.evaluate(t)
    qp, dqp, _ = ref.evaluate(t + h)
    qm, dqm, _ = ref.evaluate(t - h)
    scale_v = np.abs(dq).max()
    scale_a = np.abs(ddq).max()
    assert scale_v > 0.1 and scale_a > 0.1
    np.testing.assert_allclose(dq, (qp - qm) / (2 * h), rtol=0, atol=1e-7 * scale_v)
    np.testing.assert_allclose(ddq, (dqp - dqm) / (2 * h), rtol=0, atol=1e-6 * scale_a)
    np.testing.assert_allclose(ddq, (qp - 2 * q + qm) / h**2, rtol=0, atol=1e-3 * scale_a)


def test_table4_coefficients_are_the_papers():
    np.testing.assert_array_equal(TABLE4, PAPER_TABLE4)


def test_fourier_at_zero_equals_theta0_plus_sum_b():
    expected_deg = PAPER_TABLE4[:, 0] + PAPER_TABLE4[:, 2::2].sum(axis=1)
    for period in (1.0, 2.0, 3.7):
        q, dq, _ = FourierGait(gait_period=period).evaluate(0.0)
        np.testing.assert_allclose(np.degrees(q[0]), expected_deg, rtol=1e-13)
        # dq_d(0) = (100 / T) sum_i i w a_i
        w = 0.0631 * np.arange(1, 5)
        np.testing.assert_allclose(np.degrees(dq[0]), 100 / period * (PAPER_TABLE4[:, 1::2] @ w), rtol=1e-12)


def test_fourier_uses_time_in_percent_of_the_gait_cycle():
    t = np.linspace(0.0, 3.0, 31)
    period = 1.25
    q, _, _ = FourierGait(gait_period=period).evaluate(t)
    x = 100.0 * t / period  # percent of the cycle
    c = PAPER_TABLE4
    direct = c[:, 0][None, :] + sum(c[:, 2 * i - 1][None, :] * np.sin(i * 0.0631 * x)[:, None]
                                    + c[:, 2 * i][None, :] * np.cos(i * 0.0631 * x)[:, None]
                                    for i in range(1, 5))
    np.testing.assert_allclose(np.degrees(q), direct, rtol=1e-12, atol=1e-12)
    # a gait twice as fast reaches the same angle in half the time, at twice the speed
    slow, fast = FourierGait(gait_period=2.0), FourierGait(gait_period=1.0)
    qs, dqs, ddqs = slow.evaluate(2 * t)
    qf, dqf, ddqf = fast.evaluate(t)
    np.testing.assert_allclose(qf, qs, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(dqf, 2 * dqs, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(ddqf, 4 * ddqs, rtol=1e-12, atol=1e-12)


def test_sine_formula():
    ref = SineReference(amplitude_deg=(20, 30, 10), frequency_hz=(0.5, 0.8, 1.3), offset_deg=(5, -5, 0),
                        phase_deg=(0, 30, -45))
    t = np.linspace(0, 4, 17)
    q, dq, _ = ref.evaluate(t)
    arg = 2 * math.pi * np.array([0.5, 0.8, 1.3]) * t[:, None] + np.radians([0, 30, -45])
    np.testing.assert_allclose(np.degrees(q), np.array([5, -5, 0]) + np.array([20, 30, 10]) * np.sin(arg),
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(dq, np.radians([20, 30, 10]) * 2 * math.pi * np.array([0.5, 0.8, 1.3])
                               * np.cos(arg), rtol=1e-12, atol=1e-12)


def test_tabulated_interpolates_the_table_and_is_periodic(tmp_path, tabulated):
    period = 1.6
    phase = np.linspace(0.0, 1.0, 40, endpoint=False)
    q, _, _ = tabulated.evaluate(phase * period)
    np.testing.assert_allclose(np.degrees(q), _smooth_cycle(phase), rtol=0, atol=1e-10)
    # a dense table of a smooth cycle is reproduced between the knots too
    mid = (phase + 0.5 / 40) * period
    np.testing.assert_allclose(np.degrees(tabulated.evaluate(mid)[0]), _smooth_cycle(phase + 0.5 / 40),
                               rtol=0, atol=0.01)
    t = np.random.default_rng(1).uniform(0, period, 50)
    for a, b in zip(tabulated.evaluate(t), tabulated.evaluate(t + 3 * period), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)
    # q, dq and ddq continuous across the wrap of the cycle
    eps = 1e-7
    for a, b in zip(tabulated.evaluate(period - eps), tabulated.evaluate(period + eps), strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-4)
    # a table in percent of the cycle describes the same trajectory
    pct = TabulatedReference.from_csv(_write_csv(tmp_path / "pct.csv", "percent", 100 * phase,
                                                 _smooth_cycle(phase)), gait_period=period)
    for a, b in zip(pct.evaluate(t), tabulated.evaluate(t), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)
    assert isinstance(make_reference(str(tmp_path / "pct.csv"), gait_period=period), TabulatedReference)


@pytest.mark.parametrize("bad", [0.0, -2.0, math.nan, math.inf])
def test_fourier_rejects_bad_period(bad):
    with pytest.raises(ValueError, match="gait_period"):
        FourierGait(gait_period=bad)
    with pytest.raises(ValueError, match="gait_period"):
        TabulatedReference(np.linspace(0, 1, 8, endpoint=False), np.zeros((8, 3)), gait_period=bad)


def test_reference_validation_errors(tmp_path):
    with pytest.raises(ValueError, match="w must"):
        FourierGait(w=0.0)
    with pytest.raises(ValueError, match="coefficients"):
        FourierGait(coefficients=np.zeros((3, 4)))
    with pytest.raises(ValueError, match="frequency_hz"):
        SineReference(frequency_hz=0.0)
    with pytest.raises(ValueError, match="amplitude_deg"):
        SineReference(amplitude_deg=(1.0, math.nan, 1.0))
    phase = np.linspace(0, 1, 8, endpoint=False)
    with pytest.raises(ValueError, match="phase"):
        TabulatedReference(phase[::-1], np.zeros((8, 3)))
    with pytest.raises(ValueError, match="angles_deg"):
        TabulatedReference(phase, np.zeros((8, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        TabulatedReference(phase, np.full((8, 3), math.nan))
    with pytest.raises(ValueError, match="first and last"):
        TabulatedReference(np.linspace(0, 1, 8), np.arange(24.0).reshape(8, 3))
    short = _write_csv(tmp_path / "short.csv", "phase", phase[:3], np.zeros((3, 3)))
    with pytest.raises(ValueError, match="at least 4 rows"):
        TabulatedReference.from_csv(short)
    with pytest.raises(ValueError, match="reference must be"):
        make_reference("zigzag")
