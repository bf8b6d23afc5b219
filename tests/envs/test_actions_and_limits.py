"""Hardening of the env and the vector env (issue 10): action dtypes, non-finite actions, long
segments in kernel calls of bounded length (Ctrl-C), and the size of an env refused before
its arrays are allocated."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence

import exo_gym  # noqa: F401  (registers ExoLeg-v0)
from exo_gym import fields as fl
from exo_gym.envs import ExoLegEnv, ExoLegVectorEnv
from exo_gym.envs.core import ExoLegCore, action_array, chunk_steps
from exo_gym.sim import limits
from exo_gym.sim.compiled import kernel_for
from exo_gym.sim.config import SimConfig
from exo_gym.sim.scenario import Scenario

N = 3
#: exactly representable in every real dtype below, so the cast changes no value
VALUES = np.array([[1.0, -1.0], [0.0, 1.0], [-1.0, 0.0]])
UNSIGNED = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
REAL = [np.float16, np.float32, np.float64, np.longdouble, np.int8, np.int32, np.int64, np.uint8,
        np.uint64, np.dtype(">f8"), np.dtype(">i4")]
NOT_REAL = [(np.bool_, "bool"), (np.complex128, "complex128"), (object, "object"), ("U3", "<U3")]


def _values(dtype) -> np.ndarray:
    return UNSIGNED if np.dtype(dtype).kind == "u" else VALUES


def _step_single(actions, mode="schedule"):
    env = ExoLegEnv(mode=mode, duration=0.2)
    env.reset(seed=1)
    return [env.step(a) for a in actions]


# --- dtypes -------------------------------------------------------------------------------------

@pytest.mark.parametrize("dtype", REAL, ids=str)
def test_real_action_dtypes_step_as_float64(dtype):
    vals = _values(dtype)
    want = _step_single(vals)
    assert data_equivalence(_step_single(vals.astype(dtype)), want, exact=True)
    # the vector env: the same values, the same batch
    got, ref = (ExoLegVectorEnv(N, mode="schedule", duration=0.2) for _ in range(2))
    got.reset(seed=2)
    ref.reset(seed=2)
    assert data_equivalence(got.step(vals.astype(dtype)), ref.step(vals), exact=True)


@pytest.mark.parametrize("dtype, name", NOT_REAL, ids=lambda x: str(x))
@pytest.mark.parametrize("mode", ["episodic", "schedule"])
def test_other_action_dtypes_raise_type_error_naming_the_dtype(dtype, name, mode):
    single = ExoLegEnv(mode=mode, duration=0.2)
    single.reset(seed=0)
    venv = gym.make_vec("exo_gym:ExoLeg-v0", num_envs=N, mode=mode, duration=0.2)
    venv.reset(seed=0)
    for env, a in ((single, np.zeros(2).astype(dtype)), (venv, np.zeros((N, 2)).astype(dtype))):
        with pytest.raises(TypeError, match=f"dtype {name}") as info:
            env.step(a)
        assert "\n" not in str(info.value) and len(str(info.value)) < 120
    # nothing ran: the envs still step
    assert single.step(np.zeros(2))[2] == (mode == "episodic")
    venv.step(np.zeros((N, 2)))


def test_action_array_keeps_float32_and_float64():
    for dt in (np.float32, np.float64):
        a = np.zeros(2, dt)
        assert action_array(a) is a
    assert action_array([1, 0]).dtype == np.float64
    with pytest.raises(TypeError, match="actions must hold real numbers"):
        action_array([True, False], "actions")
    with pytest.raises(TypeError, match="dtype object"):
        action_array([0.5, None])


# --- non-finite actions --------------------------------------------------------------------------

@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("mode", ["episodic", "schedule"])
def test_non_finite_actions_are_refused_before_the_kernel_runs(bad, mode):
    env = ExoLegEnv(mode=mode, duration=0.2)
    env.reset(seed=4)
    before = env.core.states.copy()
    with pytest.raises(ValueError, match="action must be finite"):
        env.step(np.array([0.1, bad], np.float32))
    assert np.array_equal(env.core.states, before, equal_nan=True)
    fresh = ExoLegEnv(mode=mode, duration=0.2)
    fresh.reset(seed=4)
    a = np.array([0.1, 0.2], np.float32)
    assert data_equivalence(env.step(a), fresh.step(a), exact=True)

    venv = ExoLegVectorEnv(N, mode=mode, duration=0.2)
    venv.reset(seed=4)
    before = venv.core.states.copy()
    acts = np.zeros((N, 2), np.float32)
    acts[2, 0] = bad
    with pytest.raises(ValueError, match=r"finite.*sub-environment 2"):
        venv.step(acts)
    assert np.array_equal(venv.core.states, before, equal_nan=True)


# --- long segments in bounded kernel calls ------------------------------------------------------

def test_chunk_steps_is_the_rule_of_simconfig_chunk_stops(monkeypatch):
    sim = SimConfig(duration=10.0)
    for batch in (1, 2, 7, 64, 10**6):
        stops = sim.chunk_stops(batch)
        assert chunk_steps(sim, batch) == stops[0]
    monkeypatch.setattr(limits, "KERNEL_CHUNK_RK4", 400)
    assert chunk_steps(sim, 1) == sim.chunk_stops(1)[0] < sim.n_steps


def _counting(monkeypatch, controller="smc_irc") -> dict:
    kn = kernel_for(controller)
    calls = {"run_segment": 0, "run_batch": 0, "run_batch_rows": 0}
    for name in calls:
        real = getattr(kn, name)

        def call(*args, _real=real, _name=name):
            calls[_name] += 1
            return _real(*args)
        monkeypatch.setattr(kn, name, call)
    return calls


@pytest.mark.parametrize("mode, kw", [("episodic", {}), ("schedule", {"decision_steps": 250})])
def test_long_segments_run_in_chunks_with_identical_results(monkeypatch, mode, kw):
    """A segment longer than the chunk (a whole 1 s episode, or 250-step decisions) runs in
    several kernel calls, so Ctrl-C is seen between them; the transitions do not change."""
    tight = Scenario(name="tight", error_bound_deg=0.6)       # failures, rows out of step
    acts = np.random.default_rng(0).uniform(-1, 1, (4, N, 2))

    def run(single: bool):
        env = ExoLegEnv(mode=mode, duration=1.0, scenario=tight, **kw) if single else \
            ExoLegVectorEnv(N, mode=mode, duration=1.0, scenario=tight, **kw)
        out = [env.reset(seed=5)]
        for a in acts:
            if single:
                out.append(env.step(a[0]))
                if out[-1][2] or out[-1][3]:
                    out.append(env.reset())
            else:
                out.append(env.step(a))
        return out, env

    want = {single: run(single)[0] for single in (True, False)}
    monkeypatch.setattr(limits, "KERNEL_CHUNK_RK4", 400)     # 200 steps a call on 2 threads
    calls = _counting(monkeypatch)
    for single in (True, False):
        before = sum(calls.values())
        got, env = run(single)
        assert env.unwrapped.core._chunk < 250
        assert data_equivalence(got, want[single], exact=True)
        # each env (the single one through its fast schedule step or a batch of one) in more
        # kernel calls than steps
        assert sum(calls.values()) - before > len(acts)
    assert calls["run_segment"] > 0 if mode == "schedule" else calls["run_segment"] == 0


def test_out_of_step_rows_run_in_chunks(monkeypatch):
    monkeypatch.setattr(limits, "KERNEL_CHUNK_RK4", 400)
    env = ExoLegVectorEnv(N, mode="schedule", duration=1.0, decision_steps=300, autoreset_mode="NextStep")
    env.reset(seed=0)
    env.step(np.zeros((N, 2)))
    env.reset(options={"reset_mask": np.array([True, False, False])})
    calls = _counting(monkeypatch)
    env.step(np.zeros((N, 2)))
    assert calls["run_batch_rows"] >= 2
    assert list(env.core.states[:, fl.S_K]) == [300, 500, 500]


# --- the env's size, refused before allocating --------------------------------------------------

@pytest.fixture
def limits_on(monkeypatch):
    monkeypatch.setattr(limits, "_enabled", True)
    return monkeypatch


@pytest.mark.parametrize("make", [
    lambda: ExoLegVectorEnv(4, duration=1.0, render_mode="rgb_array"),           # the recording
    lambda: ExoLegEnv(duration=1.0, render_mode="rgb_array"),
    lambda: ExoLegVectorEnv(64, duration=1.0, scenario="realistic", j_fail=60.0),   # the draws x envs
])
def test_env_arrays_over_the_memory_limit_are_refused(limits_on, make):
    limits_on.setitem(limits.LIMITS, "memory_gib", 40e3 / 2**30)     # 40 kB
    with pytest.raises(limits.LimitError, match="memory_gib"):
        make()
    with limits.unlimited():
        make()


def test_env_within_the_limits_is_built(limits_on):
    limits_on.setitem(limits.LIMITS, "memory_gib", 40e3 / 2**30)
    ExoLegVectorEnv(4, duration=1.0)         # no recording, nominal: no per-step arrays


def test_batch_work_over_the_limit_is_refused(limits_on):
    limits_on.setitem(limits.LIMITS, "work", 8 * 500 * 4 - 1)     # 8 episodes of 500 steps x 4 substeps
    with pytest.raises(limits.LimitError, match="limits.work"):
        ExoLegCore(8, duration=1.0)
    ExoLegCore(4, duration=1.0)


@pytest.mark.parametrize("kw,match", [({"duration": True}, "duration"), ({"dt": True}, "dt"),
                                      ({"w_rmse": True}, "w_rmse"),
                                      ({"mode": "schedule", "decision_steps": 10**12}, "decision_steps")])
def test_booleans_and_oversized_decisions_are_refused(kw, match):
    """``True`` is not a duration, a control period or a weight (it ran as 1); a schedule decision
    longer than the episode is refused (it ran as one decision over the whole episode)."""
    with pytest.raises(ValueError, match=rf"^{match} must be"):
        gym.make("ExoLeg-v0", **{"duration": 0.2, **kw})
