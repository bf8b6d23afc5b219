"""Monte Carlo robustness statistics (:func:`exo_gym.analysis.robustness.robustness`) against the
episodes they summarise, and the episode seeds they are drawn with."""

from __future__ import annotations

import numpy as np

from exo_gym.analysis.robustness import episode_seeds, robustness
from exo_gym.sim.config import SimConfig
from exo_gym.sim.metrics import cvar
from exo_gym.sim.scenario import PRESETS


def test_statistics_match_the_episodes_and_the_nominal_run():
    sc = PRESETS["realistic"]
    res, raw = robustness(["smc_irc"], sc, 5, 11, {"duration": 1.0}, progress=False)
    c = res["controllers"]["smc_irc"]
    cfg = SimConfig("smc_irc", scenario=sc, duration=1.0)
    seeds = episode_seeds(11, 5)
    rmse = np.array([cfg.run(seed=s, record=False).metrics.rmse_deg for s in seeds])
    assert c["failed"] == 0
    np.testing.assert_array_equal(c["stats"]["rmse_deg"]["mean"], rmse.mean(axis=0))
    np.testing.assert_array_equal(c["stats"]["rmse_deg"]["worst"], rmse.max(axis=0))
    np.testing.assert_array_equal(c["stats"]["rmse_deg"]["cvar90"], cvar(rmse, 0.9, axis=0))
    nominal = SimConfig("smc_irc", duration=1.0).run(record=False).metrics
    np.testing.assert_array_equal(c["nominal"]["chattering_index"], nominal.chattering_index)
    np.testing.assert_allclose(c["mean_over_nominal"]["rmse_deg"], rmse.mean(axis=0) / nominal.rmse_deg)


def test_seeds_are_prefix_stable_and_chunking_does_not_matter():
    assert episode_seeds(5, 3) == episode_seeds(5, 10)[:3]
    assert episode_seeds(5, 3) != episode_seeds(6, 3)
    a, _ = robustness(["stsmc"], "realistic", 5, 2, {"duration": 0.5}, chunk=2, progress=False)
    b, _ = robustness(["stsmc"], "realistic", 5, 2, {"duration": 0.5}, chunk=50, progress=False)
    assert a == b
