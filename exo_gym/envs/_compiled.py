"""Compiled per-decision-step helpers of :class:`exo_gym.envs.core.ExoLegCore`.

A decision step of the schedule mode runs only 10 control steps in the kernel
(about 20 us), so the few numpy calls the env would need around it (the gain
map alone costs tens of us through :meth:`GainSpace.to_array`) would
dominate.  These functions do that glue in one compiled call each.  They work
on a batch (leading axis ``B``) and treat each row with the same scalar code,
so a batch of one (the single env) and a batch of N (the vector env) give
bit-identical results.

* :func:`before_segment` evaluates the gain map (the compiled
  :func:`exo_gym.control.gainspace.map_row` that ``GainSpace.to_array`` also uses)
  and snapshots the accumulators.
* :func:`after_segment` turns the kernel state after a segment into the schedule
  observation, the interval's reward (:func:`exo_gym.sim.objective.interval_reward` of the
  accumulator increments, with the weights of
  :meth:`exo_gym.sim.objective.Objective.accumulator_weights`) and the running per-joint
  metrics (:func:`exo_gym.sim.metrics.metric_row`, which :func:`~exo_gym.sim.metrics.from_states`
  calls too).
* :func:`before_row0` and :func:`after_row0` are the same per-row code for the single env,
  with its constants in one vector (:func:`row0_consts`) and its metrics and gains in one
  fresh block, so a step passes 9 arguments to numba instead of 15.
* :func:`batch_stops` finds the stop of every row of a batch (one stop when the
  running rows are in step, else one per row) without the half-dozen numpy calls
  that cost more than a decision interval's share of the kernel.
* :func:`episode_end` computes J, the failure flag, code and time of the episodes
  that ended with the row helpers that :func:`exo_gym.sim.metrics.from_states` and
  :meth:`exo_gym.sim.objective.Objective.value_of` themselves call
  (:func:`~exo_gym.sim.metrics.metric_row`, :func:`~exo_gym.sim.objective.objective_row`),
  instead of building a whole :class:`~exo_gym.sim.metrics.Metrics` batch (about 55 us) at
  every episode end.
* :func:`step_outcome` turns the metrics rows into the vector env's rewards,
  terminated, truncated and failed arrays and applies its time limit.

Every index these functions use (kernel state fields and observation offsets, in the
``index`` vector of :func:`step_index`) comes in as an argument: numba freezes globals
into its cached code and would not notice the field table or the observation layout
changing.  Constants travel in as few arguments as possible (an int64 ``index`` and a
float64 ``params`` vector) because numba's dispatcher costs about 0.1 us per argument,
a noticeable share of a 20 us decision step.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from exo_gym import fields as fl
from exo_gym.control.gainspace import map_row
from exo_gym.sim.metrics import metric_fields, metric_row
from exo_gym.sim.objective import J_PENALTY, J_SCALE, J_WEIGHT, NJPARAM, interval_reward, objective_row

__all__ = ["before_segment", "after_segment", "before_row0", "after_row0", "row0_consts", "B_GAINS",
           "batch_stops", "episode_end", "step_outcome", "step_index",
           "end_index", "SNAP", "MET", "NPARAM", "NJPARAM", "RUNNING", "FAILED", "ENDED", "M_RMSE", "M_CI",
           "M_EN", "M_REWARD", "M_STATUS", "OBS_OFFSETS", "J_SCALE", "J_WEIGHT", "J_PENALTY", "info_block"]

#: Layout of the ``index`` vector: first the kernel state fields the helpers read (step,
#: failure code, the accumulators of e^2, |dtau| and |tau| dt (3 each), the step count,
#: the signals e, de, s (3 each)), then where in the schedule observation e, de, s
#: (3 each), sin and cos of the phase, the gain coordinates (dim) and the mean |dtau| per
#: step (3) start.
_L_K, _L_FAIL, _L_E2, _L_CI, _L_EN, _L_N, _L_E, _L_DE, _L_S = range(9)
_KERNEL_FIELDS = (fl.S_K, fl.S_FAIL, fl.A_E2, fl.A_CI, fl.A_EN, fl.A_N, fl.S_E, fl.S_DE, fl.S_S)
O_E, O_DE, O_S, O_SIN, O_COS, O_GAINS, O_DTAU = range(9, 16)
if _KERNEL_FIELDS[_L_E2:_L_N + 1] != tuple(metric_fields()):
    raise ImportError("exo_gym.envs._compiled: the index's accumulator fields are not metric_fields()")
#: The observation offsets :func:`step_index` takes, in order.
OBS_OFFSETS = ("e", "de", "s", "phase_sin", "phase_cos", "gains", "dtau")

#: Layout of the ``params`` vector of :func:`after_segment`.
P_INV_SCALE = 0      # 12: 1 / scale of e, de, s (9) and of the mean |dtau| per step (3)
P_COEF = 12          # 9: cost per unit increment of A_E2, A_CI, A_EN
P_CAP = 21           # largest cost per control step
P_OMEGA = 22         # reference fundamental (rad/s)
P_DT = 23            # control period (s)
P_PENALTY = 24       # the reward of a failed interval is -P_PENALTY
P_CLIP = 25          # the signals are clipped to +-P_CLIP, the mean |dtau| to [0, P_CLIP]
P_NSTEPS = 26        # control steps per episode
NPARAM = 27

SNAP = 10            # snapshot: the 9 accumulators and S_K
#: Columns of a metrics row: RMSE (deg) 3, CI 3, EN 3 of the episode so far, the step's
#: reward and its status.
M_RMSE, M_CI, M_EN, M_REWARD, M_STATUS = 0, 3, 6, 9, 10
MET = 11
RUNNING, FAILED, ENDED = 0, 1, 2   # status: still running, failed, reached the end of the episode


def step_index(obs_offsets) -> np.ndarray:
    """The ``index`` vector of the helpers: the kernel fields, then ``obs_offsets``.

    Parameters
    ----------
    obs_offsets : sequence of int
        Where the fields :data:`OBS_OFFSETS` start in the schedule observation
        (zeros for the episodic mode, which has no schedule observation).

    Returns
    -------
    numpy.ndarray of int64
    """
    if len(obs_offsets) != len(OBS_OFFSETS):
        raise ValueError(f"obs_offsets: expected {len(OBS_OFFSETS)} offsets ({', '.join(OBS_OFFSETS)})")
    return np.array([*_KERNEL_FIELDS, *obs_offsets], dtype=np.int64)


@njit(cache=True, fastmath=False)
def _before_row(a, table, base, st, index, gains, u, snap):
    """One row of :func:`before_segment` (``a`` (dim,), ``st`` (NSTATE,), ``gains`` (NGAIN, 3),
    ``u`` (dim,), ``snap`` (SNAP,)); ``index`` int64 or float64 (the row0 constants).
    Both entry points run this code, so the single env and a vector env row agree to the bit."""
    ok = True
    for f in range(3):
        acc = int(index[_L_E2 + f])
        for j in range(3):
            snap[3 * f + j] = st[acc + j]
    snap[9] = st[int(index[_L_K])]
    for k in range(a.shape[0]):
        x = float(a[k])
        if not math.isfinite(x):
            ok = False
            x = 0.0
        x = min(max(x, -1.0), 1.0)
        u[k] = x
    map_row(u, table, base, gains)
    return ok


@njit(cache=True, fastmath=False)
def before_segment(a, table, base, states, index, gains, u, snap):
    """Map actions ``a`` (B, dim) to ``gains`` (B, NGAIN, 3) and clipped ``u`` (B, dim);
    copy each state's accumulators and step (fields of ``index``, see :func:`step_index`)
    into ``snap`` (B, SNAP).

    Returns False if an action is not finite (nothing else is checked).
    """
    ok = True
    for b in range(a.shape[0]):
        if not _before_row(a[b], table, base, states[b], index, gains[b], u[b], snap[b]):
            ok = False
    return ok


@njit(cache=True, fastmath=False)
def _after_row(st, index, snap, u, params, obs, met):
    """One row of :func:`after_segment`: writes ``obs`` (n_obs,) and the RMSE, CI and EN
    columns of ``met`` (at least 9 entries); returns (reward, status).  ``index`` int64 or
    float64 (the row0 constants)."""
    dim = u.shape[0]
    sk = int(index[_L_K])
    o_dtau = int(index[O_DTAU])
    clip = params[P_CLIP]
    n_steps = params[P_NSTEPS]
    failed = st[int(index[_L_FAIL])] != 0.0
    status = FAILED if failed else (ENDED if st[sk] >= n_steps else RUNNING)
    steps = st[sk] - snap[9]
    for f in range(3):          # the snapshot becomes the interval's accumulator increments
        acc = int(index[_L_E2 + f])
        for j in range(3):
            snap[3 * f + j] = st[acc + j] - snap[3 * f + j]
    reward = interval_reward(snap, params[P_COEF:P_COEF + 9], params[P_CAP], steps, params[P_PENALTY],
                             failed)
    for f in range(3):
        src = int(index[_L_E + f])
        dst = int(index[O_E + f])
        for j in range(3):
            v = st[src + j] * params[P_INV_SCALE + 3 * f + j]
            if not math.isfinite(v):
                v = 0.0
            obs[dst + j] = min(max(v, -clip), clip)
    ph = params[P_OMEGA] * st[sk] * params[P_DT]
    obs[int(index[O_SIN])] = math.sin(ph)
    obs[int(index[O_COS])] = math.cos(ph)
    o_gains = int(index[O_GAINS])
    for k in range(dim):
        obs[o_gains + k] = u[k]
    n = max(steps, 1.0)
    for j in range(3):
        v = snap[3 + j] / n * params[P_INV_SCALE + 9 + j]
        if not math.isfinite(v):
            v = clip
        obs[o_dtau + j] = min(max(v, 0.0), clip)
    metric_row(st, index[_L_E2:_L_N + 1], met)     # A_E2, A_CI, A_EN, A_N: metric_fields' order
    return reward, status


@njit(cache=True, fastmath=False)
def after_segment(states, index, snap, u, params, obs, met):
    """Schedule observation, running metrics and reward after a segment.

    ``states`` (B, NSTATE) after the segment, ``index`` from :func:`step_index`,
    ``snap`` (B, SNAP) from :func:`before_segment`, ``u`` (B, dim) the
    coordinates in force, ``params`` (NPARAM,) the constants (layout ``P_*``).
    Writes ``obs`` (B, n_obs) float32 at the offsets of ``index`` and ``met``
    (B, MET): RMSE (deg), CI and EN of the episode so far, the reward (minus the
    interval's cost, capped at ``P_CAP`` per step, or minus ``P_PENALTY`` if the
    row failed) and the status (RUNNING, FAILED, ENDED).  Returns how many rows are
    no longer running.
    """
    done = 0
    for b in range(states.shape[0]):
        reward, status = _after_row(states[b], index, snap[b], u[b], params, obs[b], met[b])
        met[b, M_REWARD] = reward
        met[b, M_STATUS] = status
        if status != RUNNING:
            done += 1
    return done


#: Layout of the ``consts`` vector of the single env's :func:`before_row0` and
#: :func:`after_row0` (:func:`row0_consts`): dim, NGAIN, the segment's stride, then the
#: ``index`` vector (as floats), the ``params`` vector, the base gains (NGAIN x 3) and the
#: gain map table (6 x dim).  One argument instead of five: numba's dispatcher costs about
#: 0.1 us per argument, a tenth of the goal for the whole step's Python overhead.
_C_DIM, _C_NGAIN, _C_STRIDE, _C_INDEX = 0, 1, 2, 3
_NINDEX = len(_KERNEL_FIELDS) + len(OBS_OFFSETS)
_C_PARAMS = _C_INDEX + _NINDEX
_C_BASE = _C_PARAMS + NPARAM
#: Rows of the single env's block (:func:`before_row0`): RMSE, CI, EN, then the NGAIN gain rows.
B_GAINS = 3


def row0_consts(dim: int, stride: int, index: np.ndarray, params: np.ndarray, base: np.ndarray,
                table: np.ndarray) -> np.ndarray:
    """The ``consts`` vector of :func:`before_row0` and :func:`after_row0` (float64).

    Parameters
    ----------
    dim : int
        Action coordinates.
    stride : int
        Control steps per segment (one decision interval).
    index, params : numpy.ndarray
        Those of :func:`before_segment` and :func:`after_segment` (:func:`step_index`, ``P_*``).
    base, table : numpy.ndarray
        The gain map's (NGAIN, 3) base gains and (6, dim) table
        (:func:`exo_gym.control.gainspace.map_row`).
    """
    if index.shape != (_NINDEX,) or params.shape != (NPARAM,) or table.shape != (6, dim) \
            or base.ndim != 2 or base.shape[1] != 3:
        raise ValueError("row0_consts: unexpected shapes of index, params, base or table")
    head = np.array([dim, base.shape[0], stride], dtype=np.float64)
    # every entry is a small integer or the float itself: float64 holds them exactly
    return np.concatenate([head, index.astype(np.float64), params, base.ravel(), table.ravel()])


@njit(cache=True, fastmath=False)
def _row0_parts(c):
    dim = int(c[_C_DIM])
    ng = int(c[_C_NGAIN])
    index = c[_C_INDEX:_C_INDEX + _NINDEX]
    params = c[_C_PARAMS:_C_PARAMS + NPARAM]
    base = c[_C_BASE:_C_BASE + 3 * ng].reshape((ng, 3))
    at = _C_BASE + 3 * ng
    table = c[at:at + 6 * dim].reshape((6, dim))
    return dim, ng, index, params, base, table


@njit(cache=True, fastmath=False)
def before_row0(a, st, consts, blk, work):
    """The single env's :func:`before_segment`: action ``a`` (dim,), state row ``st`` (NSTATE,),
    ``consts`` from :func:`row0_consts`, ``blk`` (B_GAINS + NGAIN, 3) whose gain rows receive
    the gains, ``work`` (dim + SNAP,) receives the clipped coordinates and the snapshot.

    Returns the stop step of the segment, ``min(k + stride, n_steps)``, or -1 if the action
    is not finite.
    """
    dim, ng, index, params, base, table = _row0_parts(consts)
    if not _before_row(a, table, base, st, index, blk[B_GAINS:B_GAINS + ng], work[:dim],
                       work[dim:dim + SNAP]):
        return -1
    return min(int(st[int(index[_L_K])]) + int(consts[_C_STRIDE]), int(params[P_NSTEPS]))


@njit(cache=True, fastmath=False)
def after_row0(st, consts, work, obs, blk):
    """The single env's :func:`after_segment`: writes ``obs`` (n_obs,) float32 and RMSE, CI, EN
    into rows 0, 1, 2 of ``blk``; returns (reward, status)."""
    dim = int(consts[_C_DIM])
    index = consts[_C_INDEX:_C_INDEX + _NINDEX]
    params = consts[_C_PARAMS:_C_PARAMS + NPARAM]
    return _after_row(st, index, work[dim:dim + SNAP], work[:dim], params, obs, blk.reshape(blk.size))


@njit(cache=True, fastmath=False)
def batch_stops(states, sk, ended, stride, nmax, stops):
    """The stop of every row of a batch for one segment of ``stride`` control steps.

    ``states`` (B, NSTATE), ``sk`` the step field's index, ``ended`` (B,) bool: rows
    that do not run.  Returns the one stop of the batch, ``min(k + stride, nmax)``, when
    every running row is at the same step ``k`` (rows that ended stay put by themselves,
    failed or at the last step, so one ``run_batch`` call serves the batch); -1 when no
    row runs; -2 when the running rows are out of step, with ``stops`` (B,) int64 filled
    for ``run_batch_rows`` (an ended row's stop is its own step: it does not move).
    """
    n = states.shape[0]
    k0 = -1.0
    in_step = True
    for b in range(n):
        if not ended[b]:
            k = states[b, sk]
            if k0 < 0.0:
                k0 = k
            elif k != k0:
                in_step = False
    if k0 < 0.0:
        return -1
    if in_step:
        return min(int(k0) + stride, nmax)
    for b in range(n):
        k = int(states[b, sk])
        stops[b] = k if ended[b] else min(k + stride, nmax)
    return -2


#: Layout of the ``fields`` vector of :func:`episode_end` (kernel state fields): first the
#: four of :func:`exo_gym.sim.metrics.metric_fields`, then S_FAIL, S_FAIL_T.
_E_FAIL, _E_FAIL_T = 4, 5


def end_index() -> np.ndarray:
    """The ``fields`` vector of :func:`episode_end`: A_E2, A_CI, A_EN, A_N, S_FAIL, S_FAIL_T."""
    return np.array([*metric_fields(), fl.S_FAIL, fl.S_FAIL_T], dtype=np.int64)


@njit(cache=True, fastmath=False)
def episode_end(states, rows, fields, jparams, met, j, code, fail_time):
    """J and the failure of the episodes of ``rows`` from their kernel states.

    Writes, for each ``i``, row ``rows[i]``'s RMSE (deg), CI and EN into ``met[rows[i]]``
    (columns M_RMSE, M_CI, M_EN: :func:`exo_gym.sim.metrics.metric_row`), its J into ``j[i]``
    (:func:`exo_gym.sim.objective.objective_row` of that row, ``jparams`` from
    :meth:`~exo_gym.sim.objective.Objective.jparams`), its failure code (0: none) into
    ``code[i]`` and its failure time (s; NaN if it did not fail) into ``fail_time[i]``.
    ``from_states`` and ``Objective.value_of`` call the same two helpers: the bits agree.
    """
    for i in range(rows.shape[0]):
        st = states[rows[i]]
        row = met[rows[i]]
        metric_row(st, fields, row)
        c = int(st[fields[_E_FAIL]])
        code[i] = c
        fail_time[i] = st[fields[_E_FAIL_T]] if c != 0 else np.nan
        j[i] = objective_row(row, c != 0, jparams)
    return 0


@njit(cache=True, fastmath=False)
def step_outcome(met, done, elapsed, max_steps, episodic, ended, rewards, terminated, truncated, failed):
    """The vector env's step results from the metrics rows ``met`` (B, MET).

    Rows of ``done`` (B,) bool were reset instead of stepped: reward 0, not terminated,
    not truncated, not failed.  Every other row gets its reward and failure, is
    terminated (episodic: always; schedule: if it failed) or truncated (schedule: at the
    episode's end), counts a step in ``elapsed`` (B,) int64, and with ``max_steps > 0`` is
    truncated and marked in ``ended`` once it reaches ``max_steps`` steps (as TimeLimit
    truncates).  Returns how many rows terminated or truncated.
    """
    fin = 0
    for b in range(met.shape[0]):
        if done[b]:
            rewards[b] = 0.0
            terminated[b] = False
            truncated[b] = False
            failed[b] = False
            continue
        status = met[b, M_STATUS]
        f = status == FAILED
        failed[b] = f
        rewards[b] = met[b, M_REWARD]
        term = True if episodic else f
        trunc = False if episodic else status == ENDED
        elapsed[b] += 1
        if max_steps > 0 and elapsed[b] >= max_steps:
            trunc = True
            ended[b] = True
        terminated[b] = term
        truncated[b] = trunc
        if term or trunc:
            fin += 1
    return fin


@njit(cache=True, fastmath=False)
def info_block(met, g, gain_rows, mask, out, masks):
    """The batched info arrays of a step: ``out`` (3 + G, B, 3) holds RMSE, CI, EN (from
    ``met`` (B, MET)) and the G gains of ``gain_rows`` (from ``g`` (B, NGAIN, 3)) of the
    rows of ``mask`` (B,) bool, 0 elsewhere (as ``SyncVectorEnv`` fills rows without the
    key); every row of ``masks`` (K, B) bool is set to ``mask``.  Each ``out[i]`` is a
    contiguous (B, 3) array, so the infos are views of one fresh block."""
    for b in range(met.shape[0]):
        on = mask[b]
        for f in range(3):
            for j in range(3):
                out[f, b, j] = met[b, 3 * f + j] if on else 0.0
        for k in range(gain_rows.shape[0]):
            for j in range(3):
                out[3 + k, b, j] = g[b, gain_rows[k], j] if on else 0.0
        for k in range(masks.shape[0]):
            masks[k, b] = on
    return 0
