"""ExoLeg-v0 (single env): API checkers, seeding, the gain map, the reward, failures, rendering."""

from __future__ import annotations

import inspect
import json
import math
import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.utils.env_checker import check_env, data_equivalence

import exo_gym  # noqa: F401  (registers ExoLeg-v0)
from exo_gym import fields as fl
from exo_gym.control import irc_stable_mask, table3
from exo_gym.control.gainspace import GainSpace
from exo_gym.control.registry import controller_names
from exo_gym.envs import ExoLegEnv
from exo_gym.envs.core import (
    OBSERVATION_FIELDS,
    ExoLegCore,
    observation_scales,
    observation_slices,
    observation_table,
)
from exo_gym.sim.metrics import from_states
from exo_gym.sim.scenario import Scenario
from tests.timing import baseline

MODES = ("episodic", "schedule")
SHORT = {"duration": 1.0}


def make(**kw):
    return gym.make("exo_gym:ExoLeg-v0", **{**SHORT, **kw})


def rollout(env, seed, actions):
    """Reset with ``seed`` and step through ``actions`` (resetting when an episode ends)."""
    out = [env.reset(seed=seed)]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append((obs, r, term, trunc, info))
        if term or trunc:
            out.append(env.reset())
    return out


@pytest.mark.parametrize("checker", ["gymnasium", "stable_baselines3"])
@pytest.mark.parametrize("mode", MODES)
def test_env_checkers_pass_without_warnings(checker, mode):
    if checker == "gymnasium":
        run = check_env
    else:
        from stable_baselines3.common.env_checker import check_env as run
    env = make(mode=mode)
    with warnings.catch_warnings():
        warnings.simplefilter("error")      # any warning fails the test
        run(env.unwrapped)


@pytest.mark.parametrize("mode", MODES)
def test_same_seed_same_episode(mode):
    acts = np.random.default_rng(1).uniform(-1, 1, (12, 2)).astype(np.float32)
    a = rollout(make(mode=mode, scenario="realistic"), 7, acts)
    b = rollout(make(mode=mode, scenario="realistic"), 7, acts)
    assert data_equivalence(a, b, exact=True)
    c = rollout(make(mode=mode, scenario="realistic"), 8, acts)
    assert a[0][1]["scenario_seed"] != c[0][1]["scenario_seed"]
    assert not data_equivalence([x[0] for x in a[1:3]], [x[0] for x in c[1:3]], exact=True)


def test_scenario_seed_option_pins_the_episode():
    acts = np.random.default_rng(2).uniform(-1, 1, (5, 2)).astype(np.float32)
    env = make(mode="schedule", scenario="realistic")
    runs = []
    for seed in (1, 2):
        obs, info = env.reset(seed=seed, options={"scenario_seed": 99})
        assert info["scenario_seed"] == 99
        runs.append([env.step(a)[:2] for a in acts])
    assert data_equivalence(runs[0], runs[1], exact=True)


@pytest.mark.parametrize("mode", MODES)
def test_pickled_env_steps_identically(mode):
    env = ExoLegEnv(mode=mode, scenario="realistic", **SHORT)
    env.reset(seed=3)
    a = np.full(2, 0.3, np.float32)
    if mode == "schedule":
        env.step(a)
    twin = pickle.loads(pickle.dumps(env))
    assert data_equivalence(env.step(a), twin.step(a), exact=True)


# --- the action map -----------------------------------------------------------------

@pytest.mark.parametrize("controller", ["smc_irc", "smc", "stsmc"])
@pytest.mark.parametrize("params", [None, "all"])
def test_action_zero_is_table3_exactly(controller, params):
    env = make(controller=controller, params=params, mode="schedule")
    u = env.unwrapped
    zero = np.zeros(u.action_space.shape, np.float32)
    assert np.array_equal(u.action_to_gains(zero).to_array(), table3(controller).to_array())
    assert np.array_equal(u.gains_to_action(table3(controller)), zero)
    env.reset(seed=0)
    _, _, _, _, info = env.step(zero)        # the compiled map used by step()
    for name in table3(controller).names():
        assert np.array_equal(info["gains"][name], table3(controller).per_joint(name))


@pytest.mark.parametrize("kw", [
    {},
    {"params": "all"},
    {"controller": "smc"},
    {"controller": "stsmc", "per_joint": True},
    {"params": "wn,zeta,K", "bounds": {"K": (4.0, 8.0)}},      # K: a linear-scale coordinate
])
def test_step_uses_the_gainspace_map_and_it_round_trips(kw):
    env = ExoLegEnv(mode="schedule", **SHORT, **kw)
    space = GainSpace(env.sim.controller, params=kw.get("params"), per_joint=kw.get("per_joint"),
                      bounds=kw.get("bounds"))
    acts = np.random.default_rng(4).uniform(-1.2, 1.2, (40, space.dim)).astype(np.float32)
    acts[0] = 1.0
    acts[1] = -1.0
    g = env.core.gains_of(acts)
    np.testing.assert_allclose(g, space.to_array(acts.astype(float)), rtol=1e-13)
    inside = np.clip(acts, -1, 1)
    back = np.stack([env.gains_to_action(env.action_to_gains(a)) for a in inside])
    np.testing.assert_allclose(back, inside, atol=2e-6)
    lo, hi = space.low_high()
    gains_hi = env.action_to_gains(np.ones(space.dim))
    per_slot = [gains_hi.per_joint(s.name)[list(s.joints)] for s in space.slots]
    geo = np.array([np.exp(np.mean(np.log(v))) for v in per_slot])
    np.testing.assert_allclose(geo, hi, rtol=1e-12)


@pytest.mark.parametrize("per_joint", [
    True,
    False,
])
def test_euler_filter_never_unstable(per_joint):
    env = ExoLegEnv(mode="schedule", irc_method="euler", per_joint=per_joint, **SHORT)
    dim = env.action_space.shape[0]
    acts = np.random.default_rng(5).uniform(-1, 1, (500, dim))
    acts[:3] = [[1.0] * dim, [-1.0] * dim, [0.0] * dim]
    acts[3, 3 * (dim == 6):] = 1.0        # largest zeta with any wn
    g = env.core.gains_of(acts)
    assert irc_stable_mask(g[:, 5], g[:, 6], env.sim.dt, "euler").all()


def test_gains_file_sets_the_base_gains(tmp_path):
    path = tmp_path / "tuned.json"
    tuned = {"lam": [60.0, 65.0, 50.0], "K": [5.0, 6.5, 5.0], "phi": 0.02, "wn": 90.0, "zeta": 2.0}
    path.write_text(json.dumps({"controller": "smc_irc", "gains": tuned}))
    env = make(gains=str(path))
    g = env.unwrapped.action_to_gains(np.zeros(2))
    assert g.wn == 90.0 and g.zeta == 2.0


def test_schedule_gains_option_sets_the_observed_initial_gains():
    env = make(mode="schedule")
    obs, info = env.reset(seed=0, options={"gains": {"wn": 120.0, "zeta": 1.5}})
    want = env.unwrapped.gains_to_action({"wn": 120.0, "zeta": 1.5})
    np.testing.assert_allclose(obs[11:13], want, rtol=1e-6)
    np.testing.assert_allclose(info["gains"]["wn"], 120.0, rtol=1e-12)


# --- reward -------------------------------------------------------------------------

@pytest.mark.parametrize("w_rmse, w_ci", [(1.0, 1.0), (2.0, 0.5)])
def test_table3_reward_is_minus_3_w_rmse_plus_3_w_ci(w_rmse, w_ci):
    env = make(w_rmse=w_rmse, w_ci=w_ci)
    env.reset(seed=0)
    _, r, term, trunc, info = env.step(np.zeros(2, np.float32))
    assert term and not trunc and not info["failed"]
    assert r == pytest.approx(-(3 * w_rmse + 3 * w_ci), rel=1e-12)
    # schedule mode: the interval costs of the Table 3 episode add up to about J
    env = make(mode="schedule", w_rmse=w_rmse, w_ci=w_ci)
    env.reset(seed=0)
    total, trunc = 0.0, False
    while not trunc:
        _, r, term, trunc, info = env.step(np.zeros(2, np.float32))
        assert not term
        total += r
    assert info["J"] == pytest.approx(3 * w_rmse + 3 * w_ci, rel=1e-12)
    assert total == pytest.approx(-(3 * w_rmse + 3 * w_ci), rel=1e-3)


@pytest.mark.parametrize("j_fail", [None, 1e6])
def test_schedule_reward_and_info_follow_reward_and_metrics_modules(j_fail):
    env = ExoLegEnv(mode="schedule", scenario="realistic", w_en=0.5, j_fail=j_fail, **SHORT)
    env.reset(seed=11)
    acc = slice(fl.A_E2, fl.A_E2 + 9)
    capped = 0
    for a in np.random.default_rng(6).uniform(-1, 1, (20, 2)).astype(np.float32):
        before = env.core.states[0].copy()
        _, r, term, trunc, info = env.step(a)
        st = env.core.states[0]
        steps = int(st[fl.S_K] - before[fl.S_K])
        d = st[acc] - before[acc]
        want = env.objective.interval_cost(d[0:3] / steps, d[3:6], d[6:9], steps)
        cap = env.objective.penalty * steps / env.sim.n_steps
        capped += want > cap
        assert r == pytest.approx(-min(want, cap), rel=1e-12)
        m = from_states(st, env.sim.dt)
        np.testing.assert_allclose(info["rmse_deg"], m.rmse_deg, rtol=1e-13)
        np.testing.assert_allclose(info["chattering_index"], m.chattering_index, rtol=1e-13)
        np.testing.assert_allclose(info["control_energy"], m.control_energy, rtol=1e-13)
        assert not (term or trunc)
    # the default penalty is 10 x Table 3's J on the env's own scenario: not reached here
    assert capped == 0


# --- episode end and failure ----------------------------------------------------------

def test_schedule_truncates_at_the_end_of_duration():
    env = make(mode="schedule")
    env.reset(seed=0)
    n = 0
    while True:
        n += 1
        _, _, term, trunc, _ = env.step(np.zeros(2, np.float32))
        if term or trunc:
            break
    assert trunc and not term and n == 50      # 1 s of 20 ms decisions
    with pytest.raises(ResetNeeded):
        env.step(np.zeros(2, np.float32))


@pytest.mark.parametrize("scenario, reason", [
    (Scenario(name="tight", error_bound_deg=0.05), "tracking error bound exceeded"),
    (Scenario(name="weak", torque_limit=2.0, saturation_time_s=0.01),
     "actuator torque limit exceeded too long"),
])
@pytest.mark.parametrize("mode", MODES)
def test_failed_episode_terminates_with_the_bounded_penalty(scenario, reason, mode):
    env = make(mode=mode, scenario=scenario)
    penalty = env.unwrapped.objective.penalty
    env.reset(seed=0)
    for _ in range(100):
        _, r, term, trunc, info = env.step(np.zeros(2, np.float32))
        if term or trunc:
            break
    assert term and not trunc
    assert r == -penalty
    assert info["failed"] and info["fail_reason"] == reason
    assert 0.0 <= info["fail_time"] < 1.0
    assert info["J"] == penalty
    assert np.all(np.isfinite(info["rmse_deg"]))


# --- observations -------------------------------------------------------------------

def test_episodic_observation_is_the_task_context():
    env = ExoLegEnv(**SHORT)
    obs, _ = env.reset(seed=0)
    assert obs[0] == 1.0 and obs[1] == obs[2] == 0.0
    assert obs[3] == pytest.approx(2 * math.pi / (100 * 0.0631 / 2.0) / 2.0, rel=1e-6)   # period / 2 s
    assert not obs[4:].any()
    env = ExoLegEnv(scenario="realistic", **SHORT)
    obs, info = env.reset(seed=0)
    draw = env.sim.draw(info["scenario_seed"])
    np.testing.assert_allclose(obs[4:], draw.observation / env.sim.scenario.observation_scale(), rtol=1e-6)
    assert obs[4:].any() and obs in env.observation_space
    hidden = ExoLegEnv(scenario=env.sim.scenario.replace(observable=False), **SHORT)
    assert not hidden.reset(seed=0)[0][4:].any()


def test_schedule_observation_is_scaled_to_order_one_for_table3():
    env = ExoLegEnv(mode="schedule", duration=2.0)
    env.reset(seed=0)
    rows = []
    while True:
        obs, _, term, trunc, _ = env.step(np.zeros(2, np.float32))
        rows.append(obs)
        if term or trunc:
            break
    obs = np.array(rows)
    rms = np.sqrt(np.mean(obs[:, :9] ** 2, axis=0))
    assert np.all((rms > 0.3) & (rms < 3.0)), rms
    assert np.all(obs[:, 11:13] == 0.0)
    assert np.all(np.abs(np.hypot(obs[:, 9], obs[:, 10]) - 1) < 1e-6)
    assert 0.3 < obs[:, 13:].mean() < 3.0


@pytest.mark.parametrize("mode", MODES)
def test_docstring_tables_are_the_declared_layout(mode):
    assert observation_table(mode) in inspect.getdoc(ExoLegEnv)


@pytest.mark.parametrize("mode", MODES)
def test_observation_follows_the_declared_layout(mode, monkeypatch):
    """Reordering the declared fields moves the entries, their bounds and the compiled step's output."""
    kw = {"mode": mode, "scenario": "realistic", "params": "all", **SHORT}
    acts = np.random.default_rng(9).uniform(-1, 1, (6, ExoLegEnv(**kw).action_space.shape[0]))
    runs = []
    for fields in (OBSERVATION_FIELDS[mode], OBSERVATION_FIELDS[mode][::-1]):
        monkeypatch.setitem(OBSERVATION_FIELDS, mode, fields)
        env = ExoLegEnv(**kw)
        sl = observation_slices(mode, env.action_space.shape[0])
        obs = [env.reset(seed=2)[0]]
        for i, a in enumerate(acts):
            o, _, term, trunc, _ = env.step(a.astype(np.float32))
            obs.append(o)
            if term or trunc:
                obs.append(env.reset(seed=3 + i)[0])
        sp = env.observation_space
        runs.append({f.name: (np.array([o[sl[f.name]] for o in obs]), sp.low[sl[f.name]], sp.high[sl[f.name]])
                     for f in fields})
    assert list(runs[0]) == list(runs[1])[::-1]
    for name, (obs, low, high) in runs[0].items():
        assert data_equivalence((obs, low, high), runs[1][name], exact=True), name
    assert any(np.any(x[0] != x[0][0]) for x in runs[0].values())      # the entries do change


def test_env_and_core_take_the_same_arguments_with_the_same_defaults():
    def defaults(cls, own):
        return {k: p.default for k, p in inspect.signature(cls.__init__).parameters.items() if k not in own}

    core = defaults(ExoLegCore, {"self", "num_rows", "record"})
    assert defaults(ExoLegEnv, {"self", "render_mode"}) == core


# --- construction ---------------------------------------------------------------------

@pytest.mark.parametrize("kw, name", [
    ({"mode": "online"}, "mode"),
    ({"controller": "pid"}, "controller"),
    ({"scenario": "windy"}, "scenario"),
    ({"reference": "zigzag"}, "reference"),
    ({"duration": -1.0}, "duration"),
    ({"dt": 0.0}, "dt"),
    ({"substeps": 0}, "substeps"),
    ({"gait_period": 0.0}, "gait_period"),
    ({"irc_method": "rk4"}, "irc_method"),
    ({"params": "wn,foo"}, "params"),
    ({"params": 3}, "params"),
    ({"per_joint": "yes"}, "per_joint"),
    ({"bounds": {"wn": (100.0, 10.0)}}, "bounds"),
    ({"bounds": [1, 2]}, "bounds"),
    ({"gains": {"wn": -5.0}}, "gains"),
    ({"gains": "no/such/file.json"}, "gains"),
    ({"w_rmse": -1.0}, "w_rmse"),
    ({"w_ci": float("nan")}, "w_ci"),
    ({"w_en": -0.1}, "w_en"),
    ({"j_fail": 0.0}, "j_fail"),
    ({"decision_steps": 0}, "decision_steps"),
    ({"decision_steps": 2.5}, "decision_steps"),
    ({"render_mode": "human"}, "render_mode"),
])
def test_invalid_arguments_raise_value_error_naming_them(kw, name):
    with pytest.raises(ValueError, match=name):
        ExoLegEnv(**{**SHORT, **kw})


@pytest.mark.parametrize("mode, options, name", [
    ("schedule", {"seed": 1}, "options"),
    ("schedule", {"scenario_seed": -3}, "scenario_seed"),
    ("episodic", {"gains": {"wn": 80.0}}, "gains"),
    ("schedule", {"gains": {"wn": "fast"}}, "gains"),
])
def test_invalid_reset_options_raise_value_error(mode, options, name):
    env = ExoLegEnv(mode=mode, **SHORT)
    with pytest.raises(ValueError, match=name):
        env.reset(seed=0, options=options)


def test_wrong_action_size_raises():
    env = ExoLegEnv(mode="schedule", **SHORT)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0], np.float32))


# --- registration and rendering -------------------------------------------------------

def test_make_by_module_prefix_in_a_fresh_interpreter():
    code = (
        "import sys, numpy as np, gymnasium as gym\n"
        "assert 'exo_gym' not in sys.modules\n"
        "env = gym.make('exo_gym:ExoLeg-v0', mode='schedule', duration=0.2)\n"
        "obs, info = env.reset(seed=0)\n"
        "env.step(np.zeros(2, np.float32))\n"
        "assert 'matplotlib' not in sys.modules, 'matplotlib imported without rendering'\n"
        "venv = gym.make_vec('ExoLeg-v0', num_envs=2, duration=0.2)\n"
        "print(type(env.unwrapped).__name__, type(venv).__name__)\n"
    )
    # a hang guard: 300 s on an idle machine, stretched on a loaded one (tests/timing.py)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=baseline().guard(300))
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["ExoLegEnv", "ExoLegVectorEnv"]


def test_register_envs_is_idempotent():
    from exo_gym.envs import ENV_ID, register_envs

    spec = gym.spec(ENV_ID)
    register_envs()
    assert gym.spec(ENV_ID) is spec
    assert spec.entry_point == "exo_gym.envs.exo_leg:ExoLegEnv"
    assert spec.vector_entry_point == "exo_gym.envs.vector:ExoLegVectorEnv"


@pytest.mark.parametrize("mode", MODES)
def test_render_rgb_array(mode):
    env = make(mode=mode, render_mode="rgb_array", duration=0.5)
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.zeros(2, np.float32))
        if mode == "episodic":
            break
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.shape[0] > 100 and frame.shape[1] > 100
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 10     # something was drawn


# --- every controller, the layout from the scenario, the docs ---------------------------

@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("controller", controller_names())
def test_every_registered_controller_runs_in_both_modes(controller, mode):
    env = make(controller=controller, mode=mode, duration=0.2)
    obs, info = env.reset(seed=0)
    assert obs in env.observation_space
    assert list(info["gains"]) == list(env.unwrapped.sim.spec.gain_names)
    for a in np.random.default_rng(0).uniform(-1, 1, (3, env.action_space.shape[0])).astype(np.float32):
        obs, r, term, trunc, info = env.step(a)
        assert obs in env.observation_space and math.isfinite(r)
        if term or trunc:
            assert "J" in info
            break
    if mode == "schedule":      # the scales of the observation are finite and positive
        scales = observation_scales(env.unwrapped.sim)
        assert scales.shape == (12,) and np.all(np.isfinite(scales) & (scales > 0))


def test_episodic_layout_of_todays_scenarios_is_unchanged():
    """The context part comes from Scenario.observed_draws: for today's groups, the 14 entries of before."""
    low = np.array([0, 0, 0, 0] + [-1] * 9 + [0], np.float32)
    high = np.array([1, 1, 1, 10] + [1] * 9 + [1], np.float32)
    for scenario in ("nominal", "realistic", "stress"):
        env = ExoLegEnv(scenario=scenario, **SHORT)
        assert env.observation_space.low.tobytes() == low.tobytes()
        assert env.observation_space.high.tobytes() == high.tobytes()
        sl = env.core.obs_slices
        assert (sl["plant_draw"], sl["payload"]) == (slice(4, 13), slice(13, 14))
    assert [f.name for f in OBSERVATION_FIELDS["episodic"]] == [
        "reference_kind", "reference_period", "plant_draw", "payload"]


def test_a_scenario_group_extends_the_episodic_observation(monkeypatch):
    """A channel that adds a group to Scenario.observed_draws (and to the draw's observation and
    its scale) adds its entries to the env's observation, bounds and table, with no edit in envs/."""
    from exo_gym.sim.scenario import ObservedDraw

    groups, scale, draw = Scenario.observed_draws, Scenario.observation_scale, Scenario.draw

    def more_draws(self):
        return (*groups(self), ObservedDraw("tremor", 2, -1.0, 1.0, "drawn tremor amplitude / max"))

    def more_scale(self):
        return np.concatenate([scale(self), [2.0, 2.0]])

    def more_draw(self, *args, **kwargs):
        d = draw(self, *args, **kwargs)
        d.observation = np.concatenate([d.observation, [0.5, -4.0]])
        return d

    ref, _ = ExoLegEnv(scenario="realistic", **SHORT).reset(seed=4)
    monkeypatch.setattr(Scenario, "observed_draws", more_draws)
    monkeypatch.setattr(Scenario, "observation_scale", more_scale)
    monkeypatch.setattr(Scenario, "draw", more_draw)
    env = ExoLegEnv(scenario="realistic", **SHORT)
    assert env.observation_space.shape == (16,)
    assert env.core.obs_slices["tremor"] == slice(14, 16)
    obs, _ = env.reset(seed=4)
    assert obs[:14].tobytes() == ref.tobytes()
    np.testing.assert_array_equal(obs[14:], np.float32([0.25, -1.0]))      # clipped to its bounds
    assert obs in env.observation_space
    table = observation_table("episodic", env.sim.scenario)
    assert "| 14-15 | drawn tremor amplitude / max | -1 | 1 |" in table


def test_gain_table_of_the_docs_is_the_registry():
    from pathlib import Path

    from exo_gym.envs.actions import gain_table

    docs = (Path(__file__).resolve().parents[2] / "docs" / "env.md").read_text()
    assert gain_table() in docs
    assert all(f"| `{name}` |" in gain_table() for name in controller_names())
