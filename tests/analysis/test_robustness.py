"""Monte Carlo robustness statistics (:func:`exo_gym.analysis.robustness.robustness`) against the
episodes they summarise, the episode seeds they are drawn with, the streaming study's independence
of blocks and backends, and its checkpoints."""

from __future__ import annotations

import json

import numpy as np
import pytest

from exo_gym.analysis.robustness import (
    CHECKPOINT_JSON,
    CHECKPOINT_NPZ,
    Checkpoint,
    episode_seeds,
    results_json,
    robustness,
    study_options,
)
from exo_gym.sim.backend import LocalBackend, use_backend
from exo_gym.sim.config import SimConfig
from exo_gym.sim.metrics import cvar
from exo_gym.sim.scenario import PRESETS
from exo_gym.sim.stats import clopper_pearson

TIGHT = PRESETS["realistic"].replace(name="tight", error_bound_deg=2.0)   # ~25 % fail within 0.3 s
SHORT = {"duration": 0.3}


def test_statistics_match_the_episodes_and_the_nominal_run():
    sc = PRESETS["realistic"]
    res, raw = robustness(["smc_irc"], sc, 5, 11, {"duration": 1.0}, progress=False)
    c = res["controllers"]["smc_irc"]
    cfg = SimConfig("smc_irc", scenario=sc, duration=1.0)
    seeds = episode_seeds(11, 5)
    rmse = np.array([cfg.run(seed=s, record=False).metrics.rmse_deg for s in seeds])
    assert c["failed"] == 0
    np.testing.assert_allclose(c["stats"]["rmse_deg"]["mean"], rmse.mean(axis=0), rtol=1e-14)  # Welford
    np.testing.assert_allclose(c["stats"]["rmse_deg"]["std"], rmse.std(axis=0), rtol=1e-12)
    np.testing.assert_array_equal(c["stats"]["rmse_deg"]["worst"], rmse.max(axis=0))
    np.testing.assert_array_equal(c["stats"]["rmse_deg"]["cvar90"], cvar(rmse, 0.9, axis=0))
    nominal = SimConfig("smc_irc", duration=1.0).run(record=False).metrics
    np.testing.assert_array_equal(c["nominal"]["chattering_index"], nominal.chattering_index)
    np.testing.assert_allclose(c["mean_over_nominal"]["rmse_deg"], rmse.mean(axis=0) / nominal.rmse_deg)
    assert c["failure_rate_ci95"] == list(clopper_pearson(0, 5))
    assert "episode_seeds" not in res                       # the rule is kept, the list is not


def test_failures_carry_exact_intervals_and_the_median_time():
    res, _ = robustness(["smc"], TIGHT, 40, 3, SHORT, chunk=7, progress=False)
    c = res["controllers"]["smc"]
    cfg = SimConfig("smc", scenario=TIGHT, **SHORT)
    m = [cfg.run(seed=s, record=False).metrics for s in episode_seeds(3, 40)]
    failed = [e.failed for e in m]
    k = sum(failed)
    assert 0 < k < 40 and c["failed"] == k
    assert c["failure_rate_ci95"] == list(clopper_pearson(k, 40))
    assert c["fail_reasons"] == {"tracking error bound exceeded": k}
    assert c["fail_reasons_ci95"] == {"tracking error bound exceeded": list(clopper_pearson(k, 40))}
    assert c["fail_time_median"] == float(np.median([e.fail_time for e in m if e.failed]))
    assert c["max_torque_worst"] == np.max([e.max_torque for e in m], axis=0).tolist()


def test_seeds_are_prefix_stable_and_blocks_and_workers_do_not_matter():
    assert episode_seeds(5, 3) == episode_seeds(5, 10)[:3]
    assert episode_seeds(5, 3) != episode_seeds(6, 3)
    runs = [robustness(["stsmc"], TIGHT, 23, 2, SHORT, chunk=c, progress=False)[0] for c in (1, 5, 50)]
    with use_backend(LocalBackend(workers=1)):
        runs.append(robustness(["stsmc"], TIGHT, 23, 2, SHORT, chunk=4, progress=False)[0])
    texts = [results_json(r) for r in runs]
    assert texts[0] == texts[1] == texts[2] == texts[3]
    assert runs[0]["controllers"]["stsmc"]["failed"] > 0


class _StopAfter(LocalBackend):
    """The local backend, with Ctrl-C pressed after ``blocks`` blocks."""

    def __init__(self, blocks: int):
        super().__init__()
        self.left = blocks

    def map_batches(self, cfg, gains, seeds, block):
        for item in super().map_batches(cfg, gains, seeds, block):
            if self.left == 0:
                raise KeyboardInterrupt
            self.left -= 1
            yield item


@pytest.mark.parametrize("stop_after", [3, 9])        # inside the first controller, inside the second
def test_an_interrupted_study_resumes_to_the_same_bytes(tmp_path, stop_after):
    args = (["smc", "smc_irc"], TIGHT, 30, 4, SHORT)
    straight, _ = robustness(*args, chunk=5, progress=False, save_episodes=tmp_path / "a.csv")
    folder = tmp_path / "run"
    folder.mkdir()
    with use_backend(_StopAfter(stop_after)), pytest.raises(KeyboardInterrupt):
        robustness(*args, chunk=5, progress=False, save_episodes=folder / "episodes.csv",
                   checkpoint_dir=folder, checkpoint_every=1e9)       # saved on the interrupt alone
    meta = json.loads((folder / CHECKPOINT_JSON).read_text())
    assert sum(meta["done"].values()) == 5 * stop_after
    assert (folder / CHECKPOINT_NPZ).is_file() and not (folder / "episodes.csv").exists()
    resumed, _ = robustness(*args, chunk=7, progress=False, save_episodes=folder / "episodes.csv",
                            checkpoint_dir=folder, resume=True)          # another block size: same
    assert results_json(resumed) == results_json(straight)
    assert (folder / "episodes.csv").read_bytes() == (tmp_path / "a.csv").read_bytes()
    assert not (folder / CHECKPOINT_JSON).exists() and not (folder / CHECKPOINT_NPZ).exists()
    assert not (folder / "episodes.csv.partial").exists()


def test_a_checkpoint_is_refused_for_other_options_or_when_missing(tmp_path):
    with pytest.raises(ValueError, match=r"^--resume: no checkpoint in"):
        robustness(["smc"], TIGHT, 10, 1, SHORT, progress=False, checkpoint_dir=tmp_path, resume=True)
    with use_backend(_StopAfter(1)), pytest.raises(KeyboardInterrupt):
        robustness(["smc"], TIGHT, 10, 1, SHORT, chunk=2, progress=False, checkpoint_dir=tmp_path)
    base = {"controllers": ["smc"], "scenario": TIGHT, "episodes": 10, "seed": 1, "sim_kwargs": SHORT}
    for other in ({"episodes": 11}, {"seed": 2}, {"sim_kwargs": {"duration": 0.4}}, {"scenario": "realistic"},
                  {"gains": {"lam": 50.0}}):
        kw = {**base, **other}
        with pytest.raises(ValueError, match=r"^--resume: the checkpoint in .* was made with other options"):
            Checkpoint(tmp_path, study_options(**kw)).read()
    ok = Checkpoint(tmp_path, study_options(["smc"], TIGHT, 10, 1, SHORT))
    assert ok.read()["done"] == {"smc": 2}
    (tmp_path / CHECKPOINT_NPZ).write_bytes(b"not the saved arrays")
    with pytest.raises(ValueError, match="does not match checkpoint.json"):
        ok.load()


def test_the_study_holds_no_per_episode_arrays():
    _, raw = robustness(["smc"], TIGHT, 60, 0, SHORT, chunk=6, progress=False)
    s = raw["smc"]["summary"]
    arrays, _ = s.state()
    # tail of ceil(0.1 * 60) rows, the prefix sample (all 60 here) and 12 columns of moments
    assert arrays["top"].shape[0] == 6 and s.count == 60
    assert set(raw["smc"]) == {"summary", "nominal"}
