"""ExoLeg-v0 drawing its reference per episode from a set (the Schwartz speeds, ...): the draw is
seeded by the episode's scenario seed, each episode runs exactly as an env of its reference alone,
J uses that reference's scales, and the native vector env equals SyncVectorEnv."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence

import exo_gym  # noqa: F401  (registers ExoLeg-v0)
from exo_gym.envs import ExoLegEnv
from exo_gym.envs.refset import DRAW_SALT
from exo_gym.physics.gait import SCHWARTZ_SPEEDS
from tests.envs.test_vector import assert_same_transitions, pair

SPEEDS = [f"schwartz:{s}" for s in SCHWARTZ_SPEEDS]
KW = {"controller": "smc", "duration": 0.3, "gait_period": 1.1}


def test_draw_covers_the_set_and_follows_the_scenario_seed():
    env = ExoLegEnv(reference="schwartz:*", **KW)
    seen = []
    for seed in range(40):
        _, info = env.reset(seed=seed)
        k = int(np.random.default_rng([info["scenario_seed"], DRAW_SALT]).integers(5))
        assert info["reference"] == SPEEDS[k]
        seen.append(info["reference"])
    assert set(seen) == set(SPEEDS)
    # a pinned scenario seed pins the reference
    names = {env.reset(seed=s, options={"scenario_seed": 12345})[1]["reference"] for s in range(5)}
    assert len(names) == 1


@pytest.mark.parametrize("scenario", ["nominal", "realistic"])
def test_an_episode_equals_the_env_of_its_reference(scenario):
    """Same seed, same action: the set's episode on reference r is bit-identical to an env on r."""
    mixed = ExoLegEnv(reference=["winter", "schwartz:free"], scenario=scenario, **KW)
    single = {r: ExoLegEnv(reference=r, scenario=scenario, **KW) for r in ("winter", "schwartz:free")}
    a = np.array([0.3, -0.2, 0.1], np.float32)
    drawn = set()
    for seed in range(6):
        obs, info = mixed.reset(seed=seed)
        ref = info["reference"]
        drawn.add(ref)
        obs1, info1 = single[ref].reset(options={"scenario_seed": info["scenario_seed"]})
        assert data_equivalence(obs, obs1, exact=True)
        got, want = mixed.step(a), single[ref].step(a)
        for x, y in zip(got, want, strict=True):
            assert data_equivalence(x, y, exact=True)
    assert drawn == {"winter", "schwartz:free"}


def test_j_is_scaled_per_reference():
    """Table 3's gains score J = 3 joints x (w_rmse + w_ci) = 6 on the nominal scenario on every
    reference of the set, because each is normalised by its own Table 3 episode (with the first
    reference's scales the second would not)."""
    env = ExoLegEnv(reference=["winter", "schwartz:very-fast"], **KW)
    drawn = set()
    for seed in range(6):
        drawn.add(env.reset(seed=seed)[1]["reference"])
        a0 = env.gains_to_action(env.space.base)
        _, reward, _, _, _ = env.step(a0)
        assert reward == pytest.approx(-6.0, rel=1e-9)      # w_en = 0 by default
    assert len(drawn) == 2
    other = ExoLegEnv(reference="winter", **KW).objective.scales.as_arrays()[0]
    assert not np.allclose(other, env.core.refset.objectives[1].scales.as_arrays()[0])


def test_vector_env_equals_sync_with_a_set():
    native, sync = pair(mode="episodic", scenario="realistic", reference="schwartz:*", **KW)
    assert assert_same_transitions(native, sync, steps=6, dim=3) > 0
    obs, info = native.reset(seed=9)
    assert set(info["reference"].tolist()) <= set(SPEEDS) and info["_reference"].all()


def test_make_and_spec_round_trip():
    env = gym.make("exo_gym:ExoLeg-v0", reference=["schwartz:slow", "schwartz:fast"], **KW)
    _, info = env.reset(seed=0)
    assert info["reference"] in ("schwartz:slow", "schwartz:fast")
    assert gym.envs.registration.EnvSpec.from_json(env.spec.to_json()) == env.spec


@pytest.mark.parametrize("kw, needle", [
    ({"reference": "schwartz:*", "mode": "schedule"}, "needs mode='episodic'"),
    ({"reference": "nope:*"}, r"reference: reference 'nope:\*' matches none"),
    ({"reference": ["winter", "walking"]}, "reference must be 'fourier', 'sine', one of"),
    ({"reference": "winter,opensim-subject01", "duration": 3.0}, "covers 2.5 s"),
])
def test_refusals(kw, needle):
    with pytest.raises(ValueError, match=needle):
        ExoLegEnv(**{**KW, **kw})


def test_pickled_env_keeps_its_set():
    import pickle

    env = ExoLegEnv(reference="schwartz:*", **KW)
    twin = pickle.loads(pickle.dumps(env))
    a = np.array([0.1, 0.2, -0.3], np.float32)
    for e in (env, twin):
        e.reset(seed=4)
    assert data_equivalence(env.step(a), twin.step(a), exact=True)
