"""Compiled per-decision-step helpers of :mod:`exo_gym.envs` (gain map, observation, cost).

A decision step of the schedule mode runs only 10 control steps in the kernel
(about 20 us), so the few numpy calls the env would need around it (the gain
map alone costs tens of us through :meth:`GainSpace.to_array`) would
dominate.  These functions do that glue in one compiled call each.  They work
on a batch (leading axis ``B``) and treat each row with the same scalar code,
so the single env (``B = 1``) and the vector env give bit-identical results.

* :func:`before_segment` evaluates the gain map (the compiled
  :func:`exo_gym.control.gainspace.map_row` that ``GainSpace.to_array`` also uses)
  and snapshots the accumulators.
* :func:`after_segment` turns the kernel state after a segment into the schedule
  observation, the interval cost (linear coefficients read off
  :meth:`exo_gym.sim.objective.Objective.interval_cost`, see
  :func:`interval_cost_coefficients`) and the running per-joint metrics
  (the definitions of :func:`exo_gym.sim.metrics.from_states`, checked by the tests).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from exo_gym.control.gainspace import map_row
from exo_gym.sim import fields as kn

#: Observations (other than angles and gain coordinates) are clipped to +-OBS_CLIP.
OBS_CLIP = 10.0
_RAD2DEG = 180.0 / math.pi

#: Kernel state indices, passed as an argument rather than read as globals: numba
#: freezes globals into its cached code and would not notice kernel.py changing them.
#: A_E2, A_CI, A_EN are contiguous (9 accumulators), as are S_E, S_DE, S_S (9 signals).
LAYOUT = np.array([kn.S_K, kn.S_FAIL, kn.A_E2, kn.A_CI, kn.A_EN, kn.A_N, kn.S_E], dtype=np.int64)
L_K, L_FAIL, L_E2, L_CI, L_EN, L_N, L_E = range(7)
if not (kn.A_CI == kn.A_E2 + 3 and kn.A_EN == kn.A_E2 + 6 and kn.S_DE == kn.S_E + 3
        and kn.S_S == kn.S_E + 6):
    raise ImportError("exo_gym.envs expects A_E2, A_CI, A_EN and S_E, S_DE, S_S to be contiguous")


#: Layout of the ``params`` vector of :func:`after_segment`.
P_INV_SCALE = 0      # 12: 1 / scale of e, de, s (9) and of the mean |dtau| per step (3)
P_COEF = 12          # 9: cost per unit increment of A_E2, A_CI, A_EN
P_CAP = 21           # largest cost per control step
P_OMEGA = 22         # reference fundamental (rad/s)
P_DT = 23            # control period (s)
NPARAM = 24
SNAP = 10            # snapshot: the 9 accumulators and S_K
MET = 11             # metrics row: RMSE (deg) 3, CI 3, EN 3, interval cost, status
RUNNING, FAILED, ENDED = 0, 1, 2   # status: still running, failed, reached the end of the episode


@njit(cache=True)
def before_segment(a, table, base, states, layout, gains, u, snap):
    """Map actions ``a`` (B, dim) to ``gains`` (B, NGAIN, 3) and clipped ``u`` (B, dim);
    copy each state's accumulators and step into ``snap`` (B, SNAP).

    Returns False if an action is not finite (nothing else is checked).
    """
    ok = True
    acc = layout[L_E2]
    for b in range(a.shape[0]):
        for i in range(9):
            snap[b, i] = states[b, acc + i]
        snap[b, 9] = states[b, layout[L_K]]
        for k in range(a.shape[1]):
            x = float(a[b, k])
            if not math.isfinite(x):
                ok = False
                x = 0.0
            x = min(max(x, -1.0), 1.0)
            u[b, k] = x
        map_row(u[b], table, base, gains[b])
    return ok


@njit(cache=True)
def after_segment(states, layout, snap, u, params, n_steps, obs, met):
    """Schedule observation, running metrics and interval cost after a segment.

    ``states`` (B, NSTATE) after the segment, ``snap`` (B, SNAP) from
    :func:`before_segment`, ``u`` (B, dim) the coordinates in force.  Writes
    ``obs`` (B, 14 + dim) float32 and ``met`` (B, MET): RMSE (deg), CI and EN of
    the episode so far, the interval's cost (capped at ``P_CAP`` per step) and
    the status (RUNNING, FAILED, ENDED).  Returns the status of the last row.
    """
    dim = u.shape[1]
    sk = layout[L_K]
    acc = layout[L_E2]
    ci = layout[L_CI]
    status = RUNNING
    for b in range(states.shape[0]):
        st = states[b]
        status = FAILED if st[layout[L_FAIL]] != 0.0 else (ENDED if st[sk] >= n_steps else RUNNING)
        met[b, 10] = status
        steps = st[sk] - snap[b, 9]
        c = 0.0
        for i in range(9):
            c += params[P_COEF + i] * (st[acc + i] - snap[b, i])
        met[b, 9] = min(c, params[P_CAP] * steps)
        for i in range(9):
            v = st[layout[L_E] + i] * params[P_INV_SCALE + i]
            if not math.isfinite(v):
                v = 0.0
            obs[b, i] = min(max(v, -OBS_CLIP), OBS_CLIP)
        ph = params[P_OMEGA] * st[sk] * params[P_DT]
        obs[b, 9] = math.sin(ph)
        obs[b, 10] = math.cos(ph)
        for k in range(dim):
            obs[b, 11 + k] = u[b, k]
        n = max(steps, 1.0)
        for j in range(3):
            v = (st[ci + j] - snap[b, 3 + j]) / n * params[P_INV_SCALE + 9 + j]
            if not math.isfinite(v):
                v = OBS_CLIP
            obs[b, 11 + dim + j] = min(max(v, 0.0), OBS_CLIP)
        na = max(st[layout[L_N]], 1.0)
        for j in range(3):
            met[b, j] = math.sqrt(st[acc + j] / na) * _RAD2DEG
            met[b, 3 + j] = st[ci + j]
            met[b, 6 + j] = st[layout[L_EN] + j]
    return status


def interval_cost_coefficients(objective, steps: int) -> np.ndarray:
    """Cost per unit increment of A_E2, A_CI, A_EN, read off ``objective.interval_cost``.

    ``interval_cost(mse, sum_dtau, sum_abs_tau_dt, steps)`` with
    ``mse = dA_E2 / steps`` is linear in the nine increments; a random
    increment checks that before the coefficients are trusted.
    """
    coef = np.empty(9)
    for i in range(9):
        d = np.zeros(9)
        d[i] = 1.0
        coef[i] = objective.interval_cost(d[0:3] / steps, d[3:6], d[6:9], steps)
    d = np.random.default_rng(0).uniform(0.0, 1.0, 9)
    ref = objective.interval_cost(d[0:3] / steps, d[3:6], d[6:9], steps)
    if not math.isclose(float(coef @ d), float(ref), rel_tol=1e-9):
        raise RuntimeError("Objective.interval_cost is not linear in the accumulator increments; "
                           "the schedule mode's compiled cost no longer matches it")
    return coef
