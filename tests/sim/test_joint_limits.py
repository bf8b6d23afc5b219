"""The joint-limits channel (the wearer's range of motion): end-stop torque, metric, failure and
observation, against the independent Python loop and by property."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_gym import fields as fl
from exo_gym.physics.plant import end_stop
from exo_gym.sim.config import SimConfig
from exo_gym.sim.pyref import simulate_python
from exo_gym.sim.scenario import Scenario

DURATION = 0.6     # the hip meets the stop at 0.5 s; held there, the loop amplifies rounding
# the paper's hip reference goes down to -16.4 deg near t = 0.6 s: a limit at -14 deg is met
TIGHT = dict(rom_upper_deg=(120.0, 135.0, 50.0), rom_lower_deg=(-14.0, -10.0, -20.0),
             rom_stiffness=(200.0, 200.0, 100.0), rom_damping=(1.0, 1.0, 0.5), rom_margin_deg=5.0)


def _scenario(**kw) -> Scenario:
    return Scenario(joint_limits=True, **{**TIGHT, **kw})


def _pyref_limits(sc: Scenario) -> dict:
    return {"lower_deg": sc.rom_lower_deg, "upper_deg": sc.rom_upper_deg, "stiffness": sc.rom_stiffness,
            "damping": sc.rom_damping, "margin_deg": sc.rom_margin_deg}


@pytest.mark.parametrize("controller", ["smc", "smc_irc"])
def test_kernel_equals_python_reference_at_the_stop(controller):
    sc = _scenario()
    res = SimConfig(controller=controller, scenario=sc, duration=DURATION).run(seed=0)
    py = simulate_python(controller, duration=DURATION, joint_limits=_pyref_limits(sc))
    assert not res.failed and not py["failed"]
    m = res.metrics
    assert m.rom_time_s[0] > 0.05 and m.rom_peak_deg[0] > 0.1      # the hip meets the stop
    assert np.all(m.rom_time_s[1:] == 0.0) and np.all(m.rom_peak_deg[1:] == 0.0)
    np.testing.assert_allclose(res.q, py["q"], rtol=0, atol=1e-9)
    # the boundary layer maps a q difference to torque by about M K lam / phi (1e4-1e5 Nm/rad):
    # the 1e-12 rad the two loops differ by at the stop is 1e-7 of the torque
    np.testing.assert_allclose(res.tau, py["tau"], rtol=0, atol=1e-7 * np.abs(py["tau"]).max())
    np.testing.assert_allclose(m.rom_time_s, py["rom_time_s"], rtol=1e-12)
    np.testing.assert_allclose(m.rom_peak_deg, py["rom_peak_deg"], rtol=1e-7)
    # the stop changed the motion: without it the hip tracks through -14 deg
    free = SimConfig(controller=controller, duration=DURATION).run()
    assert np.max(np.abs(free.q - res.q)) > 1e-4


def test_inside_the_range_the_channel_changes_no_bit():
    """Default limits (AAOS ranges) hold the paper's gait: the run is the run without the channel."""
    on = SimConfig(controller="smc", scenario=Scenario(joint_limits=True), duration=DURATION).run()
    off = SimConfig(controller="smc", duration=DURATION).run()
    assert on.q.tobytes() == off.q.tobytes() and on.tau.tobytes() == off.tau.tobytes()
    assert on.metrics.rmse_deg.tobytes() == off.metrics.rmse_deg.tobytes()
    assert np.all(on.metrics.rom_time_s == 0.0) and np.all(on.metrics.rom_peak_deg == 0.0)
    assert off.metrics.channels == {} and "rom_time_s" not in off.metrics.to_dict()
    assert "rom_time_s" in on.metrics.to_dict()


def test_beyond_the_margin_the_episode_fails_with_its_own_reason():
    sc = _scenario(rom_lower_deg=(-12.0, -10.0, -20.0), rom_margin_deg=2.0)
    res = SimConfig(controller="smc", scenario=sc, duration=DURATION).run()
    py = simulate_python("smc", duration=DURATION, joint_limits=_pyref_limits(sc))
    m = res.metrics
    assert m.failed and m.fail_reason == fl.FAIL_REASONS[4]
    assert py["failed"] and py["steps"] == m.steps
    assert m.rom_peak_deg[0] > 2.0          # the excursion that failed is in the peak
    np.testing.assert_allclose(m.fail_time, m.steps * 0.002, rtol=1e-12)


@settings(max_examples=300, deadline=None)
@given(q=st.floats(-3.0, 3.0), dq=st.floats(-20.0, 20.0), lo=st.floats(-2.0, 0.0),
       width=st.floats(0.1, 3.0), k=st.floats(0.0, 1e3), b=st.floats(0.0, 10.0))
def test_the_stop_pushes_back_and_never_pulls(q, dq, lo, width, k, b):
    hi = lo + width
    t = end_stop.py_func(q, dq, lo, hi, k, b)
    if lo <= q <= hi:
        assert t == 0.0
    elif q > hi:
        assert t <= 0.0 and t == min(0.0, -k * (q - hi) - b * dq)
    else:
        assert t >= 0.0 and t == max(0.0, k * (lo - q) - b * dq)
    assert end_stop(q, dq, lo, hi, k, b) == pytest.approx(t, rel=1e-12, abs=1e-12)


def test_per_episode_limits_are_drawn_seeded_and_leave_the_other_draws_alone():
    base = Scenario(name="x", mass_range=0.2, muscle_rms=1.0)
    sc = base.replace(joint_limits=True, rom_spread_deg=4.0)
    cfg = SimConfig(controller="smc", scenario=sc, duration=0.2)
    st0, _, exo, _, d = cfg.episode_inputs(7)
    again = cfg.episode_inputs(7)[0]
    assert st0.tobytes() == again.tobytes()
    lo, hi = fl.state_get(st0, "rom_lo"), fl.state_get(st0, "rom_hi")
    shift = np.degrees(np.concatenate([lo, hi])) - np.concatenate([sc.rom_lower_deg, sc.rom_upper_deg])
    assert np.all(np.abs(shift) <= 4.0) and np.any(np.abs(shift) > 0.0)
    np.testing.assert_allclose(d.observation[10:], shift, atol=1e-9)
    other = SimConfig(controller="smc", scenario=base, duration=0.2).episode_inputs(7)
    assert other[2].tobytes() == exo.tobytes()                     # muscle torque unchanged
    np.testing.assert_array_equal(other[4].observation, d.observation[:10])
    seeds = [cfg.episode_inputs(s)[0] for s in range(40)]
    spread = np.degrees(np.array([fl.state_get(x, "rom_hi") for x in seeds])) - sc.rom_upper_deg
    assert spread.min() < -2.0 and spread.max() > 2.0              # uniform over +-4 deg


def test_the_observation_shows_the_drawn_limits_when_observable():
    import gymnasium as gym

    import exo_gym.envs  # noqa: F401  (registers ExoLeg-v0)

    sc = Scenario(joint_limits=True, rom_spread_deg=4.0, mass_range=0.1)
    env = gym.make("ExoLeg-v0", scenario=sc, duration=0.2).unwrapped
    plain = gym.make("ExoLeg-v0", scenario=sc.replace(joint_limits=False), duration=0.2).unwrapped
    assert env.observation_space.shape[0] == plain.observation_space.shape[0] + 6
    obs, _ = env.reset(seed=3)
    draw = env.core.sim.draw(int(env.core.scenario_seeds[0]))      # the draw of this reset
    assert np.all(np.abs(obs[-6:]) <= 1.0) and np.any(obs[-6:] != 0.0)
    np.testing.assert_allclose(obs[-6:], draw.observation[10:] / 4.0, rtol=1e-6)
    hidden = gym.make("ExoLeg-v0", scenario=sc.replace(observable=False), duration=0.2).unwrapped
    assert np.all(hidden.reset(seed=3)[0][-6:] == 0.0)


@pytest.mark.parametrize("change, field", [
    (dict(rom_upper_deg=(-40.0, 135.0, 50.0)), "rom_upper_deg"),
    (dict(rom_lower_deg=(math.nan, 0.0, 0.0)), "rom_lower_deg"),
    (dict(rom_stiffness=-1.0), "rom_stiffness"),
    (dict(rom_damping=math.inf), "rom_damping"),
    (dict(rom_margin_deg=0.0), "rom_margin_deg"),
    (dict(rom_spread_deg=80.0), "rom_spread_deg"),
    (dict(joint_limits=1), "joint_limits"),
])
def test_bad_settings_are_refused_naming_the_field(change, field):
    with pytest.raises(ValueError, match=f"scenario.{field} "):
        Scenario(**{"joint_limits": True, **change})
