"""The single env's fast schedule step (``ExoLegCore.step_row0``) against the batch step.

The reference is the generic path of a batch of one: :meth:`ExoLegCore.step` (the batch
compiled helpers), :meth:`ExoLegCore.row_info` and :meth:`ExoLegCore.end_info`.  Every
output must agree to the bit, including the info's keys, order and types.
"""

from __future__ import annotations

import numpy as np
import pytest

import exo_gym  # noqa: F401  (registers ExoLeg-v0)
from exo_gym.envs import ExoLegEnv
from exo_gym.envs.core import ENDED, FAILED, M_REWARD, M_STATUS, action_array
from exo_gym.sim.scenario import Scenario


def _reference_step(env: ExoLegEnv, action) -> tuple:
    """The transition of ``env.step(action)`` through the batch path of the core."""
    core = env.core
    obs, met, g, end = core.step(action_array(action).reshape(1, core.dim))
    m = met[0]
    info = core.row_info(m, g[0])
    status = int(m[M_STATUS])
    if end is not None:
        core.end_info(info, end, 0)
    return obs[0], float(m[M_REWARD]), status == FAILED, status == ENDED, info


def _assert_same(fast: tuple, ref: tuple) -> None:
    obs, reward, term, trunc, info = fast
    robs, rreward, rterm, rtrunc, rinfo = ref
    assert type(obs) is np.ndarray and obs.dtype == np.float32 and obs.shape == robs.shape
    assert obs.tobytes() == robs.tobytes()
    assert type(reward) is float and np.float64(reward).tobytes() == np.float64(rreward).tobytes()
    assert type(term) is bool and type(trunc) is bool and (term, trunc) == (rterm, rtrunc)
    assert list(info) == list(rinfo)
    assert list(info["gains"]) == list(rinfo["gains"])
    for key in ("rmse_deg", "chattering_index", "control_energy"):
        assert info[key].dtype == np.float64 and info[key].shape == (3,)
        assert info[key].tobytes() == rinfo[key].tobytes()
    for name, v in rinfo["gains"].items():
        assert info["gains"][name].dtype == np.float64 and info["gains"][name].shape == (3,)
        assert info["gains"][name].tobytes() == v.tobytes()
    for key in set(rinfo) - {"rmse_deg", "chattering_index", "control_energy", "gains"}:
        assert type(info[key]) is type(rinfo[key])
        assert info[key] == rinfo[key] or (info[key] != info[key] and rinfo[key] != rinfo[key])


@pytest.mark.parametrize("kw", [
    {"controller": "smc_irc"},
    {"controller": "smc", "per_joint": True},
    {"controller": "stsmc", "params": "all", "decision_steps": 7},           # 3 x 3 coordinates
    {"controller": "smc_irc", "scenario": Scenario(name="tight", error_bound_deg=0.6)},   # failures
    {"controller": "smc", "scenario": "realistic", "w_en": 0.5},
])
def test_fast_step_is_the_batch_step_bit_for_bit(kw):
    fast = ExoLegEnv(mode="schedule", duration=0.3, **kw)
    ref = ExoLegEnv(mode="schedule", duration=0.3, **kw)
    rng = np.random.default_rng(0)
    dtypes = (np.float32, np.float64, np.float16, np.int64)
    ends = {"terminated": 0, "truncated": 0}
    for episode in range(4):
        o, _ = fast.reset(seed=episode)
        ro, _ = ref.reset(seed=episode)
        assert o.tobytes() == ro.tobytes()
        done = False
        while not done:
            a = rng.uniform(-1.5, 1.5, fast.core.dim)      # clipped entries included
            a = a.astype(dtypes[rng.integers(len(dtypes))])
            if rng.random() < 0.2:
                a = np.repeat(a, 2)[::2]                    # a strided view: another layout
            out = fast.step(a)
            _assert_same(out, _reference_step(ref, a))
            done = out[2] or out[3]
            if done:
                ends["terminated" if out[2] else "truncated"] += 1
        assert fast.core.ended[0] and ref.core.ended[0]
        np.testing.assert_array_equal(fast.core.states, ref.core.states)
    if isinstance(kw.get("scenario"), Scenario):
        assert ends["terminated"] > 0, "the tight scenario should fail some episodes"
    if "scenario" not in kw:
        assert ends["truncated"] > 0        # nominal: episodes reach their end


def test_fast_step_in_several_kernel_calls_is_the_one_call_step():
    """A segment longer than the core's chunk runs in several kernel calls (bit-identical)."""
    fast = ExoLegEnv(mode="schedule", duration=0.2, scenario=Scenario(name="tight", error_bound_deg=0.6))
    ref = ExoLegEnv(mode="schedule", duration=0.2, scenario=Scenario(name="tight", error_bound_deg=0.6))
    fast.core._chunk = 3        # before the first step: the fast step reads it once
    rng = np.random.default_rng(1)
    for episode in range(3):
        fast.reset(seed=episode)
        ref.reset(seed=episode)
        done = False
        while not done:
            a = rng.uniform(-1, 1, fast.core.dim)
            out = fast.step(a)
            _assert_same(out, _reference_step(ref, a))
            done = out[2] or out[3]
    assert not fast.core._row0_step[-1]     # it did take the chunked path


def test_fast_step_returns_fresh_arrays():
    env = ExoLegEnv(mode="schedule", duration=0.2)
    env.reset(seed=0)
    obs, _, _, _, info = env.step(np.full(env.core.dim, 0.5, np.float32))
    kept = (obs.copy(), {k: np.copy(v) for k, v in info.items() if k != "gains"},
            {k: v.copy() for k, v in info["gains"].items()})
    obs2, _, _, _, info2 = env.step(np.full(env.core.dim, -0.5, np.float32))
    assert obs.tobytes() == kept[0].tobytes()
    for k, v in kept[1].items():
        assert np.array_equal(info[k], v)
    for k, v in kept[2].items():
        assert np.array_equal(info["gains"][k], v)
        assert not np.shares_memory(info["gains"][k], info2["gains"][k])
    assert not np.shares_memory(obs, obs2)
    assert not np.shares_memory(info["rmse_deg"], info2["rmse_deg"])
    info2["gains"]["wn"][:] = 0.0          # writing a returned array changes nothing of the env's
    obs3, _, _, _, info3 = env.step(np.full(env.core.dim, -0.5, np.float32))
    ref = ExoLegEnv(mode="schedule", duration=0.2)
    ref.reset(seed=0)
    for a in (0.5, -0.5, -0.5):
        robs, *_ = _reference_step(ref, np.full(ref.core.dim, a, np.float32))
    assert obs3.tobytes() == robs.tobytes()


def test_fast_step_refuses_a_non_finite_action_and_runs_nothing():
    env = ExoLegEnv(mode="schedule", duration=0.2)
    env.reset(seed=0)
    env.step(np.zeros(env.core.dim))
    before = env.core.states.copy()
    for bad in (np.array([np.nan, 0.0]), np.array([0.0, np.inf], np.float32)):
        with pytest.raises(ValueError, match="finite"):
            env.step(bad)
        np.testing.assert_array_equal(env.core.states, before)
    ref = ExoLegEnv(mode="schedule", duration=0.2)
    ref.reset(seed=0)
    _reference_step(ref, np.zeros(ref.core.dim))
    _assert_same(env.step(np.full(env.core.dim, 0.25)), _reference_step(ref, np.full(ref.core.dim, 0.25)))


def test_fast_step_state_pickles():
    """The fast step's lazily built constants (and its generated info builder) survive pickling."""
    import pickle

    env = ExoLegEnv(mode="schedule", duration=0.2, controller="stsmc")
    env.reset(seed=3)
    env.step(np.full(env.core.dim, 0.3))
    copy = pickle.loads(pickle.dumps(env))
    for a in (0.1, -0.7, 1.0):
        _assert_same(copy.step(np.full(copy.core.dim, a)), env.step(np.full(env.core.dim, a)))
