"""``exo-gym bench``: speed of the kernel, the batch path, the env and the tuner.

Timings are medians of repeated runs after a warm-up; machines are noisy, so
targets are read as ratios and medians, never asserted in tests.
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np

from exo_gym.cli.options import print_json


def add_arguments(name: str, p) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--repeats", type=int, default=7, help="timed repeats per figure (default 7)")
    p.add_argument("--skip", default="", help="comma-separated sections to skip: python,env,tuning")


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

    from exo_gym.sim.config import SimConfig
    from exo_gym.sim.fields import NGAIN

    out: dict = {"ms_per_episode": {}, "kernel_ms_per_episode": {}}
    for ctrl in ("smc", "stsmc", "smc_irc"):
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


def run(name: str, args) -> int:
    if args.repeats < 1:
        raise ValueError("--repeats must be >= 1")
    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    unknown = skip - {"python", "env", "tuning"}
    if unknown:
        raise ValueError(f"--skip: unknown section(s) {sorted(unknown)} (python, env, tuning)")
    res = bench_kernel(args.repeats)
    if "python" not in skip:
        res.update(bench_python(res["kernel_ms_per_episode"]["smc_irc"]))
    if "env" not in skip:
        try:
            from exo_gym.envs.bench import bench_env
        except ImportError as exc:
            print(f"bench: env section skipped ({exc})", file=sys.stderr)
        else:
            res["env"] = bench_env()
    if "tuning" not in skip:
        try:
            from tuning import bench_tuning
        except ImportError as exc:
            print(f"bench: tuning section skipped ({exc})", file=sys.stderr)
        else:
            res["tuning"] = bench_tuning(quick=True)
    if args.json:
        print_json(res)
        return 0
    print("exo-gym bench (medians; 10 s episode, dt 2 ms, 4 RK4 substeps, Fourier, Table 3)")
    for c, v in res["ms_per_episode"].items():
        print(f"  {c:<8} {v:7.2f} ms/episode (kernel alone {res['kernel_ms_per_episode'][c]:.2f} ms)")
    print(f"  batch of 64: {res['single_episodes_per_s']:.0f} episodes/s on 1 thread, "
          f"{res['batch_episodes_per_s']:.0f} on {res['batch_threads']} ({res['batch_speedup']:.2f}x)")
    print(f"  realistic scenario: {res['realistic_ms_per_episode']:.2f} ms/episode "
          f"({res['realistic_cost_ratio']:.2f}x nominal)")
    if "speedup_vs_python" in res:
        print(f"  plain-Python reference: {res['python_ms_per_episode']:.0f} ms/episode "
              f"(kernel {res['speedup_vs_python']:.0f}x faster)")
    for section in ("env", "tuning"):
        if section in res:
            print(f"  {section}: " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                              for k, v in res[section].items()))
    return 0
