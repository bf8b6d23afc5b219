"""The native vector env against Gymnasium's SyncVectorEnv of single ExoLeg envs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode

import exo_gym  # noqa: F401  (registers ExoLeg-v0)
from exo_gym import fields as fl
from exo_gym.envs import ExoLegVectorEnv
from exo_gym.sim.compiled import kernel_for
from exo_gym.sim.scenario import Scenario

N = 4


def pair(**kw):
    """The native vector env with its default autoreset mode, and SyncVectorEnv with the same."""
    native = gym.make_vec("exo_gym:ExoLeg-v0", num_envs=N, **kw)
    sync = gym.make_vec("exo_gym:ExoLeg-v0", num_envs=N, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": native.autoreset_mode}, **kw)
    return native, sync


def assert_same_transitions(native, sync, steps, seed=3, dim=2):
    assert data_equivalence(native.reset(seed=seed), sync.reset(seed=seed), exact=True)
    rng = np.random.default_rng(seed)
    ended = 0
    for t in range(steps):
        a = rng.uniform(-1, 1, (N, dim)).astype(np.float32)
        got, want = native.step(a), sync.step(a)
        for name, x, y in zip(("obs", "reward", "terminated", "truncated", "info"), got, want, strict=True):
            assert data_equivalence(x, y, exact=True), f"step {t}: {name} differs"
        ended += int(np.sum(got[2] | got[3]))
    return ended


def test_make_vec_builds_the_native_vector_env():
    env = gym.make_vec("exo_gym:ExoLeg-v0", num_envs=N, mode="schedule", duration=0.2)
    assert isinstance(env, ExoLegVectorEnv)
    assert env.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert env.action_space.shape == (N, 2) and env.single_action_space.shape == (2,)
    assert env.observation_space.shape == (N, 16)
    obs, _ = env.reset(seed=0)
    assert obs in env.observation_space


@pytest.mark.parametrize("mode", ["episodic", "schedule"])
def test_transitions_equal_single_envs_with_the_same_seeds(mode):
    native, sync = pair(mode=mode, duration=0.2, scenario="realistic")
    ended = assert_same_transitions(native, sync, steps=25)
    assert ended > 0        # autoresets were exercised


@pytest.mark.parametrize("mode", ["episodic", "schedule"])
def test_transitions_equal_with_failures_and_episodes_out_of_step(mode):
    tight = Scenario(name="tight", error_bound_deg=0.6)     # some gains fail, at various times
    native, sync = pair(mode=mode, duration=0.4, scenario=tight)
    assert_same_transitions(native, sync, steps=60)
    times = native.core.states[:, fl.S_K]
    assert mode == "episodic" or len(np.unique(times)) > 1


def test_partial_reset_mask_matches_sync():
    native, sync = pair(mode="schedule", duration=0.2)
    assert data_equivalence(native.reset(seed=5), sync.reset(seed=5), exact=True)
    a = np.zeros((N, 2), np.float32)
    for _ in range(3):
        assert data_equivalence(native.step(a), sync.step(a), exact=True)
    mask = np.array([True, False, True, False])
    got = native.reset(options={"reset_mask": mask})
    want = sync.reset(options={"reset_mask": mask.copy()})
    assert data_equivalence(got, want, exact=True)
    for _ in range(3):
        assert data_equivalence(native.step(a), sync.step(a), exact=True)


def test_one_batched_kernel_call_per_step(monkeypatch):
    kn = kernel_for("smc_irc")      # the default controller's compiled kernel
    calls = {"run_batch": 0, "rows": 0, "run_segment": 0}

    def counting(name, real):
        def call(*args):
            calls[name] += 1
            return real(*args)
        return call

    monkeypatch.setattr(kn, "run_batch", counting("run_batch", kn.run_batch))
    monkeypatch.setattr(kn, "run_batch_rows", counting("rows", kn.run_batch_rows))
    monkeypatch.setattr(kn, "run_segment", counting("run_segment", kn.run_segment))
    env = gym.make_vec("exo_gym:ExoLeg-v0", num_envs=N, mode="schedule", duration=0.2)
    calls.update(run_batch=0, rows=0, run_segment=0)   # construction computes the reward scales
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.zeros((N, 2), np.float32))
    assert calls == {"run_batch": 5, "rows": 0, "run_segment": 0}
    # out of step after a partial reset: still one call per step, with a stop per row
    env.reset(options={"reset_mask": np.array([True, False, False, False])})
    for _ in range(3):
        env.step(np.zeros((N, 2), np.float32))
    assert calls == {"run_batch": 5, "rows": 3, "run_segment": 0}
    assert list(env.unwrapped.core.states[:, fl.S_K]) == [30, 80, 80, 80]


@pytest.mark.parametrize("kw, name", [
    ({"num_envs": 0}, "num_envs"),
    ({"num_envs": 2, "render_mode": "human"}, "render_mode"),
    ({"num_envs": 2, "autoreset_mode": "bogus"}, "autoreset_mode"),
    ({"num_envs": 2, "max_episode_steps": 0}, "max_episode_steps"),
    ({"num_envs": 2, "mode": "bogus"}, "mode"),
])
def test_invalid_arguments(kw, name):
    with pytest.raises(ValueError, match=name):
        ExoLegVectorEnv(duration=0.2, **kw)


def test_invalid_actions_and_reset_options():
    env = ExoLegVectorEnv(num_envs=N, mode="schedule", duration=0.2)
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(seed=0, options={"reset_mask": np.array([True, False, True, False])})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="actions"):
        env.step(np.zeros((N, 3), np.float32))
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=[1, 2])


# --- the default autoreset mode: SAME_STEP in episodic mode, NEXT_STEP in schedule mode --------

@pytest.mark.parametrize("how", ["make_vec", "class"])
def test_default_autoreset_mode_follows_the_mode(how):
    def make(**kw):
        if how == "make_vec":
            return gym.make_vec("exo_gym:ExoLeg-v0", num_envs=2, duration=0.2, **kw)
        return ExoLegVectorEnv(2, duration=0.2, **kw)

    for kw, want in [({}, AutoresetMode.SAME_STEP), ({"mode": "episodic"}, AutoresetMode.SAME_STEP),
                     ({"mode": "schedule"}, AutoresetMode.NEXT_STEP),
                     ({"mode": "episodic", "autoreset_mode": "NextStep"}, AutoresetMode.NEXT_STEP),
                     ({"mode": "schedule", "autoreset_mode": AutoresetMode.SAME_STEP},
                      AutoresetMode.SAME_STEP)]:
        env = make(**kw)
        assert env.autoreset_mode is want and env.metadata["autoreset_mode"] is want, kw


def test_default_episodic_batch_yields_n_real_episodes_every_step():
    """No reset steps: every step of an episodic batch of N ends N episodes with their reward,
    final observation and final info where Gymnasium puts them."""
    env = gym.make_vec("exo_gym:ExoLeg-v0", num_envs=N, duration=0.2, scenario="realistic")
    obs, info = env.reset(seed=0)
    seeds = [info["scenario_seed"]]
    for _ in range(4):
        nxt, reward, terminated, truncated, info = env.step(np.zeros((N, 2), np.float32))
        assert terminated.all() and not truncated.any() and (reward < 0).all()
        assert info["_final_obs"].all() and info["_final_info"].all()
        assert np.allclose(info["final_info"]["J"], -reward)
        assert all(np.array_equal(info["final_obs"][i], obs[i]) for i in range(N))
        seeds.append(info["scenario_seed"])
        obs = nxt
    assert len(set(np.concatenate(seeds).tolist())) == 5 * N


def test_next_step_stays_available_in_episodic_mode():
    env = gym.make_vec("exo_gym:ExoLeg-v0", num_envs=N, duration=0.2, autoreset_mode=AutoresetMode.NEXT_STEP)
    env.reset(seed=0)
    a = np.zeros((N, 2), np.float32)
    first, second = env.step(a), env.step(a)
    assert first[2].all() and (first[1] < 0).all()
    assert not second[2].any() and (second[1] == 0).all()      # the reset step
    assert "final_obs" not in first[4]
