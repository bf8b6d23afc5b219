"""Speed of the SIMD batch kernel (:mod:`benchmarks.simd`) per core, against the scalar C yardstick
(:mod:`benchmarks.c_yardstick`) and the per-episode kernel: the ``simd`` section of ``exo-gym bench``.

Everything on one thread, timed in interleaved passes in one process; machines are noisy, so
targets are read as ratios and medians, never asserted in tests.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

__all__ = ["bench_simd", "SIMD_BENCH_EPISODES"]

#: Episodes per SIMD measurement: two tasks of the SIMD kernel's 32 lanes.
SIMD_BENCH_EPISODES = 64


def _one_thread_setup(run, states, count: float):
    """A ``setup`` for :func:`benchmarks.c_yardstick.bench_yardstick`: each call copies ``states``
    and returns ``go``, which runs ``run(copy)`` with numba on one thread (restored after) and
    returns ``count``, the control steps it simulated."""
    import numba

    def setup():
        st = states.copy()

        def go():
            threads = numba.get_num_threads()
            numba.set_num_threads(1)
            try:
                run(st)
            finally:
                numba.set_num_threads(threads)
            return count
        return go
    return setup


def _simd_runner(b: int = SIMD_BENCH_EPISODES):
    """``make(sim, garr) -> setup`` for :func:`benchmarks.c_yardstick.bench_yardstick`: the SIMD
    batch kernel on ``b`` episodes (seeds 0..b-1) on one thread, inputs built once, untimed."""
    from benchmarks.simd import lanes_inputs, lanes_kernel_for

    def make(sim, garr):
        lanes = lanes_kernel_for(sim.spec)
        states, plant, nom, exo, noise, _ = sim.batch_inputs(list(range(b)))
        args = lanes_inputs(lanes, states, np.repeat(garr[None], b, 0), plant, nom, exo, noise)
        ref = sim.ref_args()
        return _one_thread_setup(lambda st: lanes.run_lanes(st, sim.n_steps, sim.cfg, *args[1:], ref),
                                 args[0], float(b * sim.n_steps))

    return make


def _episode_batch_runner(b: int = SIMD_BENCH_EPISODES):
    """As :func:`_simd_runner`, for the per-episode kernel's ``run_batch`` on the same episodes."""
    def make(sim, garr):
        states, plant, nom, exo, noise, _ = sim.batch_inputs(list(range(b)))
        gb = np.repeat(garr[None], b, 0)
        args = (sim.cfg, gb, plant, nom, exo, noise, sim.ref_args(), np.zeros((b, 5, 0, 3)))
        return _one_thread_setup(lambda st: sim.kernel.run_batch(st, sim.n_steps, *args), states,
                                 float(b * sim.n_steps))

    return make


def bench_simd(repeats: int = 5) -> dict:
    """The SIMD batch kernel per core against the scalar C yardstick and our per-episode kernel.

    ``smc_irc``, 10 s episodes (5000 control steps, 4 substeps), ``nominal`` and ``realistic``;
    everything on one thread, timed in interleaved passes in one process
    (:func:`benchmarks.c_yardstick.bench_yardstick`).  Per scenario: ``c_steps_per_s`` (the C
    build), ``kernel_*`` (our per-episode kernel, one episode per call), ``episode_batch_*`` (its
    ``run_batch`` on 64 episodes) and ``simd_batch_*`` (the SIMD kernel on the same 64), each as
    control steps per second and as a ratio to C (``*_over_c``); ``simd_over_episode_batch``.
    Without a C compiler only our two batch kernels are compared.
    """
    from benchmarks.c_yardstick import bench_yardstick

    runners = {"episode_batch": _episode_batch_runner(), "simd_batch": _simd_runner()}
    out = bench_yardstick(episodes=4, repeats=repeats, rates=runners)
    if not out.get("available"):
        from exo_gym.sim.config import SimConfig

        out = {"available": False}
        for name in ("nominal", "realistic"):
            sim = SimConfig(controller="smc_irc", scenario=name)
            garr = sim.gains_array()[1]
            rates = {}
            for key, make in runners.items():
                setup = make(sim, garr)
                setup()()
                rates[key] = statistics.median(
                    steps / t for steps, t in (_timed(setup()) for _ in range(repeats)))
            out[name] = {f"{k}_steps_per_s": v for k, v in rates.items()}
    for name in ("nominal", "realistic"):
        row = out[name]
        row["simd_over_episode_batch"] = row["simd_batch_steps_per_s"] / row["episode_batch_steps_per_s"]
    out["simd_lanes"] = SIMD_BENCH_EPISODES
    return out


def _timed(go) -> tuple[float, float]:
    t0 = time.perf_counter()
    steps = go()
    return steps, time.perf_counter() - t0
