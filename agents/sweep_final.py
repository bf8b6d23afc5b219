"""The end of ``exo-gym sweep`` after the pick: the test pool, fresh training seeds, the budgets.

The sweep's seeds fall in three disjoint pools (:mod:`agents.episodes`): the trials train on the
training pool, and everything the sweep chooses -- the scheduler's stops (``eval_J``), each trial's
``best/`` and the top-k ranking (:mod:`agents.sweep_ranking`) -- is chosen on the selection pool.
Here, once the pick is made and nothing more is chosen:

* the picked trial's model is evaluated on the test pool (``trials/<trial>/test/``);
* the picked configuration is re-trained on ``evaluation.retrain_seeds`` fresh PPO seeds
  (:func:`fresh_seeds`), each run a Ray task in ``retrain/seed-<S>/``, and each re-trained model
  is evaluated on the test pool (``retrain/seed-<S>/test/``);
* the result (:func:`final_report`): the IQM of J over re-trained seeds x test episodes with its
  95 % stratified-bootstrap interval, per baseline the probability of improvement and the relative
  improvement of IQM with theirs (:func:`agents.episodes.interval_report`; with no re-training,
  over the picked model's test episodes alone), the target judged on that interval, and the
  budget of each side.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from exo_gym.io import read_json
from exo_gym.sim.stats import episode_seeds

from .sweep_trial import _train_command, _trial_overrides

__all__ = ["FRESH_GAP", "fresh_seeds", "final_report"]

#: A fresh PPO seed is at least this far from every trial's seed and from every other fresh seed:
#: env ``i`` of a run with seed ``S`` is reset with ``S + i``, so no env of a re-trained run starts
#: from a trial's reset seed while ``n_envs`` is below it.
FRESH_GAP = 2**16
_FRESH_HIGH = 2**31       # fresh seeds in [0, 2**31): numpy's legacy seeding takes them too


def fresh_seeds(entropy: int, used, n: int) -> list[int]:
    """``n`` PPO seeds for re-training, drawn from ``SeedSequence((entropy, 26))`` and kept only if
    at least :data:`FRESH_GAP` from every seed of ``used`` and from each other (reproducible:
    the same sweep seed and trials, the same seeds)."""
    used = [int(u) for u in used]
    out: list[int] = []
    k = 0
    while len(out) < n:
        k += 1
        for c in episode_seeds((int(entropy), 26, k), 4 * n + 16):
            c %= _FRESH_HIGH
            if all(abs(c - u) >= FRESH_GAP for u in (*used, *out)):
                out.append(c)
                if len(out) == n:
                    break
    return out


def _test_task(folder: str, ev: dict, plugin_files: tuple, train_kw: dict | None, figures: bool) -> dict:
    """A Ray task: (re-train, unless that run completed already, then) evaluate ``folder``'s model
    on the test pool into ``folder/test``."""
    from exo_gym.control.plugins import load_files

    from .evaluate import evaluate
    from .train import train

    load_files(plugin_files)
    run = Path(folder)
    if train_kw is not None:
        try:
            done = str(read_json(run / "config.json", "run config").get("status", "")).startswith("completed")
        except (ValueError, OSError, AttributeError):
            done = False
        if not done:
            train(**train_kw, out=folder, overwrite=True, progress=False)
    baselines = "table3" + (f",tuned:{ev['tuned']}" if ev["tuned"] else "")
    res = evaluate(folder, episodes=ev["episodes"], scenario=ev["scenario"], seed=ev["seed"],
                   baselines=baselines, out=str(run / "test"), figures=figures, overwrite=True, pool="test")
    res.pop("markdown", None)
    res["num_timesteps"] = read_json(run / "config.json", "run config").get("num_timesteps")
    return json.loads(json.dumps(res, default=str))


def _retrain_kwargs(spec: dict, params: dict, seed: int, folder: Path) -> dict:
    tr = spec["train"]
    p = {**params, "seed": seed}
    return dict(mode=tr["mode"], controller=tr["controller"], scenario=tr["scenario"],
                timesteps=tr["timesteps"], n_envs=tr["n_envs"], seed=seed, config=tr["config"],
                overrides=_trial_overrides(spec, p),
                command=_train_command(spec, p, folder).replace("# a trial of", "# re-trained by"),
                time_limit_min=tr["time_limit_min"] or None)


def _run_tasks(spec: dict, sweep_dir: Path, winner: dict, seeds: list[int], progress: bool) -> tuple:
    """(the winner's test report, the re-trained runs' test reports in seed order), as Ray tasks."""
    import ray

    from exo_gym.control.plugins import loaded_files

    ev, files = spec["evaluation"], loaded_files()
    evaluate_task = ray.remote(num_cpus=1, max_retries=2)(_test_task)
    train_task = ray.remote(num_cpus=spec["resources"]["cpu"], max_retries=1)(_test_task)
    refs = [evaluate_task.remote(str(sweep_dir / winner["run_dir"]), ev, files, None, True)]
    for s in seeds:
        folder = sweep_dir / "retrain" / f"seed-{s}"
        kw = _retrain_kwargs(spec, winner["params"], s, folder)
        refs.append(train_task.remote(str(folder), ev, files, kw, False))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(refs), desc="test pool (pick + re-trained seeds)", unit="run", file=sys.stderr,
                   dynamic_ncols=True)
    out, pending = {}, list(refs)
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        out[ready[0]] = ray.get(ready[0])
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return out[refs[0]], [out[r] for r in refs[1:]]


def _run_row(res: dict, run_dir: str, seed: int | None) -> dict:
    pol = res["controllers"]["policy"]
    return {"run_dir": run_dir, "seed": seed, "steps": res["num_timesteps"], "J_mean": pol["J"]["mean"],
            "J_cvar90": pol["J"]["cvar90"], "failure_rate": pol["failure_rate"],
            "report": f"{run_dir}/test/evaluation.md"}


def _warm_start_episodes(spec: dict) -> int:
    """Tuning episodes of the scipy result the trials start from (``env_kwargs.gains``), if any: the
    RL side spent them too."""
    g = spec["train"]["set"].get("env_kwargs.gains")
    if not (isinstance(g, str) and g.endswith(".json") and Path(g).is_file()):
        return 0
    try:
        return int(read_json(Path(g), "tuning result").get("evaluations", 0))
    except (ValueError, OSError, AttributeError, TypeError):
        return 0


def _budgets(spec: dict, rows: list, retrained: list, steps_per_episode: int) -> dict:
    """The episodes each side spent: the RL side's training (every trial, the re-training, a warm
    start's tuning) and choosing (callback and top-k evaluations), the fixed-gain side's tuning."""
    ev = spec["evaluation"]
    trial_steps = sum(int(r["trained_steps"] or 0) for r in rows)
    retrain_steps = sum(int(r["steps"] or 0) for r in retrained)
    chosen = sum(r["selection"] is not None for r in rows)
    rl = {"trial_env_steps": trial_steps, "retrain_env_steps": retrain_steps,
          "steps_per_episode": steps_per_episode,
          "training_episodes": (trial_steps + retrain_steps) // steps_per_episode,
          "callback_episodes": sum(int(r["callback_episodes"]) for r in rows),
          "selection_episodes": chosen * ev["episodes"],
          "warm_start_tuning_episodes": _warm_start_episodes(spec)}
    rl["total_episodes"] = (rl["training_episodes"] + rl["callback_episodes"] + rl["selection_episodes"]
                            + rl["warm_start_tuning_episodes"])
    fixed = {"table3": {"tuning_episodes": 0, "source": "published gains (Table 3), not tuned here"}}
    if ev["tuned"]:
        try:
            n = int(read_json(Path(ev["tuned"]), "tuning result").get("evaluations"))
        except (ValueError, OSError, AttributeError, TypeError):
            n = None
        fixed[f"tuned:{Path(ev['tuned']).name}"] = {"tuning_episodes": n,
                                                    "source": "its result.json's evaluations"}
    return {"rl": rl, "fixed_gains": fixed,
            "note": "training episodes = env steps / steps of a full episode (a failed schedule episode "
                    "ends early, so this is a lower bound); trials stopped by the scheduler count to "
                    "their last evaluation; test-pool episodes are not spent on choosing and are not "
                    "counted"}


def _target(intervals: dict, ev: dict) -> dict | None:
    """The target judged on the test pool: met when the lower end of the 95 % interval of the IQM
    improvement over the reference baseline (a tuned file, else Table 3) clears it."""
    vs = intervals["vs"]
    ref = next((k for k in vs if k.startswith("tuned:")), "table3" if "table3" in vs else None)
    if ref is None:
        return None
    rel = vs[ref]["relative_improvement"]
    return {"baseline": ref, "required_improvement": ev["target"], "over": intervals["over"],
            "improvement": rel, "within_noise": vs[ref]["within_noise"],
            "clears": rel["low"], "met": bool(rel["low"] >= ev["target"])}


def final_report(spec: dict, sweep_dir: Path, rows: list, winner: dict | None, progress: bool) -> dict | None:
    """The test-pool section of ``sweep.json`` (None if no trial was picked): the pick's and the
    re-trained runs' test J, the intervals, the target, the budgets and the per-episode J."""
    from .episodes import interval_report, open_env

    if winner is None:
        return None
    ev = spec["evaluation"]
    used = [r["params"]["seed"] for r in rows if r["params"].get("seed") is not None]
    seeds = fresh_seeds(spec["seed"], used, ev["retrain_seeds"])
    pick, retrained = _run_tasks(spec, sweep_dir, winner, seeds, progress)
    base = {k: v for k, v in pick["per_episode"]["J"].items() if k != "policy"}
    runs = retrained if retrained else [pick]
    matrix = np.array([r["per_episode"]["J"]["policy"] for r in runs])
    intervals = interval_report(matrix, base, pool="test")
    env = open_env(pick["env_kwargs"])
    spe = int(env.unwrapped.max_episode_steps)
    env.close()
    retrain_rows = [_run_row(r, f"retrain/seed-{s}", s) for r, s in zip(retrained, seeds, strict=True)]
    return {"pool": pick["seeds"], "runs_of_the_interval": "re-trained seeds" if retrained else
            "the picked trial alone (evaluation.retrain_seeds 0)",
            "pick": {"trial": winner["trial"],
                     **_run_row(pick, winner["run_dir"], winner["params"].get("seed"))},
            "retrained": retrain_rows,
            "baselines": {k: {"J_mean": pick["controllers"][k]["J"]["mean"],
                              "J_cvar90": pick["controllers"][k]["J"]["cvar90"]} for k in base},
            "intervals": intervals, "target": _target(intervals, ev),
            "budgets": _budgets(spec, rows, retrain_rows, spe),
            "per_episode": {"seeds": pick["per_episode"]["seeds"],
                            "J": {"runs": matrix.tolist(), **base}}}
