"""The RL side's three seed pools, the intervals over training seeds, and which pool each phase
of ``exo-gym sweep`` uses (Ray and the evaluations stood in for in this process)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import mannwhitneyu, trim_mean

from agents.episodes import (
    SELECT_BLOCKS,
    callback_seeds,
    held_out_seeds,
    interval_report,
    pool_seeds,
    selection_seeds,
)
from exo_gym.sim.stats import (
    CALLBACK_BLOCK,
    EVAL_SEED_BASE,
    SELECT_SEED_BASE,
    TEST_SEED_BASE,
    TRAIN_SEED_HIGH,
    interval_estimate,
    iqm,
    probability_of_improvement,
)

# --- the pools ------------------------------------------------------------------------------


def test_the_three_pools_are_consecutive_disjoint_ranges():
    """training [0, 2**31) < callback block < selection blocks < test blocks, each range ending
    where the next begins, and every seed function refuses to step outside its range."""
    assert TRAIN_SEED_HIGH == EVAL_SEED_BASE
    assert EVAL_SEED_BASE + CALLBACK_BLOCK == SELECT_SEED_BASE
    last = selection_seeds(SELECT_BLOCKS - 1, 2**20)        # the last selection block, in full
    assert last[-1] == TEST_SEED_BASE - 1 and selection_seeds(0, 1)[0] == SELECT_SEED_BASE
    with pytest.raises(ValueError, match=rf"seed must be an integer in \[0, {SELECT_BLOCKS - 1}\]"):
        selection_seeds(SELECT_BLOCKS, 1)
    with pytest.raises(ValueError, match="episodes must be in"):
        callback_seeds(CALLBACK_BLOCK + 1)                  # would run into the selection pool
    cb, sel, test = set(callback_seeds(5000)), set(selection_seeds(0, 5000)), set(held_out_seeds(0, 5000))
    assert max(cb) < min(sel) and max(sel) < min(test)
    assert not (cb & sel) and not (sel & test) and not (cb & test)
    assert pool_seeds("test", 3, 4) == held_out_seeds(3, 4)
    assert pool_seeds("selection", 3, 4) == selection_seeds(3, 4)
    with pytest.raises(ValueError, match="pool must be one of"):
        pool_seeds("train", 0, 1)


def test_fresh_seeds_keep_away_from_the_trials_and_each_other():
    from agents.sweep_final import FRESH_GAP, fresh_seeds

    used = [0, 1, 2, 3, 70_000]
    s = fresh_seeds(0, used, 5)
    assert len(s) == 5 and s == fresh_seeds(0, used, 5) and s != fresh_seeds(1, used, 5)
    gaps = [abs(a - u) for a in s for u in used] + [abs(a - b) for i, a in enumerate(s) for b in s[i + 1:]]
    assert min(gaps) >= FRESH_GAP and all(0 <= x < 2**31 for x in s)
    assert fresh_seeds(0, used, 0) == []


# --- intervals --------------------------------------------------------------------------------


def test_interval_report_of_several_runs_is_interval_estimate_on_the_matrix():
    rng = np.random.default_rng(1)
    pol = rng.gamma(4.0, 1.0, size=(5, 40))
    base = rng.gamma(5.0, 1.0, size=40)
    rep = interval_report(pol, {"b": base}, reps=500, seed=3)
    assert rep["over"] == "training seeds x test episodes" and rep["runs"] == 5 and rep["episodes"] == 40
    assert tuple(rep["iqm"].values()) == interval_estimate(iqm, pol, reps=500, seed=3)
    v = rep["vs"]["b"]
    poi = interval_estimate(lambda x, y: probability_of_improvement(x, y, better="lower"), pol, base[None],
                            reps=500, seed=3)
    assert tuple(v["probability_of_improvement"].values()) == pytest.approx(poi, abs=1e-15)
    b_iqm = trim_mean(base, 0.25)
    assert v["iqm"]["low"] == v["iqm"]["high"] == pytest.approx(b_iqm)       # fixed gains: no seeds
    assert v["relative_improvement"]["point"] == pytest.approx(1 - trim_mean(pol.ravel(), 0.25) / b_iqm)


def test_interval_report_of_one_run_resamples_its_episodes():
    """One run: the episodes are the bootstrap's runs (one task); the IQM is scipy's trimmed mean and
    the probability of improvement the Mann-Whitney U over all pairs, both independent references."""
    rng = np.random.default_rng(2)
    pol, base = rng.normal(1.0, 0.1, size=60), rng.normal(1.3, 0.1, size=60)
    rep = interval_report(pol[None], {"b": base, "same": pol}, reps=400, seed=0)
    assert rep["over"] == "test episodes" and rep["runs"] == 1
    assert rep["iqm"]["point"] == pytest.approx(trim_mean(pol, 0.25))
    assert rep["iqm"]["low"] < rep["iqm"]["point"] < rep["iqm"]["high"]     # episodes do spread
    u = mannwhitneyu(base, pol).statistic / (60 * 60)                       # P(policy J < baseline J)
    assert rep["vs"]["b"]["probability_of_improvement"]["point"] == pytest.approx(u)
    assert not rep["vs"]["b"]["within_noise"] and rep["vs"]["same"]["within_noise"]
    assert rep["vs"]["same"]["probability_of_improvement"]["point"] == pytest.approx(0.5)


def test_the_probability_of_improvement_by_ranks_is_the_pair_count():
    """stats computes it by ranks; here it is counted pair by pair (rliable's definition, ties one
    half), on integer scores full of ties, with a batch axis and without."""
    rng = np.random.default_rng(4)
    x = rng.integers(0, 4, size=(7, 3, 10)).astype(float)
    y = rng.integers(0, 4, size=(7, 2, 10)).astype(float)
    d = x[:, :, None, :] - y[:, None, :, :]                       # (batch, runs_x, runs_y, tasks)
    lower = (((d < 0).sum(axis=(1, 2)) + 0.5 * (d == 0).sum(axis=(1, 2))) / 6).mean(axis=-1)
    higher = (((d > 0).sum(axis=(1, 2)) + 0.5 * (d == 0).sum(axis=(1, 2))) / 6).mean(axis=-1)
    np.testing.assert_allclose(probability_of_improvement(x, y, better="lower"), lower, rtol=1e-14)
    np.testing.assert_allclose(probability_of_improvement(x, y, better="higher"), higher, rtol=1e-14)
    assert probability_of_improvement(x[0], y[0], better="lower") == pytest.approx(lower[0], rel=1e-14)
    np.testing.assert_allclose(probability_of_improvement(x, y[0], better="lower"),     # y broadcast
                               [probability_of_improvement(xi, y[0], better="lower") for xi in x], rtol=1e-14)


# --- which pool each phase of the sweep uses --------------------------------------------------


class _Ref:
    def __init__(self, value):
        self.value = value


class _FakeRay:
    """``ray.remote``, ``wait`` and ``get`` running each task at once in this process."""

    @staticmethod
    def remote(**_kw):
        def wrap(f):
            class Task:
                @staticmethod
                def remote(*a):
                    return _Ref(f(*a))
            return Task
        return wrap

    @staticmethod
    def wait(refs, num_returns=1):
        return refs[:num_returns], refs[num_returns:]

    @staticmethod
    def get(ref):
        return ref.value


#: mean J by trial on each pool: trial-00001 is best on the selection pool, trial-00000 on the test pool
_LEVEL = {"trial-00000": {"selection": 3.0, "test": 1.0}, "trial-00001": {"selection": 2.0, "test": 2.5},
          "trial-00002": {"selection": 9.0, "test": 9.0}}


def _fake_evaluate(calls):
    from agents.episodes import pool_seeds

    def evaluate(model, episodes, scenario, seed, baselines, out, figures, overwrite, pool="test", **_):
        name = Path(model).name
        seeds = pool_seeds(pool, seed, episodes)
        calls.append({"run": name, "pool": pool, "seeds": seeds})
        level = _LEVEL.get(name, {}).get(pool, 1.5 + (int(name.split("-")[-1]) % 7) / 10)
        j = level + np.array([(s % 5) / 10 for s in seeds])
        labels = ["policy", "table3"]
        per = {"policy": j.tolist(), "table3": (4.0 + np.array([(s % 3) / 10 for s in seeds])).tolist()}
        stats = {k: {"J": {"mean": float(np.mean(v)), "std": 0.0, "cvar90": float(np.max(v))},
                     "failure_rate": 0.0} for k, v in per.items()}
        return {"controllers": stats, "loaded": {"kind": "best", "timesteps": 100},
                "comparison": {"table3": {"J_mean_baseline": stats["table3"]["J"]["mean"],
                                          "J_improvement": 0.1, "win_rate": 1.0,
                                          "rmse_cvar90_not_worse": True}},
                "per_episode": {"seeds": seeds, "J": {k: per[k] for k in labels}},
                "seeds": {"pool": pool, "seed": seed, "episodes": episodes, "first": seeds[0],
                          "last": seeds[-1]},
                "env_kwargs": {"mode": "episodic", "controller": "smc_irc", "scenario": "nominal",
                               "duration": 0.3}}
    return evaluate


@pytest.fixture
def ranked_sweep(tmp_path, monkeypatch):
    return _ranked(tmp_path, monkeypatch, retrain=3)


def _ranked(tmp_path, monkeypatch, retrain: int) -> dict:
    import agents.evaluate
    import agents.train
    from agents.sweep_config import resolve_sweep
    from agents.sweep_ranking import rank_trials

    calls, trained = [], []
    monkeypatch.setitem(sys.modules, "ray", _FakeRay)
    monkeypatch.setattr(agents.evaluate, "evaluate", _fake_evaluate(calls))

    def fake_train(out, seed, **kw):
        trained.append(seed)
        Path(out).mkdir(parents=True, exist_ok=True)
        (Path(out) / "config.json").write_text(json.dumps({"status": "completed", "num_timesteps": 64}))

    monkeypatch.setattr(agents.train, "train", fake_train)
    data = {"name": "p", "train": {"mode": "episodic", "controller": "smc_irc", "scenario": "nominal",
                                   "timesteps": 64, "n_envs": 2,
                                   "set": {"env_kwargs.duration": 0.3, "n_steps": 16, "batch_size": 32}},
            "search": {"seed": {"grid": [0, 1, 2]}}, "scheduler": {"type": "fifo"},
            "evaluation": {"top_k": 2, "episodes": 6, "seed": 4, "retrain_seeds": retrain}}
    spec = resolve_sweep(data, "p.yaml", "p")
    tune_trials = {}
    for i, name in enumerate(_LEVEL):
        folder = tmp_path / "trials" / name
        (folder / "best").mkdir(parents=True)
        (folder / "best" / "model.zip").write_bytes(b"")
        # the callback's eval_J (selection pool) puts trials 0 and 1 in the top 2
        hist = [{"timesteps": 64, "J_mean": [1.0, 1.1, 5.0][i]}]
        (folder / "eval_history.json").write_text(json.dumps(hist))
        (folder / "config.json").write_text(json.dumps({"status": "completed", "seed": i, "num_timesteps": 64,
                                                        "exo_gym": {"eval_episodes": 2}}))
        tune_trials[name] = {"tune_status": "TERMINATED", "config": {"seed": i}, "error": None}
    res = rank_trials(spec, tmp_path, tune_trials, progress=False)
    return {"res": res, "calls": calls, "trained": trained, "dir": tmp_path, "spec": spec}


def test_the_pick_is_made_on_the_selection_pool_and_reported_on_the_test_pool(ranked_sweep):
    res, calls = ranked_sweep["res"], ranked_sweep["calls"]
    sel = [c for c in calls if c["pool"] == "selection"]
    test = [c for c in calls if c["pool"] == "test"]
    assert sorted(c["run"] for c in sel) == ["trial-00000", "trial-00001"]     # the top_k by eval_J
    assert all(c["seeds"] == selection_seeds(4, 6) for c in sel)
    # trial-00001 is better on the selection pool, trial-00000 on the test pool: the pick is 00001
    assert res["trials"][0]["trial"] == "trial-00001" and res["test"]["pick"]["trial"] == "trial-00001"
    assert [c["run"] for c in test][0] == "trial-00001"
    assert all(c["seeds"] == held_out_seeds(4, 6) for c in test)
    assert not {s for c in sel for s in c["seeds"]} & {s for c in test for s in c["seeds"]}
    # the trials' rows carry selection numbers only; the test numbers are in the test section
    assert all("held_out" not in t for t in res["trials"]) and res["trials"][0]["selection"]["J_mean"] < 3


def test_the_pick_is_retrained_on_fresh_seeds_and_each_evaluated_on_the_test_pool(ranked_sweep):
    from agents.sweep_final import fresh_seeds

    res, trained = ranked_sweep["res"], ranked_sweep["trained"]
    assert trained == fresh_seeds(ranked_sweep["spec"]["seed"], [0, 1, 2], 3) and len(trained) == 3
    assert [r["seed"] for r in res["test"]["retrained"]] == trained
    test_runs = [c["run"] for c in ranked_sweep["calls"] if c["pool"] == "test"]
    assert test_runs == ["trial-00001", *[f"seed-{s}" for s in trained]]
    b = res["budgets"]["rl"]
    assert b["trial_env_steps"] == 3 * 64 and b["retrain_env_steps"] == 3 * 64 and b["steps_per_episode"] == 1
    assert b["callback_episodes"] == 3 * 2 and b["selection_episodes"] == 2 * 6
    assert b["total_episodes"] == 6 * 64 + 6 + 12
    assert res["budgets"]["fixed_gains"]["table3"]["tuning_episodes"] == 0


def test_the_reported_intervals_are_interval_estimate_of_the_saved_j(ranked_sweep):
    res = ranked_sweep["res"]
    saved = json.loads((ranked_sweep["dir"] / "sweep.json").read_text())
    per = saved["test"]["per_episode"]["J"]
    runs, base = np.array(per["runs"]), np.array(per["table3"])
    assert runs.shape == (3, 6)
    iv = saved["test"]["intervals"]
    assert iv["over"] == "training seeds x test episodes"
    assert tuple(iv["iqm"].values()) == interval_estimate(iqm, runs)
    rel = interval_estimate(lambda x, y: (iqm(y) - iqm(x)) / iqm(y), runs, base[None])
    assert tuple(iv["vs"]["table3"]["relative_improvement"].values()) == pytest.approx(rel, abs=1e-15)
    t = saved["target"]
    assert t["baseline"] == "table3" and t["met"] == (t["improvement"]["low"] >= 0.10)
    assert t["clears"] == t["improvement"]["low"]
    md = (ranked_sweep["dir"] / "leaderboard.md").read_text()
    assert "## Selection: the selection pool" in md and "## Result: the test pool" in md
    assert "Budgets. RL side:" in md and "| table3 |" in md
    assert res["test"]["runs_of_the_interval"] == "re-trained seeds"


def test_without_retraining_the_interval_is_over_the_picks_test_episodes(tmp_path, monkeypatch):
    r = _ranked(tmp_path, monkeypatch, retrain=0)
    test = r["res"]["test"]
    assert r["trained"] == [] and test["retrained"] == [] and test["budgets"]["rl"]["retrain_env_steps"] == 0
    assert test["intervals"]["over"] == "test episodes" and test["intervals"]["runs"] == 1
    j = np.array(test["per_episode"]["J"]["runs"])
    assert j.shape == (1, 6) and tuple(test["intervals"]["iqm"].values()) == interval_estimate(iqm, j.T)
    md = (tmp_path / "leaderboard.md").read_text()
    assert "the picked trial alone" in md and "one training seed says nothing" in md


def test_a_sweep_config_refuses_a_selection_block_past_the_pool(tmp_path, capsys):
    import yaml

    from exo_gym.cli import main

    cfg = tmp_path / "bad.yaml"
    cfg.write_text(yaml.safe_dump({"train": {"mode": "episodic", "timesteps": 64},
                                   "evaluation": {"seed": SELECT_BLOCKS}}))
    assert main(["sweep", "--config", str(cfg), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"evaluation.seed: must be in [0, {SELECT_BLOCKS - 1}]" in err
    cfg.write_text(yaml.safe_dump({"train": {"mode": "episodic", "timesteps": 64},
                                   "evaluation": {"retrain_seeds": -1}}))
    assert main(["sweep", "--config", str(cfg), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "evaluation.retrain_seeds: must be in [0, 100]" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
