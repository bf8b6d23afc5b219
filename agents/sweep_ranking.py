"""The end of ``exo-gym sweep``: the trials ranked, the best evaluated on held-out seeds.

:func:`rank_trials` reads every trial's run folder (its evaluations during training and its
status), evaluates the ``top_k`` trials by their best ``eval_J`` with
:func:`agents.evaluate.evaluate` (a Ray task each) beside the baseline fixed gains, ranks all
trials by that held-out mean J and writes ``sweep.json``, ``leaderboard.md`` and ``leaderboard.csv``.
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

__all__ = ["rank_trials", "leaderboard_markdown", "leaderboard_csv"]


def _held_out(folder: str, evaluation: dict, scenario: str | None, plugin_files: tuple = ()) -> dict:
    """:func:`agents.evaluate.evaluate` of one trial's best model (a Ray task on a worker, which
    loads the driver's plug-in files first)."""
    from exo_gym.control.plugins import load_files

    from .evaluate import evaluate

    load_files(plugin_files)

    baselines = "table3" + (f",tuned:{evaluation['tuned']}" if evaluation["tuned"] else "")
    res = evaluate(folder, episodes=evaluation["episodes"], scenario=scenario, seed=evaluation["seed"],
                   baselines=baselines, out=str(Path(folder) / "heldout"), figures=True, overwrite=True)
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
    return {"trial": name, "run_dir": f"trials/{name}", "status": status, "params": params,
            "pbt": conf.get("pbt", []), "steps": steps,
            "eval_J_best": best["J_mean"] if best else None,
            "eval_J_best_step": best["timesteps"] if best else None,
            "has_model": (folder / "best" / "model.zip").is_file(), "held_out": None}


def _held_out_row(r: dict, res: dict) -> dict:
    """A trial's ``held_out`` entry from its evaluation report ``res``."""
    pol = res["controllers"]["policy"]
    return {"J_mean": pol["J"]["mean"], "J_std": pol["J"]["std"], "J_cvar90": pol["J"]["cvar90"],
            "failure_rate": pol["failure_rate"], "model": res["loaded"]["kind"],
            "model_step": res["loaded"]["timesteps"],
            "vs": {label: {"J_mean": c["J_mean_baseline"], "improvement": c["J_improvement"],
                           "win_rate": c["win_rate"], "rmse_cvar90_not_worse": c["rmse_cvar90_not_worse"]}
                   for label, c in res["comparison"].items()},
            "report": f"{r['run_dir']}/heldout/evaluation.md"}


def _evaluate_chosen(chosen: list, ev: dict, sweep_dir: Path, progress: bool) -> dict:
    """Evaluate the chosen trials on the held-out seeds (a Ray task each), filling their
    ``held_out``; returns the baselines' mean and CVaR90 J."""
    import ray

    bar = None
    if progress and chosen:
        from tqdm import tqdm

        bar = tqdm(total=len(chosen), desc="held-out evaluation", unit="trial", file=sys.stderr,
                   dynamic_ncols=True)
    task = ray.remote(num_cpus=1, max_retries=2)(_held_out)
    from exo_gym.control.plugins import loaded_files

    files = loaded_files()
    refs = {task.remote(str(sweep_dir / r["run_dir"]), ev, ev["scenario"], files): r for r in chosen}
    baselines = {}
    pending = list(refs)
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        res = ray.get(ready[0])
        r = refs[ready[0]]
        r["held_out"] = _held_out_row(r, res)
        for label, c in res["comparison"].items():
            baselines[label] = {"J_mean": c["J_mean_baseline"],
                                "J_cvar90": res["controllers"][label]["J"]["cvar90"]}
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return baselines


def _target(ranked: list, baselines: dict, ev: dict) -> dict | None:
    """Whether the best trial beats the reference baseline (a tuned file, else Table 3) by the target."""
    ref_label = next((k for k in baselines if k.startswith("tuned:")), "table3" if baselines else None)
    best = ranked[0] if ranked and ranked[0]["held_out"] else None
    if best is None or ref_label is None:
        return None
    imp = best["held_out"]["vs"][ref_label]["improvement"]
    return {"baseline": ref_label, "required_improvement": ev["target"], "best_trial": best["trial"],
            "best_J_mean": best["held_out"]["J_mean"],
            "baseline_J_mean": baselines[ref_label]["J_mean"],
            "improvement": imp, "met": bool(imp >= ev["target"])}


def _result(spec: dict, ranked: list, baselines: dict, target: dict | None) -> dict:
    """``sweep.json``'s content."""
    ev, tr = spec["evaluation"], spec["train"]
    return {"format": "exo-gym sweep result", "version": 1, "name": spec["name"],
            "metric": {"during_training": f"{METRIC}: mean J on the training callback's held-out seeds "
                                          "(eval_episodes of them), reported at every evaluation",
                       "ranking": f"mean J on {ev['episodes']} held-out seeds of exo-gym evaluate "
                                  f"(--seed {ev['seed']}) of the best {ev['top_k']} trials by {METRIC}"},
            "train": {**{k: tr[k] for k in ("mode", "controller", "scenario_label", "timesteps", "n_envs",
                                            "seed")},
                      # file names, not paths: a result file says the same wherever it was made
                      "set": {k: _file_name(k, v) for k, v in tr["set"].items()}},
            "search": spec["search"], "scheduler": spec["scheduler"], "num_samples": spec["num_samples"],
            "time_budget_s": spec["time_budget_s"],
            "evaluation": {"episodes": ev["episodes"], "seed": ev["seed"], "top_k": ev["top_k"],
                           "scenario": (Path(ev["scenario"]).stem if ev["scenario"]
                                        else tr["scenario_label"]),
                           "tuned": Path(ev["tuned"]).name if ev["tuned"] else None},
            "baselines": baselines, "target": target, "trials": ranked}


def rank_trials(spec: dict, sweep_dir: Path, tune_trials: dict, progress: bool,
                budget_stopped: set = frozenset()) -> dict:
    """Rank the trials: the best ``top_k`` by callback J, evaluated on the held-out seeds.

    Parameters
    ----------
    spec : dict
        The resolved sweep config (``sweep_config.json``).
    sweep_dir : Path
        The sweep folder.
    tune_trials : dict
        Tune's view of each trial by name (status, parameters, error).
    progress : bool
        A progress bar of the held-out evaluations on stderr.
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
    ranked = sorted(rows, key=lambda r: (r["held_out"] is None,
                                         r["held_out"]["J_mean"] if r["held_out"] else 0.0,
                                         r["eval_J_best"] if r["eval_J_best"] is not None else math.inf,
                                         r["trial"]))
    for i, r in enumerate(ranked, 1):
        r["rank"] = i
        del r["has_model"]
    result = _result(spec, ranked, baselines, _target(ranked, baselines, ev))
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


def leaderboard_markdown(result: dict) -> str:
    keys = list(result["search"]) or ["seed"]
    if "seed" not in keys:
        keys.append("seed")
    ref = result["target"]["baseline"] if result["target"] else None
    ev = result["evaluation"]
    lines = [f"# Sweep `{result['name']}`", "",
             f"{result['train']['mode']} PPO, {result['train']['controller']}, scenario "
             f"{result['train']['scenario_label']}, {result['train']['timesteps']} steps per trial; "
             f"scheduler {result['scheduler']['type'].upper()}; {len(result['trials'])} trials.", "",
             f"Ranked by mean J on {ev['episodes']} held-out seeds (`exo-gym evaluate --seed {ev['seed']}`, "
             f"scenario {ev['scenario']}) of the best {ev['top_k']} trials by `{METRIC}` (mean J on the "
             "training callback's seeds); the others by `eval_J` alone.", ""]
    if result["baselines"]:
        lines += ["| fixed gains | held-out mean J | CVaR90 J |", "|---|---:|---:|"]
        for label, b in result["baselines"].items():
            lines.append(f"| {label} | {_fmt(b['J_mean'])} | {_fmt(b['J_cvar90'])} |")
        lines.append("")
    t = result["target"]
    if t:
        lines += [f"Best trial `{t['best_trial']}`: held-out mean J {_fmt(t['best_J_mean'])} against "
                  f"{_fmt(t['baseline_J_mean'])} for {t['baseline']}: {100 * t['improvement']:+.2f} % "
                  f"(target {100 * t['required_improvement']:.0f} %: "
                  f"**{'met' if t['met'] else 'not met'}**).", ""]
    head = ["rank", "trial", "held-out J", "CVaR90 J", f"vs {ref}" if ref else "vs baseline", "win rate",
            "best eval_J", "at step", "steps", "status", *keys]
    lines += ["| " + " | ".join(head) + " |", "|---:|---|" + "---:|" * 7 + "---|" + "---|" * len(keys)]
    for r in result["trials"]:
        h = r["held_out"]
        vs = h["vs"].get(ref) if h and ref else None
        cells = [str(r["rank"]), r["trial"], _fmt(h["J_mean"]) if h else "-",
                 _fmt(h["J_cvar90"]) if h else "-",
                 f"{100 * vs['improvement']:+.2f} %" if vs else "-", f"{vs['win_rate']:.2f}" if vs else "-",
                 _fmt(r["eval_J_best"]), _fmt(r["eval_J_best_step"]), _fmt(r["steps"]), r["status"],
                 *[_fmt(r["params"].get(k)) for k in keys]]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    lines += ["", "Each trial's run folder is `trials/<trial>/` (`config.json`, `tb/`, `best/`, "
              "`eval_history.csv`); the held-out report of an evaluated trial is "
              "`trials/<trial>/heldout/evaluation.md`.", ""]
    return "\n".join(lines)


def leaderboard_csv(result: dict) -> str:
    keys = sorted({k for r in result["trials"] for k in r["params"]})
    labels = list(result["baselines"])
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["rank", "trial", "status", "steps", "eval_J_best", "eval_J_best_step", "heldout_J_mean",
                "heldout_J_std", "heldout_J_cvar90", "heldout_failure_rate",
                *[f"improvement_vs_{lb}" for lb in labels], *[f"win_rate_vs_{lb}" for lb in labels],
                *[f"param_{k}" for k in keys]])
    for r in result["trials"]:
        h = r["held_out"] or {}
        vs = h.get("vs", {})
        w.writerow([r["rank"], r["trial"], r["status"], r["steps"], r["eval_J_best"], r["eval_J_best_step"],
                    h.get("J_mean"), h.get("J_std"), h.get("J_cvar90"), h.get("failure_rate"),
                    *[vs.get(lb, {}).get("improvement") for lb in labels],
                    *[vs.get(lb, {}).get("win_rate") for lb in labels],
                    *[json.dumps(r["params"].get(k)) if isinstance(r["params"].get(k), (list, dict))
                      else r["params"].get(k) for k in keys]])
    return buf.getvalue()
