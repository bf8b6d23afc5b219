"""Size limits checked before any work, and chunked kernel calls that change no bit."""

from __future__ import annotations

import numpy as np
import pytest

from exo_gym import fields as fl
from exo_gym.sim import limits
from exo_gym.sim.config import SimConfig


@pytest.mark.parametrize("kwargs,word", [
    ({"duration": 1e9}, "duration / dt"),
    ({"dt": 1e-12}, "duration / dt"),
    ({"substeps": 1_000_000_000}, "substeps"),
    ({"substeps": 2**63}, "2**53"),
    ({"duration": 1e308, "dt": 1e-300}, "2**53"),
])
def test_simconfig_refuses_sizes_over_the_limits(kwargs, word):
    with pytest.raises(ValueError) as exc:
        SimConfig(controller="smc", **kwargs)
    assert word in str(exc.value)


def test_limits_can_be_lifted_but_validity_bounds_stay():
    with limits.unlimited():
        cfg = SimConfig(controller="smc", duration=30_000.0)     # 1.5e7 steps: over limits.steps
        assert cfg.n_steps == 15_000_000
        with pytest.raises(ValueError, match="2\\*\\*53"):
            SimConfig(controller="smc", substeps=2**60)
    assert limits.limits_enabled()
    with pytest.raises(limits.LimitError, match="limits.steps"):
        SimConfig(controller="smc", duration=30_000.0)


def test_work_and_memory_are_refused_before_any_seed_is_drawn(monkeypatch):
    cfg = SimConfig(controller="smc", scenario="realistic", duration=1000.0)
    drawn = []
    monkeypatch.setattr(type(cfg.scenario), "draw", lambda *a, **k: drawn.append(1))
    with pytest.raises(limits.LimitError, match="RK4 steps"):
        cfg.check_size(20_000)
    with pytest.raises(limits.LimitError, match="GiB"):
        cfg.run_batch(np.zeros((4000, fl.NGAIN, 3)), list(range(4000)), record=True)
    assert not drawn
    # a recorded realistic episode of 1e7 steps: 7 recorded rows + draws of 3 doubles per step
    big = SimConfig(controller="smc", scenario="realistic", duration=19_000.0)
    assert big.episode_bytes(record=True) > 2 * 2**30
    with pytest.raises(limits.LimitError, match="memory_gib"):
        big.check_size(4, record=True)


@pytest.mark.parametrize("value,name,low,high,ok", [
    (5, "n", 0, None, 5), (np.int64(7), "n", 0, 10, 7), (3.0, "n", 0, None, 3),
    (-1, "n", 0, None, None), (True, "n", 0, None, None), (2.5, "n", 0, None, None),
    (11, "n", 0, 10, None), ("4", "n", 0, None, None), (float("inf"), "n", 0, None, None),
])
def test_check_count(value, name, low, high, ok):
    if ok is None:
        with pytest.raises(ValueError, match=name):
            limits.check_count(value, name, low, high)
    else:
        assert limits.check_count(value, name, low, high) == ok


def test_check_seed_range():
    assert limits.check_seed(2**63 - 1) == 2**63 - 1
    for bad in (-1, 2**63, 1.5):
        with pytest.raises(ValueError, match="seed"):
            limits.check_seed(bad)


@pytest.mark.parametrize("controller,scenario", [("smc_irc", "realistic"), ("stsmc", "stress")])
def test_chunked_kernel_calls_are_bit_identical_to_one_call(controller, scenario, monkeypatch):
    """Ctrl-C needs the kernel cut into calls; cutting must not change a bit of the result."""
    cfg = SimConfig(controller=controller, scenario=scenario, duration=3.0)
    one = cfg.run(seed=3)
    monkeypatch.setattr(limits, "KERNEL_CHUNK_RK4", 251)     # 125 steps per call on 2 threads: not a divisor
    stops = cfg.chunk_stops(1)
    assert len(stops) > 5 and stops[-1] == cfg.n_steps and stops == sorted(stops)
    many = cfg.run(seed=3)
    for key in ("rmse_deg", "chattering_index", "control_energy", "hf_share", "s_p2p"):
        np.testing.assert_array_equal(getattr(many.metrics, key), getattr(one.metrics, key))
    np.testing.assert_array_equal(many.tau, one.tau)
    garr = np.repeat(cfg.gains_array()[1][None], 3, axis=0)
    monkeypatch.setattr(limits, "KERNEL_CHUNK_RK4", 10**9)
    b1 = cfg.run_batch(garr, [1, 2, 3]).metrics
    monkeypatch.setattr(limits, "KERNEL_CHUNK_RK4", 1001)
    b2 = cfg.run_batch(garr, [1, 2, 3]).metrics
    np.testing.assert_array_equal(b1.chattering_index, b2.chattering_index)
    np.testing.assert_array_equal(b1.rmse_deg, b2.rmse_deg)
