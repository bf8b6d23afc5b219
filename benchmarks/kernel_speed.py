"""Speed of the simulator: the kernel per controller, the batch path, the plain-Python reference,
the first compile and Ray against local.

The ``kernel``, ``python``, ``compile`` and ``ray`` sections of ``exo-gym bench``
(:mod:`exo_gym.cli.bench` collects the sections from ``benchmarks/``).
Timings are medians of repeated runs after a warm-up; machines are noisy, so
targets are read as ratios and medians, never asserted in tests.
"""

from __future__ import annotations

import statistics
import time

import numpy as np


def _median_time(fn, repeats: int) -> float:
    fn()  # warm-up (compilation, caches)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def bench_kernel(repeats: int = 7) -> dict:
    """Per-episode time per controller, batch throughput and the realistic/nominal cost ratio."""
    import numba

    from exo_gym.control.registry import controller_names
    from exo_gym.fields import NGAIN
    from exo_gym.sim.config import SimConfig

    out: dict = {"ms_per_episode": {}, "kernel_ms_per_episode": {}}
    for ctrl in controller_names():
        cfg = SimConfig(controller=ctrl)
        _, garr = cfg.gains_array()
        st0, pv, exo, noise, _ = cfg.episode_inputs(None)
        rec = np.zeros((5, 0, 3))

        def kernel_only(cfg=cfg, garr=garr, st0=st0, pv=pv, exo=exo, noise=noise, rec=rec):
            st = st0.copy()
            cfg.kernel.run_segment(st, cfg.n_steps, cfg.cfg, garr, pv, cfg.nom_vec, exo, noise,
                                   cfg.ref_args(), rec)

        out["kernel_ms_per_episode"][ctrl] = 1e3 * _median_time(kernel_only, repeats)
        out["ms_per_episode"][ctrl] = 1e3 * _median_time(lambda cfg=cfg: cfg.run(None, record=False),
                                                         repeats)
    cfg = SimConfig(controller="smc_irc")
    _, garr = cfg.gains_array()
    nb = 64
    garrs = np.broadcast_to(garr, (nb, NGAIN, 3)).copy()
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    t1 = _median_time(lambda: cfg.run_batch(garrs, None), max(2, repeats // 2))
    numba.set_num_threads(threads)
    tn = _median_time(lambda: cfg.run_batch(garrs, None), max(2, repeats // 2))
    out["single_episodes_per_s"] = nb / t1
    out["batch_episodes_per_s"] = nb / tn
    out["batch_threads"] = threads
    out["batch_speedup"] = t1 / tn
    real = SimConfig(controller="smc_irc", scenario="realistic")
    real.draw(0)  # draw once, as the batch and env paths do (cached per seed)
    t_real = _median_time(lambda: real.run(None, seed=0, record=False), repeats)
    out["realistic_ms_per_episode"] = 1e3 * t_real
    out["realistic_cost_ratio"] = 1e3 * t_real / out["ms_per_episode"]["smc_irc"]
    return out


def bench_python(kernel_ms: float) -> dict:
    """Speed-up of the compiled kernel over the plain-Python reference loop."""
    from exo_gym.sim.pyref import simulate_python

    duration = 0.5
    t0 = time.perf_counter()
    simulate_python("smc_irc", duration=duration)
    t_py = (time.perf_counter() - t0) * (10.0 / duration)
    return {"python_ms_per_episode": 1e3 * t_py, "speedup_vs_python": 1e3 * t_py / kernel_ms}


#: Episodes per block in :func:`bench_ray`: ``exo-gym robustness --chunk``'s default.
RAY_BENCH_BLOCK = 50


def _stream(backend, cfg, garr, seeds, block: int) -> float:
    """Seconds to run ``seeds`` through ``backend.map_batches`` (consumed as robustness does)."""
    t0 = time.perf_counter()
    n = sum(len(m) for _, m in backend.map_batches(cfg, garr, seeds, block))
    assert n == len(seeds)
    return time.perf_counter() - t0


def bench_ray(episodes: int = 1000, pairs: int = 2, block: int = RAY_BENCH_BLOCK) -> dict:
    """Robustness-style throughput on ``--backend ray`` against ``local``, on the same work.

    ``episodes`` realistic 10 s episodes of ``smc_irc`` (Table 3 gains, the robustness seeds of
    seed 0) in blocks of ``block``, streamed through ``map_batches`` as ``exo-gym robustness``
    does.  Local runs on all numba threads; Ray on a private cluster of this machine's CPUs, one
    task per block.  ``pairs`` measurements of each, alternated so that load from other processes
    falls on both.  Ray's startup (``ray.init`` and the workers' first blocks: their imports and
    kernel loads) is timed apart from its steady state; ``ray_over_local`` is the steady-state
    ratio of episodes/s (median over the pairs, with their min and max), and
    ``ray_over_local_with_startup`` counts the startup into one run of ``episodes``.
    """
    from exo_gym.sim.backend import LocalBackend
    from exo_gym.sim.config import SimConfig
    from exo_gym.sim.ray_backend import RayBackend
    from exo_gym.sim.stats import episode_seeds

    cfg = SimConfig(controller="smc_irc", scenario="realistic")
    _, garr = cfg.gains_array()
    seeds = episode_seeds(0, episodes)
    local = LocalBackend()
    _stream(local, cfg, garr, seeds[:2 * block], block)          # warm: kernel loaded, threads up
    t0 = time.perf_counter()
    ray_be = RayBackend()
    t_init = time.perf_counter() - t0
    try:
        # each worker's first block: it imports exo-gym and loads the kernel from the disk cache
        t_first = _stream(ray_be, cfg, garr, seeds[:ray_be.workers * block], block)
        local_s, ray_s = [], []
        for _ in range(max(1, pairs)):
            local_s.append(_stream(local, cfg, garr, seeds, block))
            ray_s.append(_stream(ray_be, cfg, garr, seeds, block))
        workers = ray_be.workers
    finally:
        ray_be.close()
        local.close()
    ratios = sorted(lo / ra for lo, ra in zip(local_s, ray_s, strict=True))
    # the first blocks would have taken their steady-state share anyway: the rest is startup
    steady_first = statistics.median(ray_s) * ray_be.workers * block / episodes
    startup = t_init + max(0.0, t_first - steady_first)
    return {"episodes": episodes, "block": block, "ray_workers": workers,
            "local_threads": local.workers,
            "local_episodes_per_s": episodes / statistics.median(local_s),
            "ray_episodes_per_s": episodes / statistics.median(ray_s),
            "ray_over_local": statistics.median(ratios), "ray_over_local_min": ratios[0],
            "ray_over_local_max": ratios[-1], "ray_startup_s": startup,
            "ray_over_local_with_startup": statistics.median(local_s) / (statistics.median(ray_s) + startup)}


#: What a fresh process compiles for one controller: an episode, a batch, the env and the vector
#: env (run by :func:`bench_compile` in a child process with ``python -c``).
_COMPILE_PROBE = """
import json, sys, time
t0 = time.perf_counter()
import gymnasium as gym
import numpy as np
import exo_gym
from exo_gym.sim.config import SimConfig
c = sys.argv[1]
t1 = time.perf_counter()
exo_gym.simulate(c, duration=0.1, record=False)
cfg = SimConfig(controller=c, duration=0.1)
cfg.run_batch(np.stack([cfg.gains_array(None)[1]] * 4), [None] * 4)
try:
    mode = "schedule"
    env = gym.make("exo_gym:ExoLeg-v0", mode=mode, controller=c, params="all")
except ValueError:    # a controller without the schedule observation's lam (ctc): episodic
    mode = "episodic"
    env = gym.make("exo_gym:ExoLeg-v0", mode=mode, controller=c, params="all")
env.reset(seed=0)
env.step(env.action_space.sample())
vec = gym.make_vec("exo_gym:ExoLeg-v0", num_envs=4, vectorization_mode="vector_entry_point",
                   mode=mode, controller=c, params="all")
vec.reset(seed=0)
vec.step(vec.action_space.sample())
print(json.dumps({"import_s": t1 - t0, "compile_s": time.perf_counter() - t1}))
"""


def _probe(controller: str, kernels: str, numba_cache: str) -> dict:
    import json
    import os
    import subprocess
    import sys

    env = dict(os.environ, EXO_GYM_KERNEL_DIR=kernels, NUMBA_CACHE_DIR=numba_cache, EXO_GYM_QUIET_COMPILE="1")
    out = subprocess.run([sys.executable, "-c", _COMPILE_PROBE, controller], env=env, capture_output=True,
                         text=True, timeout=1800)
    if out.returncode != 0:      # one line, the child's own last words, not a CalledProcessError
        last = (out.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"compile probe of {controller} exited {out.returncode}: {last}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def bench_compile(controllers=None) -> dict:
    """Compile times in fresh processes (seconds, wall), each compiling what one controller needs
    for ``simulate``, a batch, the env and the vector env.

    * ``compile_shared_s``: the first process on a machine, every cache empty (the shared physics,
      reference and env code compile too; they are cached for every later controller);
    * ``compile_s``: per controller, a fresh process with an empty kernel folder and the shared
      code cached (what a user waits for when a controller first runs);
    * ``compile_warm_s``: the same process again, everything cached (loading only).
    """
    import sys
    import tempfile

    from exo_gym._jit import cpu_target
    from exo_gym.control.registry import controller_names

    names = list(controllers or controller_names())
    out: dict = {"cpu_target": cpu_target(), "compile_s": {}, "compile_warm_s": {}}
    with tempfile.TemporaryDirectory(prefix="exo-gym-bench-compile-") as tmp:
        shared = f"{tmp}/numba"
        print(f"bench: compiling {names[0]} with every cache empty ...", file=sys.stderr, flush=True)
        out["compile_shared_s"] = _probe(names[0], f"{tmp}/k-first", shared)["compile_s"]
        for i, c in enumerate(names):
            print(f"bench: compiling {c} with an empty kernel folder ({i + 1}/{len(names)}) ...",
                  file=sys.stderr, flush=True)
            out["compile_s"][c] = _probe(c, f"{tmp}/k-{c}", shared)["compile_s"]
            out["compile_warm_s"][c] = _probe(c, f"{tmp}/k-{c}", shared)["compile_s"]
    return out
