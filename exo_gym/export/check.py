"""Check a C export against the simulator on this machine (``exo-gym export ... --check``).

The export is compiled twice with the system compiler (the strict and the
``-O2 -ffast-math`` flag sets, warnings as errors), then, on a 10 s episode of each
scenario with the export's settings:

* **replay** - the compiled controller is fed the measurements the kernel's controller
  saw (``q_meas``, ``dq_meas``) and its command, clipped to the scenario's torque
  limit as the kernel clips it, is compared with the kernel's: the largest per-joint
  difference relative to that joint's peak torque;
* **closed loop** - the simulator's plant, sensor and actuator around the compiled
  controller (:func:`exo_gym.export.loop.closed_loop`): the same torque figure and the
  change of RMSE (deg), chattering index and control energy (relative) against the
  kernel's own episode.

The episodes start ``offset_deg`` off the reference (0.5 deg by default).  Started exactly
on it, s(0) is exactly 0 and sign(s(0)) hinges on the last bit of dq_d(0): the simulator
and the C compute it alike only where the C is built without contraction into fused
multiply-adds, as here (see docs, "Deploying"); off the reference either build agrees.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from exo_gym import fields as fl
from exo_gym.export.c import FAST_FLAGS, STRICT_FLAGS, CController, build_library
from exo_gym.export.loop import closed_loop

__all__ = ["check_export", "peak_relative"]


def peak_relative(tau: np.ndarray, ref: np.ndarray) -> float:
    """Largest per-joint ``max_k |tau - ref|`` relative to that joint's ``max_k |ref|``."""
    return float(np.max(np.max(np.abs(tau - ref), axis=0) / np.max(np.abs(ref), axis=0)))


def check_export(cfg, gains, folder, float32: bool = False, scenarios=("nominal", "realistic"),
                 seed: int = 3, offset_deg: float = 0.5, duration: float = 10.0) -> dict:
    """Figures of the export in ``folder`` (written from ``cfg`` and ``gains``) against the kernel.

    Returns
    -------
    dict
        ``compiled`` (the flag sets that built warning-free) and per scenario
        ``replay_tau_rel``, ``loop_tau_rel``, ``rmse_deg`` (kernel), ``d_rmse_deg``
        (C minus kernel), ``ci_rel``, ``en_rel`` (C / kernel - 1, largest over joints),
        ``saturated_share`` (of the kernel's commands at the limit) and ``failed``.
    """
    folder = Path(folder).resolve()
    lib = build_library(folder, STRICT_FLAGS + ("-O2",), name="libexo_check.so")
    build_library(folder, FAST_FLAGS, name="libexo_check_fast.so")
    out: dict = {"compiled": [" ".join(STRICT_FLAGS), " ".join(FAST_FLAGS)]}
    c = CController(lib, float32=float32)
    for scenario in scenarios:
        sc = dataclasses.replace(cfg, scenario=scenario, initial_offset_deg=offset_deg, duration=duration)
        res = sc.run(gains, seed=seed, record=True)
        if res.tau.shape[0] == 0:
            reason = res.metrics.fail_reason
            reason = ", ".join(sorted(set(reason))) if isinstance(reason, list) else reason
            raise ValueError(f"--check: the simulator's {scenario} episode with these gains fails at its "
                             f"first step ({reason}): nothing to compare the export with")
        lim = sc.cfg[fl.cfg_slice("tau_max")]
        c.init()
        replay = np.clip(c.replay(res.q_meas, res.dq_meas, sc.dt).astype(float), -lim, lim)
        c.init()
        loop = closed_loop(sc, c.step, seed=seed)
        m, m0 = loop["metrics"], res.metrics
        n = min(loop["tau"].shape[0], res.tau.shape[0])
        out[scenario] = {
            "replay_tau_rel": peak_relative(replay, res.tau),
            "loop_tau_rel": peak_relative(loop["tau"][:n], res.tau[:n]),
            "rmse_deg": m0.rmse_deg.tolist(),
            "d_rmse_deg": (m.rmse_deg - m0.rmse_deg).tolist(),
            "ci_rel": float(np.max(np.abs(m.chattering_index / m0.chattering_index - 1))),
            "en_rel": float(np.max(np.abs(m.control_energy / m0.control_energy - 1))),
            "saturated_share": float(np.mean(np.abs(res.tau) >= lim)),
            "failed": bool(m.failed), "kernel_failed": bool(m0.failed)}
    return out
