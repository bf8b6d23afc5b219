"""The compiled batch helpers of the env step against independent numpy references."""

from __future__ import annotations

import numpy as np
import pytest

import exo_gym  # noqa: F401  (registers ExoLeg-v0)
from exo_gym import fields as fl
from exo_gym.envs import ExoLegCore, ExoLegVectorEnv
from exo_gym.envs._compiled import batch_stops
from exo_gym.envs.core import M_CI, M_EN, M_RMSE, MET
from exo_gym.sim.metrics import from_states
from exo_gym.sim.scenario import Scenario

N = 6


def _run_out_of_step(core: ExoLegCore, steps: int, seed: int = 0) -> None:
    """Random actions on every row; rows that end are reset at once (so the batch goes out of step)."""
    rngs = [np.random.default_rng(seed + i) for i in range(core.num_rows)]
    core.reset_rows(np.arange(core.num_rows), rngs)
    acts = np.random.default_rng(seed).uniform(-1, 1, (steps, core.num_rows, core.dim))
    for a in acts:
        core.step(a)
        if core.ended.any():
            core.reset_rows(np.flatnonzero(core.ended), [rngs[i] for i in np.flatnonzero(core.ended)])


@pytest.mark.parametrize("j_fail", [None, 7.5])
def test_episode_end_has_the_float_bits_of_from_states_and_value_of(j_fail):
    tight = Scenario(name="tight", error_bound_deg=0.8)     # some random gains fail, at various times
    core = ExoLegCore(N, mode="schedule", scenario=tight, duration=0.3, j_fail=j_fail)
    rngs = [np.random.default_rng(i) for i in range(N)]
    core.reset_rows(np.arange(N), rngs)
    acts = np.random.default_rng(1).uniform(-1, 1, (40, N, core.dim))
    for a in acts[:7]:          # part-way: running rows, failed rows
        core.step(a)
    rows = np.arange(N)
    met = np.full((N, MET), -1.0)
    end = core.episode_end(rows, met)
    m = from_states(core.states, core.sim.dt)
    assert m.failed.any() and not m.failed.all()
    np.testing.assert_array_equal(end.j, np.asarray(core.objective.value_of(m)))
    np.testing.assert_array_equal(end.failed, m.failed)
    assert end.fail_reason == list(m.fail_reason)
    np.testing.assert_array_equal(end.fail_time, m.fail_time)
    np.testing.assert_array_equal(met[:, M_RMSE:M_RMSE + 3], m.rmse_deg)
    np.testing.assert_array_equal(met[:, M_CI:M_CI + 3], m.chattering_index)
    np.testing.assert_array_equal(met[:, M_EN:M_EN + 3], m.control_energy)
    assert (met[:, 9:] == -1.0).all()       # only the metrics columns are written


def test_batch_stops_against_numpy():
    rng = np.random.default_rng(0)
    for _ in range(200):
        states = np.zeros((N, fl.NSTATE))
        states[:, fl.S_K] = rng.choice([0, 10, 20, 4990], size=N, p=[0.1, 0.7, 0.1, 0.1])
        ended = rng.random(N) < 0.3
        stops = np.full(N, -7, dtype=np.int64)
        got = batch_stops(states, fl.S_K, ended, 10, 4995, stops)
        k = states[:, fl.S_K].astype(np.int64)
        live = ~ended
        if not live.any():
            assert got == -1
        elif len(np.unique(k[live])) == 1:
            assert got == min(k[live][0] + 10, 4995)
        else:
            assert got == -2
            np.testing.assert_array_equal(stops, np.where(live, np.minimum(k + 10, 4995), k))


@pytest.mark.parametrize("autoreset", ["NextStep", "SameStep"])
def test_ends_infos_are_the_full_infos_of_the_rows_that_ended(autoreset):
    kw = {"mode": "schedule", "duration": 0.2, "scenario": Scenario(name="tight", error_bound_deg=0.6),
          "autoreset_mode": autoreset}
    full = ExoLegVectorEnv(N, **kw)
    ends = ExoLegVectorEnv(N, infos="ends", **kw)
    _, info = ends.reset(seed=2)
    full.reset(seed=2)
    assert set(info) == {"scenario_seed", "_scenario_seed"}
    rng = np.random.default_rng(2)
    seen = 0
    for _ in range(30):
        a = rng.uniform(-1, 1, (N, 2)).astype(np.float32)
        fo, fr, ft, fu, fi = full.step(a)
        eo, er, et, eu, ei = ends.step(a)
        for x, y in ((fo, eo), (fr, er), (ft, et), (fu, eu)):
            np.testing.assert_array_equal(x, y)
        fin = et | eu
        src = fi.get("final_info", fi) if autoreset == "SameStep" else fi
        got = ei.get("final_info", ei) if autoreset == "SameStep" else ei
        if autoreset == "NextStep" and not fin.any():
            assert "rmse_deg" not in ei
        if fin.any():
            seen += 1
            np.testing.assert_array_equal(got["_rmse_deg"], fin)
            for key in ("rmse_deg", "chattering_index", "control_energy"):
                np.testing.assert_array_equal(got[key][fin], src[key][fin])
                assert not got[key][~fin].any()
            np.testing.assert_array_equal(got["gains"]["wn"][fin], src["gains"]["wn"][fin])
        for key in ("J", "fail_reason", "fail_time", "scenario_seed"):
            assert (key in ei) == (key in fi)
            if key in ei:
                assert np.array_equal(ei[key], fi[key]) and np.array_equal(ei["_" + key], fi["_" + key])
    assert seen > 3


def test_infos_argument_is_checked():
    with pytest.raises(ValueError, match="infos"):
        ExoLegVectorEnv(2, mode="schedule", duration=0.2, infos="some")
