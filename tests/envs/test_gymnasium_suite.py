"""Gymnasium's own vector-env and env-spec tests, run against ``ExoLeg-v0`` (issue 11).

Ported from Gymnasium 1.4.0 (the installed version), commit
95a790e199c1ea7befa2fca03ac9fc42001c908d ("Update to v1.4.0") of
https://github.com/Farama-Foundation/Gymnasium, files:

* ``tests/vector/test_vector_env.py``: ``test_vector_env_equal``, ``test_random_seeding_basics``,
  ``test_random_seeds_set_at_retrieval``, ``test_partial_reset``, ``test_partial_reset_failure``,
  ``test_action_count_compatibility``;
* ``tests/vector/test_autoreset_mode.py``: ``test_autoreset_next_step``,
  ``test_autoreset_within_step``, ``test_autoreset_metadata``, ``test_same_step_final_obs``;
* ``tests/envs/registration/test_env_spec.py``: ``test_full_integration``,
  ``test_pickling_env_stack``;
* ``tests/wrappers/test_time_aware_observation.py``: ``test_default``.

Changes from the originals: CartPole and Gymnasium's ``GenericTestEnv`` are replaced by
``ExoLeg-v0`` in both modes with short episodes; ``AsyncVectorEnv`` by the native vector env
(``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``), compared step by step
with ``SyncVectorEnv`` of single envs (the native env has no per-sub-environment factory, so
where Gymnasium's factory seeds sub-environment ``i`` with ``i`` the native env is reset with
``seed=0``, which seeds it with ``0 + i``); error messages are Gymnasium's, asserted as its tests
assert them; ``AutoresetMode.DISABLED`` (not supported by the native
env) is replaced by steps that end no episode; ``dill`` by ``cloudpickle`` (installed with
stable-baselines3).  The copied code is under Gymnasium's licence:

    The MIT License

    Copyright (c) 2016 OpenAI
    Copyright (c) 2022 Farama Foundation

    Permission is hereby granted, free of charge, to any person obtaining a copy
    of this software and associated documentation files (the "Software"), to deal
    in the Software without restriction, including without limitation the rights
    to use, copy, modify, merge, publish, distribute, sublicense, and/or sell
    copies of the Software, and to permit persons to whom the Software is
    furnished to do so, subject to the following conditions:

    The above copyright notice and this permission notice shall be included in
    all copies or substantial portions of the Software.

    THE SOFTWARE IS PROVIDED "AS IS", WITHOUT WARRANTY OF ANY KIND, EXPRESS OR
    IMPLIED, INCLUDING BUT NOT LIMITED TO THE WARRANTIES OF MERCHANTABILITY,
    FITNESS FOR A PARTICULAR PURPOSE AND NONINFRINGEMENT. IN NO EVENT SHALL THE
    AUTHORS OR COPYRIGHT HOLDERS BE LIABLE FOR ANY CLAIM, DAMAGES OR OTHER
    LIABILITY, WHETHER IN AN ACTION OF CONTRACT, TORT OR OTHERWISE, ARISING FROM,
    OUT OF OR IN CONNECTION WITH THE SOFTWARE OR THE USE OR OTHER DEALINGS IN
    THE SOFTWARE.
"""

from __future__ import annotations

import re

import cloudpickle
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.wrappers import FlattenObservation, NormalizeReward, TimeAwareObservation

import exo_gym  # noqa: F401  (registers ExoLeg-v0)
from exo_gym import fields as fl
from exo_gym.envs import ExoLegEnv, ExoLegVectorEnv
from exo_gym.sim.scenario import Scenario

ID = "exo_gym:ExoLeg-v0"
#: short episodes: 50 control steps (episodic), 5 decisions (schedule)
KW = {"duration": 0.1}
MODES = ("episodic", "schedule")
AUTORESET = (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP)
VECTORISERS = ("native", "sync")


def make_vector(how: str, num_envs: int = 4, autoreset_mode=None, **kw):
    """The native vector env or SyncVectorEnv of ``gym.make`` envs, with the same autoreset mode
    (the native env's default when None)."""
    kw = {**KW, **kw}
    if how == "native":
        extra = {} if autoreset_mode is None else {"autoreset_mode": autoreset_mode}
        return gym.make_vec(ID, num_envs=num_envs, vectorization_mode="vector_entry_point", **extra, **kw)
    if autoreset_mode is None:
        autoreset_mode = ExoLegVectorEnv(1, **kw).autoreset_mode
    return gym.make_vec(ID, num_envs=num_envs, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": autoreset_mode}, **kw)


# --- tests/vector/test_vector_env.py -------------------------------------------------------------

@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("autoreset_mode", AUTORESET, ids=lambda m: m.value)
def test_vector_env_equal(mode, autoreset_mode):
    """The native vector env equals SyncVectorEnv step by step (Gymnasium's async-vs-sync test)."""
    tight = Scenario(name="tight", error_bound_deg=0.6)    # some failures: episodes out of step
    native_env = make_vector("native", autoreset_mode=autoreset_mode, mode=mode, scenario=tight)
    sync_env = make_vector("sync", autoreset_mode=autoreset_mode, mode=mode, scenario=tight)
    num_steps = 100

    assert isinstance(native_env, ExoLegVectorEnv) and isinstance(sync_env, SyncVectorEnv)
    assert native_env.num_envs == sync_env.num_envs
    assert native_env.observation_space == sync_env.observation_space
    assert native_env.single_observation_space == sync_env.single_observation_space
    assert native_env.action_space == sync_env.action_space
    assert native_env.single_action_space == sync_env.single_action_space
    assert native_env.metadata["autoreset_mode"] == sync_env.metadata["autoreset_mode"] == autoreset_mode

    native_observations, native_infos = native_env.reset(seed=0)
    sync_observations, sync_infos = sync_env.reset(seed=0)
    assert np.all(native_observations == sync_observations)
    assert data_equivalence(native_infos, sync_infos, exact=True)

    native_env.action_space.seed(0)
    ended = 0
    for _ in range(num_steps):
        actions = native_env.action_space.sample()
        assert actions in sync_env.action_space
        native_out = native_env.step(actions)
        sync_out = sync_env.step(actions)
        for name, x, y in zip(("observations", "rewards", "terminations", "truncations", "infos"),
                              native_out, sync_out, strict=True):
            assert data_equivalence(x, y, exact=True), name
        ended += int(np.sum(native_out[2] | native_out[3]))
    assert ended > native_env.num_envs     # autoresets were exercised

    native_env.close()
    sync_env.close()


@pytest.mark.parametrize("how", VECTORISERS)
def test_random_seeding_basics(how):
    seed = 42
    vector_env = make_vector(how)
    vector_env.reset(seed=seed)
    assert vector_env.np_random_seed == tuple(seed + i for i in range(vector_env.num_envs))
    # resetting with seed=None means seed remains the same
    vector_env.reset(seed=None)
    assert vector_env.np_random_seed == tuple(seed + i for i in range(vector_env.num_envs))


def make_env(env_name, seed, **kwargs):
    """Creates an environment (Gymnasium's ``tests/vector/testing_utils.make_env``)."""

    def _make():
        env = gym.make(env_name, disable_env_checker=True, **kwargs)
        env.action_space.seed(seed)
        env.reset(seed=seed)
        return env

    return _make


def test_random_seeds_set_at_retrieval():
    # Gymnasium's env list: sub-environment i made and reset with seed i
    sync_env = SyncVectorEnv([make_env(ID, i, **KW) for i in range(4)])
    # the same seeding of the native env: reset(seed=0) seeds sub-environment i with 0 + i
    native_env = make_vector("native")
    native_env.reset(seed=0)
    for vector_env in (sync_env, native_env):
        assert len(set(vector_env.np_random_seed)) == vector_env.num_envs
        # default seed starts at zero. Adjust or remove this test if the default seed changes
        assert vector_env.np_random_seed == tuple(range(vector_env.num_envs))
    # and the same draws from those seeds: the next (unseeded) reset starts the same episodes
    assert data_equivalence(native_env.reset(), sync_env.reset(), exact=True)
    assert native_env.np_random_seed == sync_env.np_random_seed == (0, 1, 2, 3)


@pytest.mark.parametrize("how", VECTORISERS)
def test_random_seeds_unseeded_at_retrieval(how):
    # never seeded: each sub-environment seeded from entropy on first use, as an unseeded Env
    # is (Gymnasium's seeding.np_random(None) reports the entropy, a 128-bit integer)
    vector_env = make_vector(how)
    seeds = vector_env.np_random_seed
    assert len(set(seeds)) == vector_env.num_envs
    assert all(isinstance(s, int) and 0 <= s < 2**128 for s in seeds)
    assert vector_env.np_random_seed == seeds
    vector_env.reset()                      # seed=None keeps them
    assert vector_env.np_random_seed == seeds


@pytest.mark.parametrize("how", VECTORISERS)
def test_partial_reset(how):
    envs = make_vector(how, num_envs=3, mode="schedule")     # 3 steps end no episode (5 per episode)
    reset_obs, _ = envs.reset(seed=[0, 1, 2])

    envs.action_space.seed(123)
    envs.step(envs.action_space.sample())
    envs.step(envs.action_space.sample())
    step_obs, *_ = envs.step(envs.action_space.sample())

    reset_mask_obs, _ = envs.reset(seed=[0, 1, 0], options={"reset_mask": np.array([True, True, False])})
    assert np.all(reset_mask_obs[:2] == reset_obs[:2])
    assert np.all(reset_mask_obs[2] == step_obs[2])

    envs.close()


@pytest.mark.parametrize("how", VECTORISERS)
def test_partial_reset_failure(how):
    envs = make_vector(how, num_envs=3, mode="schedule")

    # Reset with all trues
    envs.reset(options={"reset_mask": np.array([True, True, True])})

    # Reset with mask of an incorrect shape
    with pytest.raises(
        ValueError,
        match=re.escape("`options['reset_mask']` must have shape `(3,)`, got (1,)"),
    ):
        envs.reset(options={"reset_mask": np.array([True])})

    with pytest.raises(
        ValueError,
        match=re.escape("`options['reset_mask']` must have shape `(3,)`, got (4,)"),
    ):
        envs.reset(options={"reset_mask": np.array([True, True, False, False])})

    with pytest.raises(
        ValueError,
        match=re.escape("`options['reset_mask']` must have shape `(3,)`, got (1, 3)"),
    ):
        envs.reset(options={"reset_mask": np.array([[True, True, True]])})

    with pytest.raises(
        ValueError,
        match=re.escape(
            "`options['reset_mask']` must contain a boolean array with at least one True value, "
            "got reset_mask=[False False False]"
        ),
    ):
        envs.reset(options={"reset_mask": np.array([False, False, False])})

    with pytest.raises(
        TypeError,
        match=re.escape(
            "`options['reset_mask']` must have `dtype=np.bool_`, got int64"
        ),
    ):
        envs.reset(options={"reset_mask": np.array([1, 1, 0])})

    with pytest.raises(
        TypeError,
        match=re.escape(
            "`options['reset_mask']` must have `dtype=np.bool_`, got float64"
        ),
    ):
        envs.reset(options={"reset_mask": np.array([1.0, 1.0, 0.0])})


@pytest.mark.parametrize("how", VECTORISERS)
@pytest.mark.parametrize("mode", MODES)
def test_action_count_compatibility(how, mode):
    """Test that the number of actions is compatible with the number of environments."""
    num_envs = 4
    envs = make_vector(how, num_envs=num_envs, mode=mode)

    # Reset the environment
    envs.reset()

    # Test correct number of actions (should work)
    correct_actions = envs.action_space.sample()
    assert len(correct_actions) == num_envs

    # Test with actions that match the number of environments
    obs, rewards, terminations, truncations, infos = envs.step(correct_actions)
    assert len(obs) == num_envs
    assert len(rewards) == num_envs
    assert len(terminations) == num_envs
    assert len(truncations) == num_envs

    # Test with too few actions (should raise error)
    with pytest.raises(ValueError):
        envs.step(correct_actions[: num_envs - 1])

    # Test with too many actions (should raise error)
    with pytest.raises(ValueError):
        envs.step(np.concatenate([correct_actions, correct_actions[:1]]))

    # Test with scalar action (should raise error for vector env)
    with pytest.raises(TypeError):
        envs.step(0)

    envs.close()


# --- tests/vector/test_autoreset_mode.py ---------------------------------------------------------
# Gymnasium's counting env ends its episodes after 2, 3, 3 steps and observes the count; here
# every schedule episode has 3 decisions (60 ms) and the count is the sub-environments' clock.

def _clock(envs) -> list[int]:
    """Decision steps since each sub-environment's reset."""
    base = envs.unwrapped
    cores = [base.core] if hasattr(base, "core") else [e.unwrapped.core for e in base.envs]
    k = np.concatenate([c.states[:, fl.S_K] for c in cores])
    return [int(x) // 10 for x in k]


@pytest.mark.parametrize("how", VECTORISERS)
def test_autoreset_next_step(how):
    envs = make_vector(how, num_envs=3, autoreset_mode=AutoresetMode.NEXT_STEP, mode="schedule",
                       duration=0.06)        # 3 decisions per episode
    assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, info = envs.reset(seed=0)
    a = np.zeros((3, 2), np.float32)
    for want_clock, want_trunc, reward_zero in (([1, 1, 1], False, False), ([2, 2, 2], False, False),
                                                ([3, 3, 3], True, False), ([0, 0, 0], False, True),
                                                ([1, 1, 1], False, False)):
        obs, rewards, terminations, truncations, info = envs.step(a)
        assert _clock(envs) == want_clock
        assert np.all(truncations == want_trunc) and not terminations.any()
        assert np.all((rewards == 0) == reward_zero)      # the reset step: reward 0, action ignored
        assert "final_obs" not in info
    envs.close()


@pytest.mark.parametrize("how", VECTORISERS)
def test_autoreset_within_step(how):
    envs = make_vector(how, num_envs=3, autoreset_mode=AutoresetMode.SAME_STEP, mode="schedule",
                       duration=0.06)
    assert envs.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    obs, info = envs.reset(seed=0)
    a = np.zeros((3, 2), np.float32)
    for _ in range(2):          # two episodes, no reset steps
        for want_clock, end in (([1, 1, 1], False), ([2, 2, 2], False), ([0, 0, 0], True)):
            last = obs
            obs, rewards, terminations, truncations, info = envs.step(a)
            assert _clock(envs) == want_clock
            assert np.all(truncations == end) and not terminations.any() and (rewards < 0).all()
            assert ("final_obs" in info) == end
        assert info["_final_obs"].all() and info["_final_info"].all()
        assert all(o in envs.single_observation_space for o in info["final_obs"])
        assert not np.array_equal(np.stack(info["final_obs"]), last)
    envs.close()


@pytest.mark.parametrize("how", VECTORISERS)
@pytest.mark.parametrize("autoreset_mode", AUTORESET, ids=lambda m: m.value)
def test_autoreset_metadata(how, autoreset_mode):
    envs = make_vector(how, num_envs=2, autoreset_mode=autoreset_mode)
    assert envs.metadata["autoreset_mode"] == autoreset_mode
    envs.close()

    envs = make_vector(how, num_envs=2, autoreset_mode=autoreset_mode.value)
    assert envs.metadata["autoreset_mode"] == autoreset_mode
    envs.close()


@pytest.mark.parametrize("how", VECTORISERS)
@pytest.mark.parametrize("mode", MODES)
def test_same_step_final_obs(how, mode):
    envs = make_vector(how, num_envs=3, autoreset_mode=AutoresetMode.SAME_STEP, mode=mode)
    envs.reset(seed=1)
    final = 0
    for _ in range(6):
        *_, info = envs.step(envs.action_space.sample())
        for i in np.flatnonzero(info.get("_final_obs", np.zeros(3, bool))):
            assert info["final_obs"][i] in envs.single_observation_space
            final += 1
    assert final >= 3


# --- tests/envs/registration/test_env_spec.py --------------------------------------------------

@pytest.mark.parametrize("mode", MODES)
def test_full_integration(mode):
    # Create an environment to test with
    env = gym.make(ID, render_mode="rgb_array", mode=mode, **KW)

    env = TimeAwareObservation(env)
    env = NormalizeReward(env, gamma=0.8)

    # Generate the spec_stack
    env_spec = env.spec
    assert isinstance(env_spec, EnvSpec)
    # additional_wrappers = (TimeAwareObservation, NormalizeReward)
    assert len(env_spec.additional_wrappers) == 2

    # Serialize the spec_stack
    env_spec_json = env_spec.to_json()
    assert isinstance(env_spec_json, str)

    # Deserialize the spec_stack
    recreate_env_spec = EnvSpec.from_json(env_spec_json)

    assert env_spec.additional_wrappers == recreate_env_spec.additional_wrappers
    assert recreate_env_spec == env_spec

    # Recreate the environment using the spec_stack
    recreated_env = gym.make(recreate_env_spec)
    assert recreated_env.render_mode == "rgb_array"
    assert isinstance(recreated_env, NormalizeReward)
    assert recreated_env.gamma == 0.8
    assert isinstance(recreated_env.env, TimeAwareObservation)
    assert isinstance(recreated_env.unwrapped, ExoLegEnv)

    obs, info = env.reset(seed=42)
    recreated_obs, recreated_info = recreated_env.reset(seed=42)
    assert data_equivalence(obs, recreated_obs)
    assert data_equivalence(info, recreated_info)

    action = env.action_space.sample()
    assert data_equivalence(env.step(action), recreated_env.step(action), exact=True)

    # Test the pprint of the spec_stack
    spec_stack_output = env_spec.pprint(disable_print=True)
    json_spec_stack_output = env_spec.pprint(disable_print=True)
    assert spec_stack_output == json_spec_stack_output


@pytest.mark.parametrize("mode", MODES)
def test_pickling_env_stack(mode):
    env = gym.make(ID, render_mode="rgb_array", mode=mode, **KW)

    env = FlattenObservation(env)
    env = TimeAwareObservation(env)
    env = NormalizeReward(env, gamma=0.8)

    pickled_env = cloudpickle.loads(cloudpickle.dumps(env))

    obs, info = env.reset(seed=123)
    pickled_obs, pickled_info = pickled_env.reset(seed=123)

    assert data_equivalence(obs, pickled_obs)
    assert data_equivalence(info, pickled_info)

    action = env.action_space.sample()
    assert data_equivalence(env.step(action), pickled_env.step(action), exact=True)
    assert data_equivalence(env.render(), pickled_env.render(), exact=True)

    env.close()
    pickled_env.close()


@pytest.mark.parametrize("mode", MODES)
def test_pickling_native_vector_env(mode):
    """The same for the native vector env: a pickled copy mid-episode steps identically."""
    venv = make_vector("native", mode=mode)
    venv.reset(seed=9)
    venv.action_space.seed(9)
    venv.step(venv.action_space.sample())
    copy = cloudpickle.loads(cloudpickle.dumps(venv))
    for _ in range(6):
        a = venv.action_space.sample()
        assert data_equivalence(venv.step(a), copy.step(a), exact=True)


# --- tests/wrappers/test_time_aware_observation.py, through make_vec -------------------------

@pytest.mark.parametrize("mode", MODES)
def test_time_aware_observation_through_make_vec(mode):
    """TimeAwareObservation on every sub-environment (``make_vec(..., wrappers=[...])``): the time
    entry counts the steps of each episode and restarts at every autoreset."""
    envs = gym.make_vec(ID, num_envs=2, vectorization_mode="sync", wrappers=[TimeAwareObservation],
                        mode=mode, **KW)
    single = TimeAwareObservation(gym.make(ID, mode=mode, **KW))
    assert envs.single_observation_space == single.observation_space
    assert envs.single_observation_space.shape[0] == ExoLegEnv(mode=mode, **KW).observation_space.shape[0] + 1

    obs, _ = envs.reset(seed=0)
    assert list(obs[:, -1]) == [0, 0]
    steps = ExoLegEnv(mode=mode, **KW).max_episode_steps
    a = np.zeros((2, 2), np.float32)
    for t in range(1, steps + 1):
        obs, _, terminated, truncated, _ = envs.step(a)
        assert list(obs[:, -1]) == [t, t]
        assert (terminated | truncated).all() == (t == steps)
    obs, *_ = envs.step(a)                  # next-step autoreset: the new episode's first observation
    assert list(obs[:, -1]) == [0, 0]

    # the native vector env takes no per-sub-environment wrappers: Gymnasium says so
    with pytest.raises(gym.error.Error, match="wrappers"):
        gym.make_vec(ID, num_envs=2, vectorization_mode="vector_entry_point", wrappers=[TimeAwareObservation],
                     mode=mode, **KW)


# --- Gymnasium's vector wrappers over the native vector env ---------------------------------------

@pytest.mark.parametrize("mode", MODES)
def test_record_episode_statistics_equals_sync(mode):
    """``gymnasium.wrappers.vector.RecordEpisodeStatistics`` reads the declared autoreset mode and
    records the same episode returns and lengths over the native env as over SyncVectorEnv."""
    from gymnasium.wrappers.vector import RecordEpisodeStatistics

    native = RecordEpisodeStatistics(make_vector("native", mode=mode))
    sync = RecordEpisodeStatistics(make_vector("sync", mode=mode))
    native.reset(seed=3)
    sync.reset(seed=3)
    native.action_space.seed(3)
    episodes = 0
    for _ in range(12):
        a = native.action_space.sample()
        *_, got = native.step(a)
        *_, want = sync.step(a)
        assert ("episode" in got) == ("episode" in want)
        if "episode" in got:
            assert np.array_equal(got["_episode"], want["_episode"])
            for key in ("r", "l"):
                assert np.array_equal(got["episode"][key], want["episode"][key]), key
            episodes += int(got["_episode"].sum())
    assert episodes >= 4
