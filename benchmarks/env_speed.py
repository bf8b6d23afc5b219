"""Step rates of ``ExoLeg-v0``: the ``env`` section of ``exo-gym bench`` (:func:`bench_env`, also named
:func:`bench`).

Everything goes through ``gymnasium.make`` / ``make_vec`` with their default
wrappers, random actions drawn up front, medians over repeats after a
warm-up.  Single-env numbers run on one core (``numba.set_num_threads(1)``);
the vector env runs on one thread and on all of numba's threads.
Gymnasium's ``Pendulum-v1`` is measured in the same run as the yardstick.

**The kernel-only baselines do the env's own kernel calls.**  Random actions
make some episodes fail early; the env resets them, so the batch goes out of
step and most vector steps go through the kernel's ``run_batch_rows`` with a stop
per row (``kernel_batch_rows_share`` says how many), with gains that change every
decision.  A baseline of the batch in step with fixed gains would do different
work.  So the bench records every kernel call of one env run (its states, gains
and stops; :class:`_Recorder`), and the baseline replays exactly those calls with
no Python around them but the row copies the env's resets make (the replay must
end in the env's final states bit for bit: ``kernel_replay_exact``).  Env and
replay run back to back in each repeat, and the ratios are the medians of the
per-repeat ratios, so a change of machine load between repeats cancels out.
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


class _Recorder:
    """Stands in for a core's kernel module and records every call (copies of its inputs, and
    the states the latest call left)."""

    def __init__(self, kernel) -> None:
        self.kernel = kernel
        self.calls: list = []
        self.last = None

    def _record(self, name: str, states, stop, cfg, gains, *tail) -> None:
        self.calls.append((name, states.copy(), np.copy(stop), gains.copy()))
        getattr(self.kernel, name)(states, stop, cfg, gains, *tail)
        self.last = states.copy()

    def run_segment(self, *args) -> None:
        self._record("run_segment", *args)

    def run_batch(self, *args) -> None:
        self._record("run_batch", *args)

    def run_batch_rows(self, *args) -> None:
        self._record("run_batch_rows", *args)


def _record_calls(core, run) -> tuple[list, np.ndarray]:
    """The kernel calls ``run()`` makes through ``core`` (which keeps its real kernel after),
    and the states its last call left (before any reset that followed it)."""
    rec = _Recorder(core.kernel)
    core.kernel = rec
    try:
        run()
    finally:
        core.kernel = rec.kernel
    return rec.calls, rec.last


def _replay(core, calls: list):
    """``(run, final)``: ``run()`` repeats the recorded kernel calls on one state array, copying
    in before a call only the rows the env reset since the last one; ``final()`` is that array."""
    single = calls[0][0] == "run_segment"
    tail = ((core.plant[0], core.nom[0], core.exo[0], core.noise[0], core._ref, core.rec[0]) if single
            else (core.plant, core.nom, core.exo, core.noise, core._ref, core.rec))
    cfg = core._cfg
    plan = [(getattr(core.kernel, name), int(stop) if stop.ndim == 0 else stop, gains)
            for name, _, stop, gains in calls]
    first = calls[0][1].reshape(-1, calls[0][1].shape[-1])
    # one pass finds the resets: a call's recorded input differs from the previous call's
    # output only in the rows the env reset in between (NaN equal to NaN: failed states)
    st = first.copy()
    resets: list = []
    for i, (fn, stop, gains) in enumerate(plan):
        if i:
            nxt = calls[i][1].reshape(st.shape)
            rows = np.flatnonzero(np.any((nxt != st) & ~(np.isnan(nxt) & np.isnan(st)), axis=1))
            if rows.size:
                st[rows] = nxt[rows]
            resets.append((rows, nxt[rows].copy()) if rows.size else None)
        else:
            resets.append(None)
        fn(st[0] if single else st, stop, cfg, gains, *tail)
    work = np.empty_like(first)

    def run():
        work[:] = first
        for (fn, stop, gains), reset in zip(plan, resets, strict=True):
            if reset is not None:
                work[reset[0]] = reset[1]
            fn(work[0] if single else work, stop, cfg, gains, *tail)

    def final():
        run()
        return work

    return run, final


def _paired(env_run, kernel_run, repeats: int) -> tuple[list, list]:
    """Seconds of ``env_run()`` and ``kernel_run()``, back to back in each of ``repeats`` rounds."""
    env_run()
    kernel_run()
    te, tk = [], []
    for _ in range(repeats):
        te.append(env_run())
        t0 = time.perf_counter()
        kernel_run()
        tk.append(time.perf_counter() - t0)
    return te, tk


def _single_env_rate(env, steps: int, repeats: int, seed: int = 0) -> float:
    acts = np.random.default_rng(seed).uniform(-1, 1, (steps, *env.action_space.shape)).astype(np.float32)
    env.reset(seed=seed)

    def run():
        for a in acts:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()

    return _median_rate(run, steps, repeats)


def _single_env_vs_kernel(env, steps: int, repeats: int, seed: int = 0) -> dict:
    """Schedule-mode single env against the replay of its own kernel calls (one per step)."""
    acts = np.random.default_rng(seed).uniform(-1, 1, (steps, *env.action_space.shape)).astype(np.float32)
    core = env.unwrapped.core
    ends = [0]

    def run_env():
        env.reset(seed=seed)
        n = 0
        t0 = time.perf_counter()
        for a in acts:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                n += 1
                env.reset()
        dt = time.perf_counter() - t0
        ends[0] = n
        return dt

    calls, final = _record_calls(core, run_env)
    kernel_run, replayed = _replay(core, calls)
    exact = bool(np.array_equal(replayed()[0], final, equal_nan=True))
    te, tk = _paired(run_env, kernel_run, repeats)
    env_us = [t / steps * 1e6 for t in te]
    kern_us = [t / len(calls) * 1e6 for t in tk]
    return {"schedule_steps_per_s": 1e6 / float(np.median(env_us)),
            "kernel_intervals_per_s": 1e6 / float(np.median(kern_us)),
            "single_env_overhead_us": float(np.median([e - k * len(calls) / steps
                                                       for e, k in zip(env_us, kern_us, strict=True)])),
            "single_env_resets": ends[0],
            "single_kernel_replay_exact": exact}


def _vector_vs_kernel(venv, steps: int, repeats: int, seed: int = 0) -> dict:
    """``venv`` (schedule mode) against the replay of its own kernel calls, in one run."""
    n = venv.num_envs
    acts = np.random.default_rng(seed).uniform(-1, 1, (steps, *venv.action_space.shape)).astype(np.float32)
    core = venv.unwrapped.core

    def run_env():
        venv.reset(seed=seed)
        t0 = time.perf_counter()
        for a in acts:
            venv.step(a)
        return time.perf_counter() - t0

    calls, final = _record_calls(core, run_env)
    kernel_run, replayed = _replay(core, calls)
    exact = bool(np.array_equal(replayed(), final, equal_nan=True))
    te, tk = _paired(run_env, kernel_run, repeats)
    vec = [steps * n / t for t in te]
    kern = [steps * n / t for t in tk]
    return {"vector": float(np.median(vec)), "kernel": float(np.median(kern)),
            "ratio": float(np.median([v / k for v, k in zip(vec, kern, strict=True)])),
            "python_us": float(np.median([(a - b) / steps * 1e6 for a, b in zip(te, tk, strict=True)])),
            "kernel_us": float(np.median(tk)) / steps * 1e6,
            "rows_share": sum(c[0] == "run_batch_rows" for c in calls) / max(len(calls), 1),
            "exact": exact}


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


def _kernel_in_step_rate(env, n_envs: int, repeats: int) -> float:
    """Transitions per second of ``run_batch`` on ``n_envs`` episodes kept in step with the base
    gains (the batch kernel's best case, not what the env with random actions does)."""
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

    Keys (rates per second unless said otherwise):

    * ``schedule_steps_per_s``: one env, schedule mode, random actions (its
      ``single_env_resets`` resets included);
      ``kernel_intervals_per_s``: the replay of that run's ``run_segment`` calls;
      ``single_env_overhead_us``: the env's time per step beyond its kernel call (median
      over repeats of the paired difference).
    * ``vector_transitions_per_s`` (all numba threads) and ``_1thread``: ``make_vec``
      with ``n_envs`` envs, schedule mode; ``kernel_batch_transitions_per_s`` and
      ``_1thread``: the replay of that run's ``run_batch``/``run_batch_rows`` calls;
      ``vector_over_kernel`` and ``_1thread``: their ratio;
      ``vector_python_us_per_step`` and ``_1thread``: the vector env's time per step
      beyond the kernel; ``kernel_batch_us_per_step`` and ``_1thread``: the kernel's;
      ``kernel_batch_rows_share``: share of those calls that take a stop per row;
      ``kernel_batch_in_step_transitions_per_s``: ``run_batch`` with every episode in step
      and fixed gains (the kernel's best case).
    * ``vector_speedup`` and ``_1thread``: vector / single-env schedule rate.
    * ``episodic_steps_per_s`` (a reset and a 10 s episode each), ``pendulum_steps_per_s``.
    * ``kernel_replay_exact``: every replay ended in its env run's states bit for bit.
    * settings and the machine's load average at the start and the end.
    """
    import gymnasium as gym
    import numba

    import exo_gym  # noqa: F401  (registers ExoLeg-v0)

    threads = numba.get_num_threads()
    out: dict = {"controller": controller, "n_envs": n_envs, "repeats": repeats,
                 "numba_threads": threads, "load_average_1min": os.getloadavg()[0]}
    exact = []
    try:
        numba.set_num_threads(1)
        env = gym.make("exo_gym:ExoLeg-v0", mode="schedule", controller=controller)
        single = _single_env_vs_kernel(env, 5000, repeats)
        exact.append(single.pop("single_kernel_replay_exact"))
        out.update(single)
        episodic = gym.make("exo_gym:ExoLeg-v0", mode="episodic", controller=controller)
        out["episodic_steps_per_s"] = _single_env_rate(episodic, 40, repeats)
        out["pendulum_steps_per_s"] = _single_env_rate(gym.make("Pendulum-v1"), 20000, repeats)
        venv = gym.make_vec("exo_gym:ExoLeg-v0", num_envs=n_envs, mode="schedule", controller=controller)
        for nt, suffix in ((1, "_1thread"), (threads, "")):
            numba.set_num_threads(nt)
            r = _vector_vs_kernel(venv, 100, repeats)
            exact.append(r["exact"])
            out["vector_transitions_per_s" + suffix] = r["vector"]
            out["kernel_batch_transitions_per_s" + suffix] = r["kernel"]
            out["vector_over_kernel" + suffix] = r["ratio"]
            out["vector_python_us_per_step" + suffix] = r["python_us"]
            out["kernel_batch_us_per_step" + suffix] = r["kernel_us"]
            out["kernel_batch_rows_share"] = r["rows_share"]
        out["kernel_batch_in_step_transitions_per_s"] = _kernel_in_step_rate(env, n_envs, repeats)
    finally:
        numba.set_num_threads(threads)
    out["kernel_replay_exact"] = all(exact)
    out["vector_speedup"] = out["vector_transitions_per_s"] / out["schedule_steps_per_s"]
    out["vector_speedup_1thread"] = out["vector_transitions_per_s_1thread"] / out["schedule_steps_per_s"]
    out["load_average_1min_end"] = os.getloadavg()[0]
    return out


#: The section's entry point under the name every ``bench`` module offers.
bench = bench_env
