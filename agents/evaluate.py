"""Evaluate a trained policy on held-out seeds beside fixed gains (Table 3, a scipy-tuned file).

Seed scheme (scenario seeds, i.e. ``reset(options={"scenario_seed": s})``; all disjoint):

* training: env ``i`` of a run with ``--seed S`` is reset with seed ``S + i`` once; its
  episodes' scenario seeds are then drawn by the env from its ``np_random``, in
  ``[0, 2**31)`` (:data:`TRAIN_SEED_HIGH`);
* evaluation callback during training: ``2**31 + k``, ``k < eval_episodes`` (:func:`callback_seeds`);
* ``exo-gym evaluate --seed S --episodes N``: ``2**32 + S * 2**20 + k``, ``k < N``
  (:func:`held_out_seeds`).

The blocks are :func:`exo_gym.sim.stats.block_seeds` with the constants of
:mod:`exo_gym.sim.stats`; the statistics are :func:`exo_gym.sim.stats.summary`.

Every controller (the policy, Table 3, a tuned file) runs on the same seeds,
and every J comes from the one objective, :class:`exo_gym.sim.objective.Objective`
of the env.  Fixed gains run through the env's own :class:`~exo_gym.sim.config.SimConfig`
in one batch kernel call (the same episodes the env steps; a test checks this).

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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from exo_gym.analysis.figures import new_figure
from exo_gym.control.gainspace import JOINTS
from exo_gym.control.registry import CONTROLLERS, get_controller
from exo_gym.io import first_line
from exo_gym.sim.stats import (
    CVAR_ALPHA,
    EVAL_SEED_BASE,
    TEST_BLOCK,
    TEST_SEED_BASE,
    TRAIN_SEED_HIGH,
    block_seeds,
    cvar,
    summary,
)

from .files import load_model, load_vecnormalize_stats, read_model_info, read_run_config, stats_path
from .zoo_format import normalize_kwargs

__all__ = ["TRAIN_SEED_HIGH", "EVAL_SEED_BASE", "TEST_SEED_BASE", "callback_seeds", "held_out_seeds",
           "open_env", "env_objective", "make_predict", "rollout", "rollout_block", "policy_episodes",
           "ROLLOUT_BLOCK", "fixed_gains_episodes", "Episodes",
           "statistics", "summary_row", "load_policy", "evaluate", "markdown_tables", "model_origin",
           "loaded_line"]

METRICS = ("rmse_deg", "chattering_index", "control_energy")


def callback_seeds(n: int) -> list[int]:
    """Scenario seeds of the evaluation callback during training (the one block below the test seeds)."""
    return block_seeds(EVAL_SEED_BASE, 0, n, TEST_SEED_BASE - EVAL_SEED_BASE)


def held_out_seeds(seed: int, n: int) -> list[int]:
    """Scenario seeds of ``exo-gym evaluate --seed seed --episodes n``."""
    return block_seeds(TEST_SEED_BASE, seed, n, TEST_BLOCK)


# --- the env's pieces -------------------------------------------------------------

def open_env(env_kwargs: dict):
    import gymnasium as gym

    return gym.make("exo_gym:ExoLeg-v0", disable_env_checker=True, **env_kwargs)


def env_objective(env):
    """The env's :class:`~exo_gym.sim.objective.Objective` (J of its settings)."""
    return env.unwrapped.objective


def _sim_config(env):
    return env.unwrapped.sim


def _row_actor(model) -> Callable | None:
    """``row (n_obs,) -> deterministic action (dim,)``, the numbers of
    ``model.predict(row[None], deterministic=True)[0][0]`` without its per-call overhead, or None
    for a policy it does not cover (then :func:`make_predict` calls ``model.predict``).

    ``predict`` spends most of its time outside the network (input checks, building a Gaussian
    distribution, argument validation), about 4/5 of an evaluation.  This runs the same torch
    operations on the same (1, n) input as ``predict``: ``np.array`` copy, ``float()``, the
    policy's features extractor, ``mlp_extractor.forward_actor``, ``action_net`` (the Gaussian's
    mode is its mean) and the clip to the action space, so the action is the same bits (a test
    compares them)."""
    import torch
    from gymnasium import spaces
    from stable_baselines3.common.distributions import DiagGaussianDistribution
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.torch_layers import FlattenExtractor

    policy = getattr(model, "policy", None)
    if not (isinstance(policy, ActorCriticPolicy) and isinstance(policy.action_dist, DiagGaussianDistribution)
            and isinstance(policy.observation_space, spaces.Box)
            and isinstance(policy.action_space, spaces.Box) and not policy.squash_output
            and isinstance(policy.pi_features_extractor, FlattenExtractor)
            and policy.device.type == "cpu"):
        return None
    low, high = policy.action_space.low, policy.action_space.high
    shape = policy.observation_space.shape

    def act(row: np.ndarray) -> np.ndarray:
        obs = np.array(row[None]).reshape((-1, *shape))          # as obs_to_tensor
        with torch.no_grad():
            x = torch.as_tensor(obs, device=policy.device)
            feats = policy.extract_features(x, policy.pi_features_extractor)
            mean = policy.action_net(policy.mlp_extractor.forward_actor(feats))
        return np.clip(mean.cpu().numpy().reshape((-1, *policy.action_space.shape)), low, high)[0]

    return act


def make_predict(model, vecnorm=None):
    """Deterministic ``obs batch -> action batch``, with the run's frozen observation normalisation.

    Every observation is run through the policy alone (a batch of one row): torch's matrix
    products round differently for different batch sizes (about 1e-9 here), and the SMC + IRC
    loop amplifies such differences, so a batched call would give identical observations
    slightly different gains depending on which other episodes share the batch (a J spread of
    0.015 over 100 identical nominal episodes).  One row at a time, identical observations get
    bit-identical actions; identical rows of a batch are computed once.  Each row takes the
    direct path of :func:`_row_actor` (the bits of ``model.predict``, a fifth of its time)."""
    fast = _row_actor(model)

    def one(row: np.ndarray) -> np.ndarray:
        return model.predict(row[None], deterministic=True)[0][0]

    act = fast if fast is not None else one

    def predict(obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        if vecnorm is not None and getattr(vecnorm, "norm_obs", False):
            obs = vecnorm.normalize_obs(obs)
        if fast is not None:
            model.policy.set_training_mode(False)     # as predict does (no dropout/batch norm here)
        done: dict[bytes, np.ndarray] = {}
        rows = []
        for row in obs:
            key = row.tobytes()
            if key not in done:
                done[key] = act(row)
            rows.append(done[key])
        return np.stack(rows)

    return predict


# --- episodes ---------------------------------------------------------------------

@dataclass
class Episodes:
    """Per-episode results of one controller on a list of seeds."""

    label: str
    seeds: list
    rmse_deg: np.ndarray            # (E, 3)
    chattering_index: np.ndarray    # (E, 3)
    control_energy: np.ndarray      # (E, 3)
    failed: np.ndarray              # (E,)
    fail_reason: list
    J: np.ndarray                   # (E,)
    gains: np.ndarray               # (E, 7, 3): the gains (time-averaged for a schedule)
    returns: np.ndarray | None = None
    trajectories: list = field(default_factory=list)   # schedule: (T, 7, 3) gains per decision


def _gain_array(g: dict, controller: str) -> np.ndarray:
    return get_controller(controller).gains(**g).to_array()


def _gain_shape(controller: str) -> tuple:
    return get_controller(controller).gains().to_array().shape


def rollout(predict, env_kwargs: dict, seeds, n_parallel: int = 16, record_gains: bool = False,
            label: str = "policy", envs: list | None = None, mean_gains: bool = True) -> Episodes:
    """Run ``predict`` on one episode per scenario seed, ``n_parallel`` envs stepped in lockstep.

    Each env is reset with ``seed=s, options={"scenario_seed": s}``, so an episode
    depends on its seed only.  ``envs``: already opened envs to use (kept open).
    ``mean_gains=False`` (the training's evaluation callback, which logs the metrics only)
    skips the per-step gain arrays: ``Episodes.gains`` is then NaN (and ``record_gains`` is
    ignored); every other field is the same.
    """
    record_gains = record_gains and mean_gains
    seeds = [int(s) for s in seeds]
    own = envs is None
    if own:
        envs = [open_env(env_kwargs) for _ in range(max(1, min(n_parallel, len(seeds))))]
    objective = env_objective(envs[0])
    rows = {k: [] for k in METRICS}
    failed, reasons, rets, gains, trajs = [], [], [], [], []
    try:
        for c0 in range(0, len(seeds), len(envs)):
            chunk = seeds[c0:c0 + len(envs)]
            obs = [envs[i].reset(seed=s, options={"scenario_seed": s})[0] for i, s in enumerate(chunk)]
            final = [None] * len(chunk)
            ret = np.zeros(len(chunk))
            traj = [[] for _ in chunk]
            active = list(range(len(chunk)))
            while active:
                acts = predict(np.stack([obs[i] for i in active]))
                still = []
                for i, a in zip(active, acts, strict=True):
                    o, r, term, trunc, info = envs[i].step(a)
                    ret[i] += r
                    if mean_gains:
                        traj[i].append(_gain_array(info["gains"], env_kwargs["controller"]))
                    if term or trunc:
                        final[i] = info
                    else:
                        obs[i] = o
                        still.append(i)
                active = still
            for i, info in enumerate(final):
                for k in METRICS:
                    rows[k].append(np.broadcast_to(np.asarray(info[k], dtype=float), (3,)))
                failed.append(bool(info["failed"]))
                reasons.append(info.get("fail_reason") or "")
                if not mean_gains:
                    gains.append(np.full(_gain_shape(env_kwargs["controller"]), np.nan))
                    continue
                t = np.stack(traj[i])
                gains.append(t.mean(axis=0))
                if record_gains:
                    trajs.append(t)
            rets.extend(ret.tolist())
    finally:
        if own:
            for e in envs:
                e.close()
    m = {k: np.array(v) for k, v in rows.items()}
    f = np.array(failed)
    return Episodes(label, seeds, m["rmse_deg"], m["chattering_index"], m["control_energy"], f, reasons,
                    np.asarray(objective.value(m["rmse_deg"], m["chattering_index"], m["control_energy"], f)),
                    np.array(gains), np.array(rets), trajs)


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
                    trust_pickle: bool = False) -> Episodes:
    """The policy's episodes on ``seeds``, where the current backend runs them.

    Without a remote backend (:func:`exo_gym.sim.backend.current_backend`): :func:`rollout` of
    ``model`` in this process.  On a remote one: blocks of :data:`ROLLOUT_BLOCK` seeds, each a
    :func:`rollout_block` task that loads the policy from ``model_path`` (which a worker on
    another node must see at the same path), concatenated in seed order: the same numbers.
    """
    from exo_gym.sim.backend import current_backend

    be = current_backend()
    if be is None or not be.remote:
        return rollout(make_predict(model, vecnorm), env_kwargs, seeds, record_gains=record_gains,
                       label="policy")
    seeds = [int(s) for s in seeds]
    path, kw = os.path.abspath(model_path), _absolute_files(env_kwargs)
    calls = [(path, trust_pickle, kw, seeds[i:i + ROLLOUT_BLOCK], record_gains)
             for i in range(0, len(seeds), ROLLOUT_BLOCK)]
    return _concat_episodes(list(be.map(rollout_block, calls)))


def fixed_gains_episodes(env_kwargs: dict, gains, seeds, label: str) -> Episodes:
    """Fixed gains on the same seeds: the env's SimConfig, one batch kernel call."""
    env = open_env(env_kwargs)
    try:
        cfg, objective = _sim_config(env), env_objective(env)
    finally:
        env.close()
    _, arr = cfg.gains_array(gains)
    seeds = [int(s) for s in seeds]
    res = cfg.run_batch(np.repeat(arr[None], len(seeds), axis=0), seeds)
    m = res.metrics
    return Episodes(label, seeds, m.rmse_deg, m.chattering_index, m.control_energy, np.asarray(m.failed),
                    list(m.fail_reason), np.asarray(objective.value_of(m)),
                    np.repeat(arr[None], len(seeds), axis=0))


# --- statistics -------------------------------------------------------------------

#: A std at or below this share of |mean| is rounding noise of identical episodes: reported as 0.
STD_RTOL = 1e-12


def statistics(ep: Episodes) -> dict:
    """Mean, std (population) and CVaR 90% per metric and joint, and of J; failure rate."""
    out = {"episodes": len(ep.seeds), "failure_rate": float(np.mean(ep.failed)),
           "fail_reasons": sorted({r for r in ep.fail_reason if r})}
    for k in METRICS:
        out[k] = summary(getattr(ep, k), std_rtol=STD_RTOL)
    j = summary(ep.J, std_rtol=STD_RTOL)
    out["J"] = {k: float(v) for k, v in j.items()}
    return out


def summary_row(ep: Episodes) -> dict:
    """The flat row the evaluation callback logs."""
    s = statistics(ep)
    return {"J_mean": s["J"]["mean"], "J_cvar90": s["J"]["cvar90"], "failure_rate": s["failure_rate"],
            **{k: s[k]["mean"] for k in METRICS}}


# --- loading a trained policy ------------------------------------------------------

_KINDS = {"best": "the model of the best held-out evaluation during training", "final": "the final model",
          "checkpoint": "the last checkpoint"}


def _find_model(path: Path) -> tuple[Path, Path]:
    """(model.zip, run folder) from a run folder or a model file."""
    if path.is_dir():
        for cand in (path / "best" / "model.zip", path / "model.zip", path / "checkpoint" / "model.zip"):
            if cand.exists():
                return cand, path
        raise ValueError(f"--model: no model.zip in {path} (nor in its best/ or checkpoint/)")
    if not path.exists():
        raise ValueError(f"--model: {path} does not exist")
    if path.suffix != ".zip":
        raise ValueError(f"--model: expected a run folder or a model .zip, got {path}")
    for run in (path.parent, path.parent.parent):
        if (run / "config.json").exists():
            return path, run
    raise ValueError(f"--model: no config.json beside {path} or in its parent folder")


def model_origin(model_path: Path, run: Path, model) -> dict:
    """Which model was loaded: its file, kind (best, final, checkpoint), the step it was saved at."""
    info = read_model_info(model_path.parent)
    kind = info.get("kind") or ("best" if model_path.parent.name == "best" else
                                "checkpoint" if model_path.parent.name == "checkpoint" else "final")
    out = {"file": str(model_path), "kind": kind, "description": _KINDS.get(kind, kind),
           "timesteps": int(info.get("timesteps", model.num_timesteps)),
           "requested_timesteps": info.get("requested_timesteps"), "eval_J_mean": info.get("eval_J_mean"),
           "eval_episodes": info.get("eval_episodes")}
    return out


def loaded_line(origin: dict) -> str:
    """``loaded RUN/best/model.zip: the best held-out ..., saved at step N of M (J ... on K seeds)``."""
    of = f" of {origin['requested_timesteps']} requested" if origin.get("requested_timesteps") else ""
    j = (f"; held-out J {origin['eval_J_mean']:.4g} on {origin['eval_episodes']} callback seeds"
         if origin.get("eval_J_mean") is not None and origin.get("eval_episodes") else "")
    return f"loaded {origin['file']}: {origin['description']}, saved at step {origin['timesteps']}{of}{j}"


def load_policy(path, trust_pickle: bool = False) -> tuple:
    """(model, vecnorm or None, run config, model path) of a run folder or model.zip.

    Nothing in the folder runs code: the config is JSON, the model is read by
    :func:`agents.files.load_model`, the statistics are ``vecnormalize.json`` (a legacy
    ``vecnormalize.pkl`` only with ``trust_pickle``, by the arrays-only unpickler)."""
    model_path, run = _find_model(Path(path))
    conf = read_run_config(run / "config.json")
    if isinstance(conf["env_kwargs"].get("gains"), str) and (run / "base_gains.json").is_file():
        # the run's own copy of its base gains, wherever the folder has moved
        conf["env_kwargs"]["gains"] = str(run / "base_gains.json")
    env = _open_run_env(conf["env_kwargs"], run)
    try:
        spaces = (env.observation_space, env.action_space)
    finally:
        env.close()
    model = load_model(model_path, spaces, conf.get("hyperparams") or {})
    vn_path = stats_path(model_path.parent, trust_pickle)
    vecnorm = load_vecnormalize_stats(vn_path, trust_pickle) if vn_path is not None else None
    try:
        normalize = normalize_kwargs((conf.get("hyperparams") or {}).get("normalize"))
    except ValueError as exc:
        raise ValueError(f"run config {run / 'config.json'}: {exc}") from None
    if vecnorm is None and normalize is not None and normalize.get("norm_obs", True):
        raise ValueError(f"{model_path.parent}: no vecnormalize.json beside {model_path.name} (the run "
                         "normalises observations; without the statistics the policy sees other inputs)")
    if vecnorm is not None:
        vecnorm.training = False
    return model, vecnorm, conf, model_path


def _open_run_env(env_kwargs: dict, run: Path):
    try:
        return open_env(env_kwargs)
    except (ValueError, TypeError, KeyError, AttributeError) as exc:
        from exo_gym.sim.limits import LimitError

        if isinstance(exc, LimitError):
            raise
        msg = first_line(exc)
        raise ValueError(f"run config {run / 'config.json'}: env_kwargs: {msg}") from None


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
             trust_pickle: bool = False, backend: Callable | None = None) -> dict:
    """Evaluate a run folder or model.zip; write Markdown, JSON and figures; return the result.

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
    m, vecnorm, conf, model_path = load_policy(model, trust_pickle)
    given = Path(model)
    run = given if given.is_dir() else _find_model(given)[1]
    origin = model_origin(model_path, run, m)
    env_kwargs = dict(conf["env_kwargs"])
    if scenario is not None:
        env_kwargs["scenario"] = scenario
    controller = env_kwargs.get("controller", "smc_irc")
    if controller not in CONTROLLERS:
        raise ValueError(f"run config: unknown controller {controller!r}")
    bl = _parse_baselines(baselines, controller)
    seeds = held_out_seeds(seed, episodes)
    try:
        env = _open_run_env(env_kwargs, run)
    except ValueError as exc:
        if scenario is None:
            raise
        raise ValueError(f"--scenario {scenario}: {str(exc).split('env_kwargs: ', 1)[-1]}") from None
    try:   # every episode of the command (policy and baselines), before any runs
        _sim_config(env).check_size(episodes * (1 + len(bl)), what=f"evaluate ({episodes} episodes x "
                                    f"{1 + len(bl)} controllers)")
    finally:
        env.close()
    scen = Path(str(env_kwargs["scenario"])).stem
    name = f"evaluate-{scen}-{seed}-{timestamp()}"
    base = given if given.is_dir() else given.parent
    folder = run_dir(out if out else str(unused_folder(base, name)), name, overwrite)
    schedule = env_kwargs.get("mode") == "schedule"
    with use_backend(backend()) if backend is not None else contextlib.nullcontext():
        results = [policy_episodes(model_path, m, vecnorm, env_kwargs, seeds, record_gains=schedule,
                                   trust_pickle=trust_pickle)]
        for label, g in bl:
            results.append(fixed_gains_episodes(env_kwargs, g, seeds, label))
    stats = {ep.label: statistics(ep) for ep in results}
    result = {
        "model": str(model_path), "run": str(run), "loaded": origin, "mode": env_kwargs.get("mode"),
        "controller": controller, "scenario": scen, "env_kwargs": env_kwargs,
        "seeds": {"scheme": "2**32 + seed * 2**20 + k", "seed": seed, "episodes": episodes,
                  "first": seeds[0], "last": seeds[-1]},
        "controllers": stats, "comparison": _comparison(results),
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


def unused_folder(base: Path, name: str) -> Path:
    """``base/name``, or ``base/name-2``, ``-3``, ... if it exists: a default output folder (named by
    the time, to the second) never collides with an earlier command's."""
    path, k = Path(base) / name, 2
    while path.exists():
        path, k = Path(base) / f"{name}-{k}", k + 1
    return path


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


def _f(v: float) -> str:
    return f"{v:.4g}"


def markdown_tables(result: dict) -> str:
    """The Markdown report: J per controller, per-joint metrics, comparison, policy gains."""
    st = result["controllers"]
    s = result["seeds"]
    lines = [f"# Evaluation: {result['mode']} policy, {result['controller']}, "
             f"scenario {result['scenario']}", "",
             f"Model `{result['model']}`; {s['episodes']} held-out scenario seeds "
             f"{s['first']}..{s['last']} (`--seed {s['seed']}`); deterministic policy.", "",
             *([f"Loaded: {result['loaded']['description']}, saved at step "
                f"{result['loaded']['timesteps']}"
                + (f" of {result['loaded']['requested_timesteps']} requested"
                   if result['loaded'].get('requested_timesteps') else "") + ".", ""]
               if result.get("loaded") else []),
             "| gains | mean J | std J | CVaR90 J | failure rate |", "|---|---:|---:|---:|---:|"]
    for label, d in st.items():
        lines.append(f"| {label} | {_f(d['J']['mean'])} | {_f(d['J']['std'])} | {_f(d['J']['cvar90'])} | "
                     f"{d['failure_rate']:.3f} |")
    lines += ["", "| gains | joint | RMSE mean (deg) | RMSE std | RMSE CVaR90 | CI mean (Nm) | CI std | "
              "CI CVaR90 | EN mean (Nm s) | EN std | EN CVaR90 |",
              "|---|---|" + "---:|" * 9]
    for label, d in st.items():
        for j, joint in enumerate(JOINTS):
            cells = []
            for k in METRICS:
                cells += [_f(d[k]["mean"][j]), _f(d[k]["std"][j]), _f(d[k]["cvar90"][j])]
            lines.append(f"| {label} | {joint} | " + " | ".join(cells) + " |")
    if result["comparison"]:
        lines += ["", "| policy vs | mean J policy | mean J baseline | improvement | win rate | "
                  "RMSE CVaR90 not worse (all joints) |", "|---|---:|---:|---:|---:|---|"]
        for label, c in result["comparison"].items():
            lines.append(f"| {label} | {_f(c['J_mean_policy'])} | {_f(c['J_mean_baseline'])} | "
                         f"{100 * c['J_improvement']:+.2f}% | {c['win_rate']:.2f} | "
                         f"{'yes' if c['rmse_cvar90_not_worse'] else 'no'} |")
    lines += ["", "Gains the policy put out (time-averaged per episode for a schedule; mean [min, max] "
              "over episodes, hip/knee/ankle):", ""]
    for n, d in result["policy_gains"].items():
        cells = [f"{_f(a)} [{_f(b)}, {_f(c)}]" for a, b, c in zip(d["mean"], d["min"], d["max"], strict=True)]
        lines.append(f"- `{n}`: " + "; ".join(cells))
    if result["figures"]:
        lines += ["", "Figures: " + ", ".join(f"`{Path(f).name}`" for f in result["figures"])]
    return "\n".join(lines) + "\n"


# --- figures ------------------------------------------------------------------------

def j_figure(results: list[Episodes], path) -> Path:
    """J per held-out seed for each controller (sorted by the first baseline's J), and box plots."""
    from exo_gym.io import atomic_savefig

    fig, (a1, a2) = new_figure(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [3, 1]})
    order = np.argsort(results[-1].J)
    for ep in results:
        a1.plot(np.arange(len(order)), ep.J[order], ".-" if len(order) < 30 else "-", lw=1, label=ep.label)
    a1.set_xlabel(f"held-out episode, ranked by {results[-1].label}'s J (best left)")
    a1.set_ylabel("J")
    a1.legend()
    a1.grid(alpha=0.3)
    a2.boxplot([ep.J for ep in results], tick_labels=[ep.label for ep in results])
    a2.set_ylabel("J")
    a2.tick_params(axis="x", labelrotation=20)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    return Path(path)


def _plain_log_ticks(ax) -> None:
    """Log axis with plain-number labels at 1..9 x 10^k (a narrow range gets labelled ticks
    instead of matplotlib's unlabelled minor ticks or crowded 6x10^1 labels)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    ax.yaxis.set_major_locator(LogLocator(base=10, subs=tuple(range(1, 10)), numticks=12))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.yaxis.set_minor_formatter(NullFormatter())


def gain_schedule_figure(results: list[Episodes], controller: str, decision_dt: float, gait_period: float,
                         path, bins: int = 50) -> Path:
    """The policy's gains over the gait cycle (median and 10-90% band over episodes and cycles),
    with the fixed baselines' gains as horizontal lines."""
    from exo_gym.io import atomic_savefig

    pol = results[0]
    names = get_controller(controller).gain_names
    allg = np.concatenate(pol.trajectories)                     # (sum T, NGAIN, 3)
    varies = [n for i, n in enumerate(names) if np.ptp(allg[:, i, :]) > 0] or list(names)
    fig, axes = new_figure(len(varies), 3, figsize=(12, 2.4 * len(varies)), squeeze=False, sharex=True)
    phase = np.concatenate([(np.arange(len(t)) * decision_dt % gait_period) / gait_period
                            for t in pol.trajectories])
    idx = np.minimum((phase * bins).astype(int), bins - 1)
    centres = (np.arange(bins) + 0.5) / bins
    for r, n in enumerate(varies):
        row = names.index(n)
        for j, joint in enumerate(JOINTS):
            ax = axes[r, j]
            v = allg[:, row, j]
            q = np.array([np.percentile(v[idx == b], [10, 50, 90]) if np.any(idx == b) else [np.nan] * 3
                          for b in range(bins)])
            ax.fill_between(centres, q[:, 0], q[:, 2], alpha=0.3, label="policy 10-90%")
            ax.plot(centres, q[:, 1], lw=1.5, label="policy median")
            for ep in results[1:]:
                ax.axhline(ep.gains[0, row, j], ls="--", lw=1, color="k" if ep.label == "table3" else "C3",
                           label=ep.label)
            ax.set_yscale("log")
            _plain_log_ticks(ax)
            ax.grid(alpha=0.3, which="both")
            if r == 0:
                ax.set_title(joint)
            if j == 0:
                ax.set_ylabel(n)
            if r == len(varies) - 1:
                ax.set_xlabel("gait phase")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{controller}: gains of the schedule policy over the gait cycle "
                 f"({len(pol.trajectories)} held-out episodes)")
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    return Path(path)
