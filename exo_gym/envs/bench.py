"""Step rates of ``ExoLeg-v0`` (``exo-gym bench`` calls :func:`bench_env`, also named :func:`bench`).

Everything goes through ``gymnasium.make`` / ``make_vec`` with their default
wrappers, random actions drawn up front, medians over repeats after a
warm-up.  Single-env numbers run on one core (``numba.set_num_threads(1)``);
the vector env uses numba's threads (all cores) and, for comparison, one.
Gymnasium's ``Pendulum-v1`` is measured in the same run as the yardstick, and
the kernel alone (the same decision intervals without any Python around them)
shows how much of a step is simulation.
"""

from __future__ import annotations

import os
import time

import numpy as np

__all__ = ["bench_env", "bench"]


def _median_rate(run, count: int, repeats: int) -> float:
    """Median of ``count / seconds`` over ``repeats`` calls of ``run()`` (after one warm-up)."""
    run()
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        rates.append(count / (time.perf_counter() - t0))
    return float(np.median(rates))


def _single_env_rate(env, steps: int, repeats: int, seed: int = 0) -> float:
    acts = np.random.default_rng(seed).uniform(-1, 1, (steps, *env.action_space.shape)).astype(np.float32)
    env.reset(seed=seed)

    def run():
        for a in acts:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()

    return _median_rate(run, steps, repeats)


def _vector_rate(venv, steps: int, repeats: int, seed: int = 0) -> float:
    acts = np.random.default_rng(seed).uniform(-1, 1, (steps, *venv.action_space.shape)).astype(np.float32)
    venv.reset(seed=seed)

    def run():
        for a in acts:
            venv.step(a)

    return _median_rate(run, steps * venv.num_envs, repeats)


def _kernel_inputs(env, n_envs: int) -> tuple:
    """(sim, kernel inputs of scenario seed 0 with ``n_envs`` rows, decision-interval stops)."""
    core = env.unwrapped.core
    sim = core.sim
    st0, pv, exo, noise, _ = sim.episode_inputs(0)
    g = core.space.to_array(np.zeros(core.dim))
    ds = core.decision_steps
    stops = [min(k, sim.n_steps) for k in range(ds, sim.n_steps + ds, ds)]

    def rows(x):
        return np.broadcast_to(x, (n_envs, *x.shape)).copy()

    inputs = (rows(st0), rows(g), rows(pv), rows(sim.nom_vec), rows(exo), rows(noise))
    return sim, inputs, stops


def _kernel_interval_rate(env, repeats: int) -> float:
    """Decision intervals per second of the kernel alone, called from Python (one episode)."""
    sim, (states0, g, pv, nom, exo, noise), stops = _kernel_inputs(env, 1)
    kn, cfg, ref, rec = sim.kernel, sim.cfg, sim.ref_args(), np.zeros((5, 0, 3))

    def run():
        st = states0[0].copy()
        for k in stops:
            kn.run_segment(st, k, cfg, g[0], pv[0], nom[0], exo[0], noise[0], ref, rec)

    return _median_rate(run, len(stops), repeats)


def _kernel_batch_rate(env, n_envs: int, repeats: int) -> float:
    """Transitions per second of the kernel alone on ``n_envs`` episodes in one batch."""
    sim, (states0, *rows), stops = _kernel_inputs(env, n_envs)
    kn, cfg = sim.kernel, sim.cfg
    args = (*rows, sim.ref_args(), np.zeros((n_envs, 5, 0, 3)))

    def run():
        st = states0.copy()
        for k in stops:
            kn.run_batch(st, k, cfg, *args)

    return _median_rate(run, len(stops) * n_envs, repeats)


def bench_env(repeats: int = 5, n_envs: int = 64, controller: str = "smc_irc") -> dict:
    """Measure the env's step rates; returns a dict of rates (per second) and settings.

    Keys: ``schedule_steps_per_s``, ``episodic_steps_per_s`` (a reset and a 10 s
    episode each), ``vector_transitions_per_s`` (``n_envs`` envs, schedule mode, all
    numba threads), ``vector_transitions_per_s_1thread``, ``vector_speedup`` and
    ``vector_speedup_1thread`` (vector / single-env schedule rate),
    ``pendulum_steps_per_s``, the machine's load average, and the
    kernel-only ceilings ``kernel_intervals_per_s`` (one episode's decision
    intervals, each a ``run_segment`` call) and ``kernel_batch_transitions_per_s``
    (``n_envs`` episodes per ``run_batch`` call; also on one thread).
    """
    import gymnasium as gym
    import numba

    import exo_gym  # noqa: F401  (registers ExoLeg-v0)

    threads = numba.get_num_threads()
    out: dict = {"controller": controller, "n_envs": n_envs, "repeats": repeats,
                 "numba_threads": threads, "load_average_1min": os.getloadavg()[0]}
    try:
        numba.set_num_threads(1)
        env = gym.make("exo_gym:ExoLeg-v0", mode="schedule", controller=controller)
        out["schedule_steps_per_s"] = _single_env_rate(env, 5000, repeats)
        out["kernel_intervals_per_s"] = _kernel_interval_rate(env, repeats)
        episodic = gym.make("exo_gym:ExoLeg-v0", mode="episodic", controller=controller)
        out["episodic_steps_per_s"] = _single_env_rate(episodic, 40, repeats)
        out["pendulum_steps_per_s"] = _single_env_rate(gym.make("Pendulum-v1"), 20000, repeats)
        venv = gym.make_vec("exo_gym:ExoLeg-v0", num_envs=n_envs, mode="schedule", controller=controller)
        out["vector_transitions_per_s_1thread"] = _vector_rate(venv, 100, repeats)
        out["kernel_batch_transitions_per_s_1thread"] = _kernel_batch_rate(env, n_envs, repeats)
        numba.set_num_threads(threads)
        out["vector_transitions_per_s"] = _vector_rate(venv, 100, repeats)
        out["kernel_batch_transitions_per_s"] = _kernel_batch_rate(env, n_envs, repeats)
    finally:
        numba.set_num_threads(threads)
    out["vector_speedup"] = out["vector_transitions_per_s"] / out["schedule_steps_per_s"]
    out["vector_speedup_1thread"] = out["vector_transitions_per_s_1thread"] / out["schedule_steps_per_s"]
    out["load_average_1min_end"] = os.getloadavg()[0]
    return out


#: The section's entry point under the name every ``bench`` module offers.
bench = bench_env
