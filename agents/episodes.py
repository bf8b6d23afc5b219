"""Episodes of a policy or of fixed gains on scenario seeds, and their statistics.

Seed scheme (scenario seeds, i.e. ``reset(options={"scenario_seed": s})``): three disjoint pools.

* training pool: env ``i`` of a run with ``--seed S`` is reset with seed ``S + i`` once; its
  episodes' scenario seeds are then drawn by the env from its ``np_random``, in
  ``[0, 2**31)`` (:data:`~exo_gym.sim.stats.TRAIN_SEED_HIGH`);
* selection pool, ``[2**31, 2**32)``: what anything is chosen on.  The evaluation callback during
  training (``best/``, the sweep's scheduler): ``2**31 + k``, ``k < eval_episodes``
  (:func:`callback_seeds`); the sweep's top-k ranking with ``evaluation.seed S``:
  ``2**31 + 2**30 + S * 2**20 + k`` (:func:`selection_seeds`, ``S < 1024``);
* test pool, ``[2**32, 2**63)``: what results are reported on, chosen on by nothing.
  ``exo-gym evaluate --seed S --episodes N`` and the sweep's final report:
  ``2**32 + S * 2**20 + k``, ``k < N`` (:func:`held_out_seeds`).

The blocks are :func:`exo_gym.sim.stats.block_seeds` with the constants of
:mod:`exo_gym.sim.stats`; the statistics are :func:`exo_gym.sim.stats.summary`.

Every controller (the policy, Table 3, a tuned file) runs on the same seeds,
and every J comes from the one objective, :class:`exo_gym.sim.objective.Objective`
of the env.  Fixed gains run through the env's own :class:`~exo_gym.sim.config.SimConfig`
in one batch kernel call (the same episodes the env steps; a test checks this).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from exo_gym.control.registry import get_controller
from exo_gym.sim.stats import (
    BOOTSTRAP_REPS,
    CALLBACK_BLOCK,
    EVAL_SEED_BASE,
    SELECT_BLOCK,
    SELECT_SEED_BASE,
    TEST_BLOCK,
    TEST_SEED_BASE,
    block_seeds,
    interval_estimate,
    intervals_overlap,
    iqm,
    probability_of_improvement,
    summary,
)

__all__ = ["METRICS", "POOLS", "callback_seeds", "selection_seeds", "held_out_seeds", "pool_seeds",
           "interval_report", "open_env", "env_objective", "sim_config",
           "make_predict", "Episodes", "rollout", "fixed_gains_episodes", "STD_RTOL", "statistics",
           "summary_row"]

METRICS = ("rmse_deg", "chattering_index", "control_energy")


#: The evaluation pools of :func:`pool_seeds` (the training pool is the env's own draws).
POOLS = ("selection", "test")
#: Blocks of the sweep's selection pool: they end where the test pool starts.
SELECT_BLOCKS = (TEST_SEED_BASE - SELECT_SEED_BASE) // SELECT_BLOCK


def callback_seeds(n: int) -> list[int]:
    """Scenario seeds of the evaluation callback during training (selection pool, its first block)."""
    return block_seeds(EVAL_SEED_BASE, 0, n, CALLBACK_BLOCK)


def selection_seeds(seed: int, n: int) -> list[int]:
    """Scenario seeds of the sweep's top-k ranking with ``evaluation.seed: seed`` (selection pool)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < SELECT_BLOCKS:
        raise ValueError(f"seed must be an integer in [0, {SELECT_BLOCKS - 1}] (the selection pool's "
                         f"blocks end where the test pool's seeds start), got {seed!r}")
    return block_seeds(SELECT_SEED_BASE, seed, n, SELECT_BLOCK)


def held_out_seeds(seed: int, n: int) -> list[int]:
    """Scenario seeds of ``exo-gym evaluate --seed seed --episodes n`` (test pool)."""
    return block_seeds(TEST_SEED_BASE, seed, n, TEST_BLOCK)


def pool_seeds(pool: str, seed: int, n: int) -> list[int]:
    """The ``n`` seeds of block ``seed`` of ``pool`` (one of :data:`POOLS`)."""
    if pool == "selection":
        return selection_seeds(seed, n)
    if pool == "test":
        return held_out_seeds(seed, n)
    raise ValueError(f"pool must be one of {list(POOLS)}, got {pool!r}")


# --- the env's pieces -------------------------------------------------------------

def open_env(env_kwargs: dict):
    import gymnasium as gym

    return gym.make("exo_gym:ExoLeg-v0", disable_env_checker=True, **env_kwargs)


def env_objective(env):
    """The env's :class:`~exo_gym.sim.objective.Objective` (J of its settings)."""
    return env.unwrapped.objective


def sim_config(env):
    """The env's :class:`~exo_gym.sim.config.SimConfig`."""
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
            label: str = "policy", envs: list | None = None, mean_gains: bool = True,
            progress: Callable[[int], None] | None = None) -> Episodes:
    """Run ``predict`` on one episode per scenario seed, ``n_parallel`` envs stepped in lockstep.

    Each env is reset with ``seed=s, options={"scenario_seed": s}``, so an episode
    depends on its seed only.  ``envs``: already opened envs to use (kept open).
    ``mean_gains=False`` (the training's evaluation callback, which logs the metrics only)
    skips the per-step gain arrays: ``Episodes.gains`` is then NaN (and ``record_gains`` is
    ignored); every other field is the same.  ``progress``, if given, is called with the number
    of episodes of each chunk when it is done (for a progress bar).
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
            if progress is not None:
                progress(len(chunk))
    finally:
        if own:
            for e in envs:
                e.close()
    m = {k: np.array(v) for k, v in rows.items()}
    f = np.array(failed)
    return Episodes(label, seeds, m["rmse_deg"], m["chattering_index"], m["control_energy"], f, reasons,
                    np.asarray(objective.value(m["rmse_deg"], m["chattering_index"], m["control_energy"], f)),
                    np.array(gains), np.array(rets), trajs)


def fixed_gains_episodes(env_kwargs: dict, gains, seeds, label: str) -> Episodes:
    """Fixed gains on the same seeds: the env's SimConfig, one batch kernel call."""
    env = open_env(env_kwargs)
    try:
        cfg, objective = sim_config(env), env_objective(env)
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


# --- intervals over training seeds --------------------------------------------------

def _poi(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return probability_of_improvement(x, y, better="lower")


def _relative(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Relative improvement of the IQM of ``x`` over that of ``y``: ``(IQM y - IQM x) / IQM y``."""
    b = iqm(y)
    return (b - iqm(x)) / b


def _estimate(e: tuple) -> dict:
    return {"point": e[0], "low": e[1], "high": e[2]}


def interval_report(policy_J, baselines: dict, reps: int = BOOTSTRAP_REPS, seed: int = 0,
                    pool: str = "test") -> dict:
    """IQM of J with its 95 % stratified-bootstrap interval, per baseline the probability of
    improvement and the relative improvement of IQM with theirs, and whether it is within noise.

    Parameters
    ----------
    policy_J : array_like, shape (runs, episodes)
        J of each trained policy (a training seed) on the same test episodes.
    baselines : dict of str to array_like, shape (episodes,)
        J of fixed gains on those episodes (the same for every run: fixed gains do not train).
    reps, seed : int
        Bootstrap resamples and the seed of their Generator (:func:`~exo_gym.sim.stats.interval_estimate`).
    pool : str
        The pool the episodes come from (:data:`POOLS`), named in ``over``.

    Returns
    -------
    dict
        ``over``: ``"training seeds x test episodes"`` (several runs: the runs are resampled within
        each episode, rliable's stratified bootstrap, the baselines then fixed per episode) or
        ``"test episodes"`` (one run: the episodes are resampled, the only spread there is;
        ``pool`` names the pool);
        ``runs``, ``episodes``; ``iqm``: ``{point, low, high}`` of the policy; ``vs``: per baseline
        its ``iqm``, ``probability_of_improvement`` (P(policy J < baseline J), ties one half),
        ``relative_improvement`` ((IQM baseline - IQM policy) / IQM baseline) and ``within_noise``
        (the two IQM intervals overlap, :func:`~exo_gym.sim.stats.intervals_overlap`).
    """
    p = np.asarray(policy_J, dtype=float)
    if p.ndim != 2:
        raise ValueError(f"policy_J must be a (runs, episodes) matrix, got shape {p.shape}")
    runs = p.shape[0]

    def layout(a):     # one run: its episodes are the runs of a single task
        a = np.asarray(a, dtype=float)
        return (a if a.ndim == 2 else a[None, :]) if runs > 1 else a.reshape(-1, 1)

    pm = layout(p)
    kw = dict(reps=reps, seed=seed)
    own = interval_estimate(iqm, pm, **kw)
    vs = {}
    for label, b in baselines.items():
        bm = layout(b)
        biqm = interval_estimate(iqm, bm, **kw)
        vs[label] = {"iqm": _estimate(biqm),
                     "probability_of_improvement": _estimate(interval_estimate(_poi, pm, bm, **kw)),
                     "relative_improvement": _estimate(interval_estimate(_relative, pm, bm, **kw)),
                     "within_noise": bool(intervals_overlap(own, biqm))}
    return {"over": f"training seeds x {pool} episodes" if runs > 1 else f"{pool} episodes",
            "runs": runs, "episodes": int(p.shape[1]), "confidence": 0.95, "reps": int(reps),
            "bootstrap_seed": int(seed), "iqm": _estimate(own), "vs": vs}
