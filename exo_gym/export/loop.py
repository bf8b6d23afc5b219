"""The simulator's closed loop around an external controller (a compiled C export, say).

The plant, sensor, delay, actuator limit, failure checks and metrics are the
kernel's own (:mod:`exo_gym.sim.kernel`): the loop runs the kernel of a
pass-through "controller" whose command is whatever row 0 of its gain array
holds.  Each control step ``k`` is two kernel calls of one step: the first, on a
copy of the state, records what the controller measures at ``k`` (the sensor
model needs the plant state at ``k``, which only the kernel has); the external
controller turns that into a torque; the second call applies it.

The pass-through kernel is compiled once (and cached) like any controller's; it
is not registered, so it never appears among the controllers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

from exo_gym import fields as fl
from exo_gym._jit import FASTMATH
from exo_gym.control.gains import Gains
from exo_gym.control.registry import ControllerSpec
from exo_gym.sim.compiled import kernel_for
from exo_gym.sim.metrics import from_states

__all__ = ["closed_loop", "EXTERNAL"]


@dataclass(frozen=True)
class _HeldTorque(Gains):
    """The command of the external controller (not a gain: the kernel's gain array carries it)."""

    tau: float | tuple = 1.0
    controller = "external"


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def held_law(gains, nom, qm, dqm, ref, cs, pre, ts, tau, s, e, de):
    """tau = row 0 of the gain array; e, de as the controller saw them; s reported as 0."""
    for j in range(3):
        tau[j] = gains[0, j]
        e[j] = ref[0, j] - qm[j]
        de[j] = ref[1, j] - dqm[j]
        s[j] = 0.0


#: The pass-through controller of :func:`closed_loop` (not in the registry).
EXTERNAL = ControllerSpec(name="external", label="external controller", colour="k", gains=_HeldTorque,
                          bounds={"tau": (1e-9, 1e9)}, law=held_law,
                          description="torque commanded from outside the kernel")


def closed_loop(cfg, step: Callable[[float, np.ndarray, np.ndarray], np.ndarray], seed=None) -> dict:
    """One episode of ``cfg`` (a :class:`~exo_gym.sim.config.SimConfig`) with ``step`` as the controller.

    Parameters
    ----------
    cfg : SimConfig
        Scenario, reference, plant, duration and Ts; its controller is not used.
    step : callable
        ``step(t, q_meas, dq_meas) -> tau`` (3,), called at ``t = k * dt`` for every
        control step ``k`` with what the kernel's controller would have measured.
    seed : int, optional
        The scenario's seed.

    Returns
    -------
    dict
        ``metrics`` (:class:`~exo_gym.sim.metrics.Metrics`; ``s_p2p`` is 0: the loop
        does not see the external controller's sliding variable) and the signals
        ``t, q, dq, q_d, tau, q_meas, dq_meas`` (steps, 3), ``tau`` after the actuator limit.
    """
    kernel = kernel_for(EXTERNAL)
    st, pv, exo, noise, _ = cfg.episode_inputs(seed)
    n, dt, ref = cfg.n_steps, cfg.dt, cfg.ref_args()
    rec = np.zeros((len(fl.REC_FIELDS), n, 3))
    command = np.zeros((fl.NGAIN, 3))
    peek = st.copy()
    for k in range(n):
        peek[:] = st
        kernel.run_segment(peek, k + 1, cfg.cfg, command, pv, cfg.nom_vec, exo, noise, ref, rec)
        # a failure before the measurement (error bound) repeats in the real step below
        command[0] = step(k * dt, rec[5, k].copy(), rec[6, k].copy())
        kernel.run_segment(st, k + 1, cfg.cfg, command, pv, cfg.nom_vec, exo, noise, ref, rec)
        if st[fl.S_FAIL] != 0.0:
            break
    metrics = from_states(st, dt)
    steps = int(st[fl.S_K])
    out = {"metrics": metrics, "t": np.arange(steps) * dt}
    for i, name in enumerate(fl.REC_FIELDS):
        if name != "s":
            out[name] = rec[i, :steps].copy()
    return out
