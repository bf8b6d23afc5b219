"""Evaluate a trained policy on held-out seeds beside fixed gains (Table 3, a scipy-tuned file).

The episodes and their statistics are :mod:`agents.episodes` (its docstring has the seed
scheme), the policy is loaded by :mod:`agents.trained_policy`, the report is
:mod:`agents.evaluation_report`.

Where the episodes run (``exo-gym evaluate --backend local|ray``, :mod:`exo_gym.sim.backend`):
locally the policy steps its envs in this process (:func:`rollout`).  On a remote backend the
held-out seeds are cut into blocks of :data:`ROLLOUT_BLOCK`, each a task
(:meth:`Backend.map <exo_gym.sim.backend.Backend.map>`, :func:`rollout_block`) that loads the
policy from the model's path with the same safe loader (:func:`load_policy`: no pickle, no code
from the folder) and rolls its block out with torch on one thread; the fixed gains' batch goes
to the backend by itself (:meth:`SimConfig.run_batch <exo_gym.sim.config.SimConfig.run_batch>`).
Every observation is run through the policy alone (:func:`make_predict`) and an episode depends
on its seed only, so the blocks, their order and the worker do not change a number: the report
is the same bytes on every backend.  A worker on another node must see the model folder (and
the run's scenario, reference or gains files) at the same path, e.g. on a shared file system.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from exo_gym.control.registry import CONTROLLERS, get_controller
from exo_gym.progress import bar, ticking
from exo_gym.sim.stats import CVAR_ALPHA, cvar

from .episodes import (
    METRICS,
    Episodes,
    fixed_gains_episodes,
    interval_report,
    make_predict,
    open_env,
    pool_seeds,
    rollout,
    sim_config,
    statistics,
)
from .evaluation_report import gain_schedule_figure, j_figure, markdown_tables, runs_markdown
from .run_folder import unused_folder
from .trained_policy import find_model, load_policy, model_origin, open_run_env

__all__ = ["ROLLOUT_BLOCK", "rollout_block", "policy_episodes", "evaluate", "evaluate_runs", "expand_models",
           "load_policy", "open_env"]   # the last two re-exported: tests/export imports them from here

#: Held-out episodes per task on a remote backend: a fixed size, so that the tasks do not depend
#: on the number of workers (the numbers do not depend on the blocks either, see :func:`make_predict`).
ROLLOUT_BLOCK = 16

_WORKER_POLICY: dict = {}     # the policy a worker process loaded last, by file and its version


def _worker_policy(model_path: str, trust_pickle: bool) -> tuple:
    """(model, vecnorm) of ``model_path``, loaded once per worker process by :func:`load_policy`."""
    st = os.stat(model_path)
    key = (model_path, trust_pickle, st.st_mtime_ns, st.st_size)
    if key not in _WORKER_POLICY:
        _WORKER_POLICY.clear()
        model, vecnorm, _, _ = load_policy(model_path, trust_pickle)
        _WORKER_POLICY[key] = (model, vecnorm)
    return _WORKER_POLICY[key]


def rollout_block(model_path: str, trust_pickle: bool, env_kwargs: dict, seeds: list,
                  record_gains: bool) -> Episodes:
    """One task of :func:`policy_episodes` on a backend's worker: the policy of ``model_path``
    (a model.zip; loaded by :func:`load_policy`, once per worker process) on ``seeds``, as
    :func:`rollout` runs it, with torch on one thread (a task has one CPU)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model, vecnorm = _worker_policy(model_path, trust_pickle)
        return rollout(make_predict(model, vecnorm), env_kwargs, seeds, record_gains=record_gains,
                       label="policy")
    finally:
        torch.set_num_threads(threads)


def _absolute_files(env_kwargs: dict) -> dict:
    """``env_kwargs`` with relative file names (scenario, reference, gains files) made absolute:
    a worker's working folder need not be this process's."""
    out = dict(env_kwargs)
    for k, v in env_kwargs.items():
        if isinstance(v, str) and v.endswith((".json", ".csv")) and not os.path.isabs(v):
            out[k] = os.path.abspath(v)
    return out


def _concat_episodes(parts: list[Episodes]) -> Episodes:
    """Blocks of one controller's episodes, in order, as one :class:`Episodes`."""
    first = parts[0]
    return Episodes(first.label, [s for p in parts for s in p.seeds],
                    *(np.concatenate([getattr(p, k) for p in parts]) for k in (*METRICS, "failed")),
                    [r for p in parts for r in p.fail_reason], np.concatenate([p.J for p in parts]),
                    np.concatenate([p.gains for p in parts]), np.concatenate([p.returns for p in parts]),
                    [t for p in parts for t in p.trajectories])


def policy_episodes(model_path, model, vecnorm, env_kwargs: dict, seeds, record_gains: bool = False,
                    trust_pickle: bool = False, progress: Callable[[int], None] | None = None) -> Episodes:
    """The policy's episodes on ``seeds``, where the current backend runs them.

    Without a remote backend (:func:`exo_gym.sim.backend.current_backend`): :func:`rollout` of
    ``model`` in this process.  On a remote one: blocks of :data:`ROLLOUT_BLOCK` seeds, each a
    :func:`rollout_block` task that loads the policy from ``model_path`` (which a worker on
    another node must see at the same path), concatenated in seed order: the same numbers.
    ``progress``: called with the number of episodes done, as they are done (a progress bar).
    """
    from exo_gym.sim.backend import current_backend

    be = current_backend()
    if be is None or not be.remote:
        return rollout(make_predict(model, vecnorm), env_kwargs, seeds, record_gains=record_gains,
                       label="policy", progress=progress)
    seeds = [int(s) for s in seeds]
    path, kw = os.path.abspath(model_path), _absolute_files(env_kwargs)
    calls = [(path, trust_pickle, kw, seeds[i:i + ROLLOUT_BLOCK], record_gains)
             for i in range(0, len(seeds), ROLLOUT_BLOCK)]
    blocks = list(be.map(rollout_block, calls))
    if progress is not None:
        progress(len(seeds))
    return _concat_episodes(blocks)


# --- the evaluate command ------------------------------------------------------------

def _parse_baselines(spec: str | None, controller: str) -> list[tuple[str, object]]:
    from exo_gym.control.registry import load_gains_file

    out, seen = [], set()
    for item in [s.strip() for s in (spec or "").split(",") if s.strip()]:
        if item == "table3":
            out.append(("table3", None))
        elif item.startswith("tuned:"):
            f = Path(item[6:])
            if not f.exists():
                raise ValueError(f"--baseline: tuned result file {f} does not exist")
            if f.resolve() in seen:
                raise ValueError(f"--baseline: {item!r} is given twice")
            seen.add(f.resolve())
            label = f"tuned:{f.name}"
            if any(label == lab for lab, _ in out):
                # two result.json files of different runs: the folder tells them apart
                label = f"tuned:{f.parent.name}/{f.name}"
            out.append((label, load_gains_file(f, controller)))
        else:
            raise ValueError(f"--baseline: expected table3 or tuned:FILE, got {item!r}")
    return out


def evaluate(model, episodes: int = 100, scenario: str | None = None, seed: int = 0,
             baselines: str | None = "table3", out=None, figures: bool = True, overwrite: bool = False,
             trust_pickle: bool = False, backend: Callable | None = None, pool: str = "test") -> dict:
    """Evaluate a run folder or model.zip; write Markdown, JSON and figures; return the result.

    ``pool``: ``"test"`` (``exo-gym evaluate``: the held-out test seeds, reported as results) or
    ``"selection"`` (the sweep's top-k ranking: a block of the selection pool, see
    :mod:`agents.episodes`).  The result holds each controller's per-episode J
    (``per_episode``) and the IQM of J with its 95 % interval over the episodes, the probability
    of improvement and the relative improvement of IQM against each baseline (``intervals``,
    :func:`agents.episodes.interval_report` of one run).

    The output folder is ``out``, or ``evaluate-SCENARIO-SEED-TIME`` under the folder ``model``
    names (the run folder, or the folder of the model.zip): never a path read from a file.
    It is checked (:func:`exo_gym.cli.options.run_dir`) before any episode runs.

    ``backend``: a function ``() -> Backend`` (:mod:`exo_gym.sim.backend`), called once every
    check has passed, so that a refused evaluation starts no Ray cluster; the episodes run on
    that backend, which is closed at the end.  Default: the backend of an enclosing
    :func:`~exo_gym.sim.backend.use_backend`, else this process.  The result is the same on every
    backend."""
    from exo_gym.cli.options import run_dir, timestamp
    from exo_gym.io import atomic_write_json, atomic_write_text
    from exo_gym.sim.backend import use_backend
    from exo_gym.sim.limits import check_count

    episodes = check_count(episodes, "--episodes", 1)
    seeds = pool_seeds(pool, seed, episodes)        # refused before the model is read
    m, vecnorm, conf, model_path = load_policy(model, trust_pickle)
    given = Path(model)
    run = given if given.is_dir() else find_model(given)[1]
    origin = model_origin(model_path, run, m)
    env_kwargs = dict(conf["env_kwargs"])
    if scenario is not None:
        env_kwargs["scenario"] = scenario
    controller = env_kwargs.get("controller", "smc_irc")
    if controller not in CONTROLLERS:
        raise ValueError(f"run config: unknown controller {controller!r}")
    bl = _parse_baselines(baselines, controller)
    try:
        env = open_run_env(env_kwargs, run)
    except ValueError as exc:
        if scenario is None:
            raise
        raise ValueError(f"--scenario {scenario}: {str(exc).split('env_kwargs: ', 1)[-1]}") from None
    try:   # every episode of the command (policy and baselines), before any runs
        sim_config(env).check_size(episodes * (1 + len(bl)), what=f"evaluate ({episodes} episodes x "
                                    f"{1 + len(bl)} controllers)")
    finally:
        env.close()
    scen = Path(str(env_kwargs["scenario"])).stem
    name = f"evaluate-{scen}-{seed}-{timestamp()}"
    base = given if given.is_dir() else given.parent
    folder = run_dir(out if out else str(unused_folder(base, name)), name, overwrite)
    schedule = env_kwargs.get("mode") == "schedule"
    # a bar of the episodes (the policy's by chunks, each baseline's in one batch), on a terminal
    done = bar(episodes * (1 + len(bl)), "evaluate policy", unit="ep")
    with use_backend(backend()) if backend is not None else contextlib.nullcontext(), done, ticking(done):
        results = [policy_episodes(model_path, m, vecnorm, env_kwargs, seeds, record_gains=schedule,
                                   trust_pickle=trust_pickle, progress=done.update)]
        for label, g in bl:
            done.set_description_str(f"evaluate {label}")
            results.append(fixed_gains_episodes(env_kwargs, g, seeds, label))
            done.update(episodes)
    stats = {ep.label: statistics(ep) for ep in results}
    result = {
        "model": str(model_path), "run": str(run), "loaded": origin, "mode": env_kwargs.get("mode"),
        "controller": controller, "scenario": scen, "env_kwargs": env_kwargs,
        "seeds": {"pool": pool, "scheme": _SCHEMES[pool], "seed": seed, "episodes": episodes,
                  "first": seeds[0], "last": seeds[-1]},
        "controllers": stats, "comparison": _comparison(results),
        "intervals": interval_report(results[0].J[None, :], {b.label: b.J for b in results[1:]}, pool=pool),
        "per_episode": {"seeds": seeds, "J": {ep.label: ep.J.tolist() for ep in results}},
        "policy_gains": _policy_gains(results[0], controller), "out": str(folder), "figures": []}
    if figures:
        result["figures"].append(str(j_figure(results, folder / "j_by_seed.png")))
        if schedule:
            env = open_env(env_kwargs)
            u = env.unwrapped
            dt_dec = u.sim.dt * u.decision_steps
            period = u.sim.gait_period
            env.close()
            result["figures"].append(str(gain_schedule_figure(results, controller, dt_dec, period,
                                                              folder / "gain_schedule.png")))
    md = markdown_tables(result)
    atomic_write_text(folder / "evaluation.md", md)
    atomic_write_json(folder / "evaluation.json", json.loads(_to_json(result)))
    result["markdown"] = md
    return result


# --- several runs --------------------------------------------------------------------

def expand_models(items: list[str]) -> list[str]:
    """``--model`` values, each a path or a glob pattern (``runs/retrain/seed-*``), as paths in
    order (a pattern's matches sorted); a pattern that matches nothing, or a run given twice, is
    refused."""
    import glob

    out, seen = [], set()
    for item in items:
        matches = sorted(glob.glob(item)) if glob.has_magic(item) else [item]
        if not matches:
            raise ValueError(f"--model: no run folder or model file matches {item!r}")
        for m in matches:
            key = Path(m).resolve()
            if key in seen:
                raise ValueError(f"--model: {m} is given twice")
            seen.add(key)
            out.append(m)
    return out


def _same_env(models: list, scenario: str | None, trust_pickle: bool) -> dict:
    """The env settings every run shares (refused if they differ: the baselines' episodes, and so
    the comparison, would differ from run to run)."""
    first = None
    for m in models:
        conf = load_policy(m, trust_pickle)[2]
        kw = {**conf["env_kwargs"], **({"scenario": scenario} if scenario is not None else {})}
        if first is None:
            first = (m, kw)
        elif kw != first[1]:
            keys = sorted(k for k in {*kw, *first[1]} if kw.get(k) != first[1].get(k))
            raise ValueError(f"--model: {m} and {first[0]} differ in env_kwargs {', '.join(keys)}: runs "
                             "compared together must share one env (a configuration re-trained on seeds)")
    return first[1]


def evaluate_runs(models: list, episodes: int = 100, scenario: str | None = None, seed: int = 0,
                  baselines: str | None = "table3", out=None, figures: bool = True,
                  overwrite: bool = False, trust_pickle: bool = False,
                  backend: Callable | None = None) -> dict:
    """:func:`evaluate` of several runs (training seeds of one configuration) on the same test seeds,
    and the IQM of J over seeds x episodes with its 95 % stratified-bootstrap interval, the
    probability of improvement and the relative improvement of IQM against each baseline
    (:func:`agents.episodes.interval_report`).  One run is :func:`evaluate` itself (its interval
    is over episodes alone).

    The folder (``out``, default ``runs/evaluate-runs-SCENARIO-SEED-TIME``) holds
    ``evaluation.md``/``.json`` of all runs and ``runs/NN-NAME/``, each run's own report."""
    from exo_gym.cli.options import run_dir, timestamp
    from exo_gym.io import atomic_write_json, atomic_write_text
    from exo_gym.sim.backend import use_backend
    from exo_gym.sim.limits import check_count

    if len(models) == 1:
        return evaluate(models[0], episodes, scenario, seed, baselines, out, figures, overwrite,
                        trust_pickle, backend)
    check_count(episodes, "--episodes", 1)
    pool_seeds("test", seed, episodes)
    kw = _same_env(models, scenario, trust_pickle)
    bl = _parse_baselines(baselines, kw.get("controller", "smc_irc"))
    first_run = Path(models[0]) if Path(models[0]).is_dir() else find_model(Path(models[0]))[1]
    env = open_run_env(kw, first_run)
    try:   # every episode of every run, before the first runs
        sim_config(env).check_size(len(models) * episodes * (1 + len(bl)),
                                   what=f"evaluate ({len(models)} runs x {episodes} episodes x "
                                        f"{1 + len(bl)} controllers)")
    finally:
        env.close()
    scen = Path(str(kw["scenario"])).stem
    name = f"evaluate-runs-{scen}-{seed}-{timestamp()}"
    folder = run_dir(out if out else str(Path("runs") / name), name, overwrite)
    results = []
    with use_backend(backend()) if backend is not None else contextlib.nullcontext():
        for i, m in enumerate(models):
            sub = folder / "runs" / f"{i:02d}-{Path(m).resolve().name}"
            results.append(evaluate(m, episodes, scenario, seed, baselines, str(sub), figures, True,
                                    trust_pickle))
    first = results[0]
    base = {k: v for k, v in first["per_episode"]["J"].items() if k != "policy"}
    pol = [r["per_episode"]["J"]["policy"] for r in results]
    result = {
        "format": "exo-gym evaluation of runs", "mode": first["mode"], "controller": first["controller"],
        "scenario": first["scenario"], "seeds": first["seeds"],
        "runs": [{"model": r["model"], "run": r["run"], "J_mean": r["controllers"]["policy"]["J"]["mean"],
                  "J_cvar90": r["controllers"]["policy"]["J"]["cvar90"],
                  "failure_rate": r["controllers"]["policy"]["failure_rate"],
                  "report": str(Path(r["out"]).relative_to(folder) / "evaluation.md")} for r in results],
        "baselines": {k: first["controllers"][k] for k in base},
        "intervals": interval_report(np.array(pol), base, pool="test"),
        "per_episode": {"seeds": first["per_episode"]["seeds"], "J": {"policy": pol, **base}},
        "out": str(folder)}
    md = runs_markdown(result)
    atomic_write_text(folder / "evaluation.md", md)
    atomic_write_json(folder / "evaluation.json", json.loads(_to_json(result)))
    result["markdown"] = md
    return result


_SCHEMES = {"test": "2**32 + seed * 2**20 + k", "selection": "2**31 + 2**30 + seed * 2**20 + k"}


def _to_json(obj) -> str:
    from exo_gym.cli.options import to_json

    return to_json(obj)


def _comparison(results: list[Episodes]) -> dict:
    """Policy vs each baseline on the same seeds: relative mean-J gain, win rate, CVaR of RMSE."""
    pol = results[0]
    out = {}
    cp = cvar(pol.rmse_deg, CVAR_ALPHA, axis=0)
    for b in results[1:]:
        jb, jp = float(np.mean(b.J)), float(np.mean(pol.J))
        cb = cvar(b.rmse_deg, CVAR_ALPHA, axis=0)
        out[b.label] = {
            "J_mean_policy": jp, "J_mean_baseline": jb,
            "J_improvement": (jb - jp) / jb,
            "win_rate": float(np.mean(pol.J < b.J)),
            "rmse_cvar90_policy": cp.tolist(), "rmse_cvar90_baseline": cb.tolist(),
            "rmse_cvar90_not_worse": bool(np.all(cp <= cb)),
        }
    return out


def _policy_gains(ep: Episodes, controller: str) -> dict:
    names = get_controller(controller).gain_names
    out = {}
    for row, n in enumerate(names):
        v = ep.gains[:, row, :]
        out[n] = {"mean": v.mean(axis=0).tolist(), "min": v.min(axis=0).tolist(),
                  "max": v.max(axis=0).tolist()}
    return out
