"""ExoLeg-v0 inside third-party RL code: the registered step limit, Gymnasium's wrappers, spec JSON,
and the native vector env against ``SyncVectorEnv`` (seeding, argument errors, autoreset modes)."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers import TimeAwareObservation

import exo_gym  # noqa: F401  (registers ExoLeg-v0)
from exo_gym.envs import ExoLegEnv
from exo_gym.sim.scenario import Scenario

N = 4
SAME = AutoresetMode.SAME_STEP


def native_and_sync(autoreset_mode=AutoresetMode.NEXT_STEP, **kw):
    native = gym.make_vec("exo_gym:ExoLeg-v0", num_envs=N, autoreset_mode=autoreset_mode, **kw)
    sync = gym.make_vec("exo_gym:ExoLeg-v0", num_envs=N, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": autoreset_mode}, **kw)
    return native, sync


def step_both(native, sync, steps, seed=3):
    """Step both with the same random actions; every step's five outputs must be identical."""
    assert data_equivalence(native.reset(seed=seed), sync.reset(seed=seed), exact=True)
    rng = np.random.default_rng(seed)
    out = []
    for t in range(steps):
        a = rng.uniform(-1, 1, native.action_space.shape).astype(np.float32)
        got, want = native.step(a), sync.step(a)
        for name, x, y in zip(("obs", "reward", "terminated", "truncated", "info"), got, want, strict=True):
            assert data_equivalence(x, y, exact=True), f"step {t}: {name} differs"
        out.append(got)
    return out


# --- the registered step limit ----------------------------------------------------------------

def test_registered_step_limit_is_the_default_schedule_episode():
    assert gym.spec("ExoLeg-v0").max_episode_steps == 500
    assert ExoLegEnv(mode="schedule").max_episode_steps == 500      # 10 s / (10 x 2 ms)
    assert ExoLegEnv(mode="schedule", duration=0.3, decision_steps=7).max_episode_steps == 22   # ceil
    assert ExoLegEnv(mode="episodic").max_episode_steps == 1


@pytest.mark.parametrize("mode", ["episodic", "schedule"])
def test_time_limit_changes_no_transition_of_a_full_default_episode(mode):
    made = gym.make("exo_gym:ExoLeg-v0", mode=mode)
    assert made.spec.max_episode_steps == 500
    bare = ExoLegEnv(mode=mode)
    assert data_equivalence(made.reset(seed=1), bare.reset(seed=1), exact=True)
    rng = np.random.default_rng(1)
    for t in range(bare.max_episode_steps):
        a = rng.uniform(-0.2, 0.2, bare.action_space.shape).astype(np.float32)   # near Table 3: no failure
        got, want = made.step(a), bare.step(a)
        assert data_equivalence(got, want, exact=True), f"step {t}"
        assert (got[2] or got[3]) == (t == bare.max_episode_steps - 1)    # the env ends it, at the limit


def test_time_aware_observation_and_pickled_wrapper_stack():
    made = gym.make("exo_gym:ExoLeg-v0", mode="schedule", duration=0.1)
    copy = TimeAwareObservation(pickle.loads(pickle.dumps(made)))   # (the wrapper itself holds a lambda)
    env = TimeAwareObservation(made)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (17,) and obs[-1] == 0
    assert data_equivalence(copy.reset(seed=0)[0], obs, exact=True)
    a = np.full(2, 0.3, np.float32)
    assert data_equivalence(env.step(a), copy.step(a), exact=True)
    assert env.step(a)[0][-1] == 2

    venv = gym.make_vec("exo_gym:ExoLeg-v0", num_envs=2, vectorization_mode="sync",
                        wrappers=[TimeAwareObservation], mode="schedule", duration=0.1)
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (2, 17)
    obs = venv.step(np.zeros((2, 2), np.float32))[0]
    assert list(obs[:, -1]) == [1, 1]


def test_native_vector_env_applies_a_time_limit_as_sync_does():
    with pytest.warns(UserWarning, match="truncates every episode"):
        native, sync = native_and_sync(mode="schedule", duration=0.2, max_episode_steps=4)
    assert native.max_episode_steps == 4
    out = step_both(native, sync, steps=12)
    assert [bool(o[3][0]) for o in out] == [False, False, False, True, False] * 2 + [False, False]


# --- spec JSON ---------------------------------------------------------------------------------

def test_spec_with_tuple_arguments_round_trips_through_json():
    env = gym.make("exo_gym:ExoLeg-v0", mode="schedule", duration=0.1, bounds={"wn": (20.0, 300.0)},
                   params=("wn", "zeta"))
    spec = env.spec
    assert EnvSpec.from_json(spec.to_json()) == spec
    assert spec.kwargs["bounds"] == {"wn": [20.0, 300.0]}
    again = gym.make(EnvSpec.from_json(spec.to_json()))
    a = np.full(2, 0.4, np.float32)
    assert data_equivalence(env.reset(seed=2), again.reset(seed=2), exact=True)
    assert data_equivalence(env.step(a), again.step(a), exact=True)

    # objects given as arguments (a Scenario, a gains object) are stored as the dicts the env takes
    gains = ExoLegEnv(duration=0.1).action_to_gains(np.array([0.2, -0.3]))
    env = gym.make("exo_gym:ExoLeg-v0", duration=0.2, scenario=Scenario(name="tight", error_bound_deg=0.6),
                   gains=gains)
    spec = EnvSpec.from_json(env.spec.to_json())
    assert spec == env.spec
    again = gym.make(spec)
    assert data_equivalence(env.reset(seed=2), again.reset(seed=2), exact=True)
    assert data_equivalence(env.step(a), again.step(a), exact=True)

    venv = gym.make_vec("exo_gym:ExoLeg-v0", num_envs=2, autoreset_mode=SAME, bounds={"wn": (20.0, 300.0)},
                        duration=0.1)
    assert EnvSpec.from_json(venv.spec.to_json()) == venv.spec
    assert gym.make_vec(EnvSpec.from_json(venv.spec.to_json())).autoreset_mode is SAME


# --- the native vector env's contract, against SyncVectorEnv ---------------------------------

def test_np_random_seed_is_one_seed_per_sub_env():
    native, sync = native_and_sync(duration=0.2)
    before = native.np_random_seed
    assert isinstance(before, tuple) and len(before) == N and len(set(before)) == N
    assert all(isinstance(s, int) for s in before)
    native.reset(seed=42)
    sync.reset(seed=42)
    assert native.np_random_seed == sync.np_random_seed == (42, 43, 44, 45)
    native.reset()
    assert native.np_random_seed == (42, 43, 44, 45)
    assert len(native.np_random) == N


@pytest.mark.parametrize("call", [
    lambda env: env.reset(seed=0, options={"reset_mask": np.array([1, 0, 1, 0])}),
    lambda env: env.reset(seed=0, options={"reset_mask": [True, False, True, False]}),
    lambda env: env.step(np.float32(0.0)),
])
def test_type_errors_where_sync_raises_them(call):
    native, sync = native_and_sync(duration=0.2)
    for env in (sync, native):
        env.reset(seed=0)
        with pytest.raises(TypeError):
            call(env)


@pytest.mark.parametrize("mode", ["episodic", "schedule"])
def test_same_step_autoreset_equals_sync(mode):
    tight = Scenario(name="tight", error_bound_deg=0.6)     # failures, episodes out of step
    native, sync = native_and_sync(SAME, mode=mode, duration=0.4, scenario=tight)
    assert native.metadata["autoreset_mode"] is SAME
    out = step_both(native, sync, steps=40)
    assert sum(int(np.sum(o[2] | o[3])) for o in out) > N
    assert any("final_info" in o[4] for o in out)


def test_same_step_partial_reset_equals_sync():
    native, sync = native_and_sync(SAME, mode="schedule", duration=0.2)
    step_both(native, sync, steps=3, seed=5)
    mask = np.array([False, True, True, False])
    assert data_equivalence(native.reset(options={"reset_mask": mask}),
                            sync.reset(options={"reset_mask": mask.copy()}), exact=True)
    a = np.zeros((N, 2), np.float32)
    for _ in range(12):
        assert data_equivalence(native.step(a), sync.step(a), exact=True)


def test_same_step_episodic_batch_yields_n_episodes_a_step():
    env = gym.make_vec("exo_gym:ExoLeg-v0", num_envs=N, autoreset_mode=SAME, mode="episodic", duration=0.2,
                       scenario="realistic")
    obs, info = env.reset(seed=0)
    seeds = [info["scenario_seed"]]
    for _ in range(3):
        obs2, reward, terminated, truncated, info = env.step(np.zeros((N, 2), np.float32))
        assert terminated.all() and not truncated.any() and (reward < 0).all()
        assert info["_final_info"].all() and info["final_info"]["_J"].all()
        assert np.allclose(info["final_info"]["J"], -reward)
        assert all(np.array_equal(info["final_obs"][i], obs[i]) for i in range(N))
        seeds.append(info["scenario_seed"])        # every row started a new episode
        obs = obs2
    assert len(set(np.concatenate(seeds).tolist())) == 4 * N


def test_make_vec_renders_the_first_sub_env():
    venv = gym.make_vec("exo_gym:ExoLeg-v0", num_envs=2, render_mode="rgb_array", mode="schedule",
                        duration=0.1)
    env = gym.make("exo_gym:ExoLeg-v0", render_mode="rgb_array", mode="schedule", duration=0.1)
    venv.reset(seed=7)
    env.reset(seed=7)
    a = np.full((2, 2), -0.5, np.float32)
    for _ in range(3):
        venv.step(a)
        env.step(a[0])
    frame = venv.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert np.array_equal(frame, env.render())
