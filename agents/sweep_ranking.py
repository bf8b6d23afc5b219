"""The end of ``exo-gym sweep``: the trials ranked on the selection pool, the pick reported on the test pool.

:func:`rank_trials` reads every trial's run folder (its evaluations during training and its
status), evaluates the ``top_k`` trials by their best ``eval_J`` with
:func:`agents.evaluate.evaluate` on a block of the selection pool (a Ray task each, into
``trials/<trial>/selection/``) beside the baseline fixed gains, and ranks all trials by that
selection mean J.  The first is the pick; :func:`agents.sweep_final.final_report` then reports it
and its re-trained seeds on the test pool, on which nothing was chosen.  ``sweep.json``,
``leaderboard.md`` and ``leaderboard.csv`` hold both, each number named by its pool.
"""

from __future__ import annotations

import csv
import io
import json
import math
import sys
from pathlib import Path

from exo_gym.io import atomic_write_json, atomic_write_text, read_json

from .sweep_config import _FILE_KEYS, METRIC
from .sweep_final import final_report

__all__ = ["rank_trials", "leaderboard_markdown", "leaderboard_csv"]


def _selection(folder: str, evaluation: dict, scenario: str | None, plugin_files: tuple = ()) -> dict:
    """:func:`agents.evaluate.evaluate` of one trial's best model on the selection pool (a Ray task
    on a worker, which loads the driver's plug-in files first)."""
    from exo_gym.control.plugins import load_files

    from .evaluate import evaluate

    load_files(plugin_files)

    baselines = "table3" + (f",tuned:{evaluation['tuned']}" if evaluation["tuned"] else "")
    res = evaluate(folder, episodes=evaluation["episodes"], scenario=scenario, seed=evaluation["seed"],
                   baselines=baselines, out=str(Path(folder) / "selection"), figures=False, overwrite=True,
                   pool="selection")
    res.pop("markdown", None)
    return json.loads(json.dumps(res, default=str))


def _read_or(path: Path, what: str, default):
    """The JSON file ``path``, or ``default`` if it is missing or unreadable."""
    if not path.is_file():
        return default
    try:
        return read_json(path, what)
    except ValueError:
        return default


def _trial_status(name: str, t: dict, spec: dict, run_status, steps, budget_stopped: set) -> str:
    """How a trial ended: completed, an error, stopped by the scheduler or the time budget."""
    if t["tune_status"] == "ERROR":
        return f"error: {t['error']}"
    if run_status is not None and str(run_status).startswith("completed"):
        return "completed"
    if name in budget_stopped:
        return (f"stopped by the time budget at step {steps}" if steps is not None
                else "stopped by the time budget before its first evaluation")
    if spec.get("budget_spent") and steps is None:
        return "not run before the time budget ended the sweep"
    if steps is not None:
        return f"stopped by {spec['scheduler']['type'].upper()} at step {steps}"
    return "stopped before its first evaluation"


def _trial_row(name: str, t: dict, spec: dict, sweep_dir: Path, budget_stopped: set) -> dict:
    """A trial's row of the ranking, from its run folder and Tune's view of it."""
    folder = sweep_dir / "trials" / name
    hist = _read_or(folder / "eval_history.json", "evaluation history", [])
    conf = _read_or(folder / "config.json", "run config", {})
    best = min(hist, key=lambda h: h["J_mean"]) if hist else None
    steps = hist[-1]["timesteps"] if hist else None
    status = _trial_status(name, t, spec, conf.get("status"), steps, budget_stopped)
    if conf.get("status") == "running" and not status.startswith("error"):
        # the scheduler (or the budget) ended the trial's process mid-run: say so in its folder
        conf["status"] = status + " (exo-gym sweep)"
        atomic_write_json(folder / "config.json", conf)
    params = {k: t["config"].get(k) for k in spec["search"]}
    if "seed" not in params:
        params["seed"] = conf.get("seed", spec["train"]["seed"])
    eval_eps = (conf.get("exo_gym") or {}).get("eval_episodes", 0)
    return {"trial": name, "run_dir": f"trials/{name}", "status": status, "params": params,
            "pbt": conf.get("pbt", []), "steps": steps,
            "trained_steps": conf.get("num_timesteps", steps),
            "callback_episodes": len(hist) * int(eval_eps or 0),
            "eval_J_best": best["J_mean"] if best else None,
            "eval_J_best_step": best["timesteps"] if best else None,
            "has_model": (folder / "best" / "model.zip").is_file(), "selection": None}


def _selection_row(r: dict, res: dict) -> dict:
    """A trial's ``selection`` entry from its evaluation report ``res`` (selection pool)."""
    pol = res["controllers"]["policy"]
    return {"J_mean": pol["J"]["mean"], "J_std": pol["J"]["std"], "J_cvar90": pol["J"]["cvar90"],
            "failure_rate": pol["failure_rate"], "model": res["loaded"]["kind"],
            "model_step": res["loaded"]["timesteps"],
            "vs": {label: {"J_mean": c["J_mean_baseline"], "improvement": c["J_improvement"],
                           "win_rate": c["win_rate"], "rmse_cvar90_not_worse": c["rmse_cvar90_not_worse"]}
                   for label, c in res["comparison"].items()},
            "report": f"{r['run_dir']}/selection/evaluation.md"}


def _evaluate_chosen(chosen: list, ev: dict, sweep_dir: Path, progress: bool) -> dict:
    """Evaluate the chosen trials on the selection pool (a Ray task each), filling their
    ``selection``; returns the baselines' mean and CVaR90 J there."""
    import ray

    bar = None
    if progress and chosen:
        from tqdm import tqdm

        bar = tqdm(total=len(chosen), desc="top-k on the selection pool", unit="trial", file=sys.stderr,
                   dynamic_ncols=True)
    task = ray.remote(num_cpus=1, max_retries=2)(_selection)
    from exo_gym.control.plugins import loaded_files

    files = loaded_files()
    refs = {task.remote(str(sweep_dir / r["run_dir"]), ev, ev["scenario"], files): r for r in chosen}
    baselines = {}
    pending = list(refs)
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        res = ray.get(ready[0])
        r = refs[ready[0]]
        r["selection"] = _selection_row(r, res)
        for label, c in res["comparison"].items():
            baselines[label] = {"J_mean": c["J_mean_baseline"],
                                "J_cvar90": res["controllers"][label]["J"]["cvar90"]}
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return baselines


def _result(spec: dict, ranked: list, baselines: dict, test: dict | None) -> dict:
    """``sweep.json``'s content."""
    ev, tr = spec["evaluation"], spec["train"]
    return {"format": "exo-gym sweep result", "version": 2, "name": spec["name"],
            "pools": {"training": "scenario seeds [0, 2**31), drawn by each run's envs",
                      "selection": "the training callback's seeds 2**31 + k (eval_J, best/, the scheduler) "
                                   "and the top-k ranking's 2**31 + 2**30 + seed * 2**20 + k",
                      "test": "2**32 + seed * 2**20 + k (exo-gym evaluate): the pick and its re-trained "
                              "seeds, reported as results; nothing is chosen on them"},
            "metric": {"during_training": f"{METRIC}: mean J on the training callback's seeds "
                                          "(selection pool, eval_episodes of them), at every evaluation",
                       "ranking": f"mean J on {ev['episodes']} selection-pool seeds (block {ev['seed']}) "
                                  f"of the best {ev['top_k']} trials by {METRIC}",
                       "result": f"J on {ev['episodes']} test-pool seeds (exo-gym evaluate --seed "
                                 f"{ev['seed']}) of the pick and of {ev['retrain_seeds']} re-trained seeds"},
            "train": {**{k: tr[k] for k in ("mode", "controller", "scenario_label", "timesteps", "n_envs",
                                            "seed")},
                      # file names, not paths: a result file says the same wherever it was made
                      "set": {k: _file_name(k, v) for k, v in tr["set"].items()}},
            "search": spec["search"], "scheduler": spec["scheduler"], "num_samples": spec["num_samples"],
            "time_budget_s": spec["time_budget_s"],
            "evaluation": {"episodes": ev["episodes"], "seed": ev["seed"], "top_k": ev["top_k"],
                           "retrain_seeds": ev["retrain_seeds"],
                           "scenario": (Path(ev["scenario"]).stem if ev["scenario"]
                                        else tr["scenario_label"]),
                           "tuned": Path(ev["tuned"]).name if ev["tuned"] else None},
            "selection_baselines": baselines, "test": test,
            "target": test["target"] if test else None, "budgets": test["budgets"] if test else None,
            "trials": ranked}


def rank_trials(spec: dict, sweep_dir: Path, tune_trials: dict, progress: bool,
                budget_stopped: set = frozenset()) -> dict:
    """Rank the trials (the best ``top_k`` by callback J, evaluated on the selection pool), then
    report the pick and its re-trained seeds on the test pool.

    Parameters
    ----------
    spec : dict
        The resolved sweep config (``sweep_config.json``).
    sweep_dir : Path
        The sweep folder.
    tune_trials : dict
        Tune's view of each trial by name (status, parameters, error).
    progress : bool
        Progress bars of the evaluations and re-training on stderr.
    budget_stopped : set of str
        The trials the time budget ended.

    Returns
    -------
    dict
        What ``sweep.json`` holds (also written, with ``leaderboard.md`` and ``leaderboard.csv``).
    """
    ev = spec["evaluation"]
    rows = [_trial_row(name, tune_trials[name], spec, sweep_dir, budget_stopped)
            for name in sorted(tune_trials)]
    cands = sorted([r for r in rows if r["has_model"]], key=lambda r: (r["eval_J_best"], r["trial"]))
    baselines = _evaluate_chosen(cands[:ev["top_k"]], ev, sweep_dir, progress)
    ranked = sorted(rows, key=lambda r: (r["selection"] is None,
                                         r["selection"]["J_mean"] if r["selection"] else 0.0,
                                         r["eval_J_best"] if r["eval_J_best"] is not None else math.inf,
                                         r["trial"]))
    for i, r in enumerate(ranked, 1):
        r["rank"] = i
        del r["has_model"]
    winner = ranked[0] if ranked and ranked[0]["selection"] else None
    result = _result(spec, ranked, baselines, final_report(spec, sweep_dir, rows, winner, progress))
    atomic_write_json(sweep_dir / "sweep.json", result)
    atomic_write_text(sweep_dir / "leaderboard.md", leaderboard_markdown(result))
    atomic_write_text(sweep_dir / "leaderboard.csv", leaderboard_csv(result))
    return result


def _file_name(key: str, v):
    return Path(v).name if key in _FILE_KEYS and isinstance(v, str) and Path(v).is_absolute() else v


def _fmt(v, spec: str = ".4g") -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return format(v, spec)
    return json.dumps(v) if isinstance(v, (list, dict)) else str(v)


def _test_lines(t: dict) -> list[str]:
    """The test-pool section: the pick, the re-trained seeds, the intervals, the target, the budgets."""
    from .evaluation_report import interval_lines

    p, pool = t["pick"], t["pool"]
    lines = ["## Result: the test pool", "",
             f"{pool['episodes']} test-pool seeds {pool['first']}..{pool['last']} (`exo-gym evaluate --seed "
             f"{pool['seed']}`), on which nothing was chosen.", "",
             "| run | seed | steps | test mean J | CVaR90 J | failure rate |",
             "|---|---:|---:|---:|---:|---:|",
             f"| pick `{p['trial']}` | {_fmt(p['seed'])} | {_fmt(p['steps'])} | {_fmt(p['J_mean'])} | "
             f"{_fmt(p['J_cvar90'])} | {p['failure_rate']:.3f} |"]
    for r in t["retrained"]:
        lines.append(f"| `{r['run_dir']}` | {r['seed']} | {_fmt(r['steps'])} | {_fmt(r['J_mean'])} | "
                     f"{_fmt(r['J_cvar90'])} | {r['failure_rate']:.3f} |")
    lines += ["", f"Intervals over {t['runs_of_the_interval']}.", "", *interval_lines(t["intervals"]), ""]
    g = t["target"]
    if g:
        rel = g["improvement"]
        lines += [f"Target: IQM improvement over {g['baseline']} of at least "
                  f"{100 * g['required_improvement']:.0f} %, "
                  f"judged on the lower end of its 95 % interval: {100 * rel['point']:+.2f} % "
                  f"[{100 * rel['low']:+.2f}, {100 * rel['high']:+.2f}]"
                  + (" (within noise)" if g["within_noise"] else "")
                  + f": **{'met' if g['met'] else 'not met'}**; it clears {100 * g['clears']:+.2f} %.", ""]
    b = t["budgets"]
    rl = b["rl"]
    fixed = "; ".join(f"{k}: {v['tuning_episodes'] if v['tuning_episodes'] is not None else 'unknown'} "
                      f"({v['source']})" for k, v in b["fixed_gains"].items())
    lines += [f"Budgets. RL side: {rl['total_episodes']} episodes = {rl['training_episodes']} training "
              f"({rl['trial_env_steps']} env steps of the trials + {rl['retrain_env_steps']} of the "
              "re-training, "
              f"{rl['steps_per_episode']} per episode) + {rl['callback_episodes']} callback evaluations + "
              f"{rl['selection_episodes']} top-k selection + {rl['warm_start_tuning_episodes']} of the warm "
              f"start's tuning.  Fixed gains: {fixed}.  ({b['note']}.)", ""]
    return lines


def leaderboard_markdown(result: dict) -> str:
    keys = list(result["search"]) or ["seed"]
    if "seed" not in keys:
        keys.append("seed")
    sb = result["selection_baselines"]
    ref = next((k for k in sb if k.startswith("tuned:")), "table3" if sb else None)
    ev = result["evaluation"]
    lines = [f"# Sweep `{result['name']}`", "",
             f"{result['train']['mode']} PPO, {result['train']['controller']}, scenario "
             f"{result['train']['scenario_label']}, {result['train']['timesteps']} steps per trial; "
             f"scheduler {result['scheduler']['type'].upper()}; {len(result['trials'])} trials.", "",
             "## Selection: the selection pool", "",
             f"Ranked by mean J on {ev['episodes']} selection-pool seeds (block {ev['seed']}, scenario "
             f"{ev['scenario']}) of the best {ev['top_k']} trials by `{METRIC}` (mean J on the training "
             "callback's seeds, also selection pool); the others by `eval_J` alone.  These numbers chose the "
             "pick: they are not results.", ""]
    if sb:
        lines += ["| fixed gains | selection mean J | CVaR90 J |", "|---|---:|---:|"]
        for label, b in sb.items():
            lines.append(f"| {label} | {_fmt(b['J_mean'])} | {_fmt(b['J_cvar90'])} |")
        lines.append("")
    head = ["rank", "trial", "selection J", "CVaR90 J", f"vs {ref}" if ref else "vs baseline", "win rate",
            "best eval_J", "at step", "steps", "status", *keys]
    lines += ["| " + " | ".join(head) + " |", "|---:|---|" + "---:|" * 7 + "---|" + "---|" * len(keys)]
    for r in result["trials"]:
        h = r["selection"]
        vs = h["vs"].get(ref) if h and ref else None
        cells = [str(r["rank"]), r["trial"], _fmt(h["J_mean"]) if h else "-",
                 _fmt(h["J_cvar90"]) if h else "-",
                 f"{100 * vs['improvement']:+.2f} %" if vs else "-", f"{vs['win_rate']:.2f}" if vs else "-",
                 _fmt(r["eval_J_best"]), _fmt(r["eval_J_best_step"]), _fmt(r["steps"]), r["status"],
                 *[_fmt(r["params"].get(k)) for k in keys]]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    lines.append("")
    if result["test"]:
        lines += _test_lines(result["test"])
    lines += ["Each trial's run folder is `trials/<trial>/` (`config.json`, `tb/`, `best/`, "
              "`eval_history.csv`); its selection report is `trials/<trial>/selection/evaluation.md`, the "
              "pick's test report `trials/<trial>/test/evaluation.md`, a re-trained run's "
              "`retrain/seed-<S>/test/evaluation.md`.", ""]
    return "\n".join(lines)


def leaderboard_csv(result: dict) -> str:
    keys = sorted({k for r in result["trials"] for k in r["params"]})
    labels = list(result["selection_baselines"])
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["rank", "trial", "status", "steps", "eval_J_best", "eval_J_best_step", "selection_J_mean",
                "selection_J_std", "selection_J_cvar90", "selection_failure_rate",
                *[f"improvement_vs_{lb}" for lb in labels], *[f"win_rate_vs_{lb}" for lb in labels],
                *[f"param_{k}" for k in keys]])
    for r in result["trials"]:
        h = r["selection"] or {}
        vs = h.get("vs", {})
        w.writerow([r["rank"], r["trial"], r["status"], r["steps"], r["eval_J_best"], r["eval_J_best_step"],
                    h.get("J_mean"), h.get("J_std"), h.get("J_cvar90"), h.get("failure_rate"),
                    *[vs.get(lb, {}).get("improvement") for lb in labels],
                    *[vs.get(lb, {}).get("win_rate") for lb in labels],
                    *[json.dumps(r["params"].get(k)) if isinstance(r["params"].get(k), (list, dict))
                      else r["params"].get(k) for k in keys]])
    return buf.getvalue()
