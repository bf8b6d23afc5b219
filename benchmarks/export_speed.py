"""Cost of the exports on this machine: the C controller's step and the ONNX policy's call.

:func:`bench_export` is the ``export`` section of ``exo-gym bench`` (a source checkout's
``benchmarks/``: the exports themselves are :mod:`exo_gym.export`).  Figures are
medians over ``repeats`` timed runs after a warm-up, set against the 2 ms control
period and the 20 ms decision interval of the schedule env.
"""

from __future__ import annotations

import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["bench_export"]

#: Flags of the timed C builds (the strict build of the tests, optimised).
BENCH_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2")


def _median_time(fn, repeats: int) -> float:
    fn()   # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _c_steps(repeats: int, controllers, folder: Path) -> dict:
    from exo_gym.export.c import CController, build_library, export_c
    from exo_gym.sim.config import SimConfig

    out = {}
    inner = 20
    for ctrl in controllers:
        cfg = SimConfig(controller=ctrl, scenario="realistic")
        r = cfg.run(None, seed=0, record=True)       # measurements of a realistic episode
        n = r.q_meas.shape[0]
        out[ctrl] = {}
        for f32 in (False, True):
            d = folder / f"{ctrl}_{'f32' if f32 else 'f64'}"
            export_c(cfg, None, float32=f32).write(d)
            c = CController(build_library(d, BENCH_FLAGS), float32=f32)
            q, dq = r.q_meas.astype(c.dtype), r.dq_meas.astype(c.dtype)

            def replay(c=c, q=q, dq=dq, ts=cfg.dt):
                c.init()
                for _ in range(inner):
                    c.replay(q, dq, ts)

            ns = _median_time(replay, repeats) / (inner * n) * 1e9
            out[ctrl]["float32" if f32 else "float64"] = round(ns, 1)
    return out


def _onnx_call(repeats: int) -> dict:
    """One observation through a schedule policy graph of the default shape (64-64 tanh MLP)."""
    import gymnasium as gym
    import onnxruntime as ort

    from exo_gym.export.onnx_policy import _Policy, build_graph

    env = gym.make("exo_gym:ExoLeg-v0", disable_env_checker=True, mode="schedule", controller="smc_irc",
                   params="lam,K,phi,wn,zeta")
    space, n_obs, dim = env.unwrapped.space, env.observation_space.shape[0], env.action_space.shape[0]
    rng = np.random.default_rng(0)

    def layer(n_in, n_out):
        return (rng.normal(0, n_in ** -0.5, (n_out, n_in)).astype(np.float32), np.zeros(n_out, np.float32))

    policy = _Policy([layer(n_obs, 64), layer(64, 64)], layer(64, dim), "Tanh")
    norm = (np.zeros(n_obs), np.ones(n_obs), 10.0)
    model = build_graph(policy, norm, space.table, space.base_array, n_obs, {})
    env.close()
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(model.SerializeToString(), opts, providers=["CPUExecutionProvider"])
    obs = {"observation": rng.uniform(-1, 1, (1, n_obs)).astype(np.float32)}
    calls = 500

    def run():
        for _ in range(calls):
            sess.run(None, obs)

    return {"onnx_policy_us": round(_median_time(run, repeats) / calls * 1e6, 2),
            "onnx_policy_shape": f"obs ({n_obs},) -> 64 -> 64 -> action ({dim},) -> gains",
            "onnxruntime": ort.__version__}


def bench_export(repeats: int = 7, controllers=None) -> dict:
    """C step cost (ns, float64 and float32, per controller) and the ONNX policy call (µs).

    Sections that cannot run here (no C compiler, no onnxruntime) say so instead of a figure.
    """
    from exo_gym.control.registry import controller_names, get_controller
    from exo_gym.export.c import find_compiler

    res: dict = {"control_period_us": 2000.0, "decision_interval_us": 20000.0}
    cc = find_compiler()
    if cc is None:
        res["c_step_ns"] = "skipped: no C compiler"
    else:
        ctrls = controllers or [c for c in controller_names() if get_controller(c).c_code is not None]
        with tempfile.TemporaryDirectory(prefix="exo-gym-bench-") as tmp:
            res["c_step_ns"] = _c_steps(repeats, ctrls, Path(tmp))
        version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.splitlines()
        res["c_compiler"] = version[0] if version else cc
        res["c_flags"] = " ".join(BENCH_FLAGS)
        res["c_step_what"] = "exo_ctrl_step on a realistic episode's measurements, median per step"
    try:
        res.update(_onnx_call(repeats))
    except ImportError as exc:
        res["onnx_policy_us"] = f"skipped: {exc}"
    return res
