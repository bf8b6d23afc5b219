"""The compiled closed loop: reference, sensor, controller, actuator limit, plant,
failure checks and metric accumulation, once per control step.

Python only builds the inputs (:mod:`exo_gym.sim.config`) and reads the
accumulators (:mod:`exo_gym.sim.metrics`).  The same :func:`run_segment` serves a
whole episode, a batch (:func:`run_batch`: a short call row by row on the calling thread
(:func:`run_rows`), a long one on numba's threads (:func:`run_rows_parallel`)) and the
environment's decision intervals (:func:`run_batch_rows`: a segment of a few control
steps per row that resumes from the state vector), so there is one loop to trust, and
a controller compiles three functions.  The vectors' layouts come from :mod:`exo_gym.fields`.

This module is a template: :func:`exo_gym.sim.compiled.kernel_for` writes one copy
per registered controller with the controller block below rebound to that
controller's compiled functions, so that each controller's law is inlined into
its own kernel (no per-step dispatch) and a plug-in controller needs no edit here.

Arguments: ``state`` (NSTATE,), ``k_stop``, ``cfg`` (NCFG,), ``gains`` (NGAIN, 3),
``plant`` and ``nom`` (NPAR,) model vectors, ``exo`` and ``noise`` (N, 3) or (0, 3)
when the channel is off, ``ref`` the reference's array tuple
(:meth:`exo_gym.physics.reference.Reference.kernel_args`) and ``rec`` (5, N, 3)
recording q, dq, q_d, tau, s (:data:`exo_gym.fields.REC_FIELDS`), or (7, N, 3) adding
the measured q and dq the controller saw, or (5, 0, 3) for none.  Batch entry points add a
leading batch axis to everything but ``cfg`` and ``ref``.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, prange

from exo_gym._jit import FASTMATH
from exo_gym.fields import (
    A_CI,
    A_E2,
    A_EMAX,
    A_EN,
    A_HP2,
    A_N,
    A_NHF,
    A_ROM_PEAK,
    A_ROM_TIME,
    A_SMAX,
    A_SMIN,
    A_TM2,
    A_TMAX,
    A_TMEAN,
    BLOWUP,
    C_ACT_BW,
    C_BACKLASH,
    C_BT,
    C_DELAY,
    C_ERR_BOUND,
    C_FLEX,
    C_HF_START,
    C_JM,
    C_KT,
    C_LAST_START,
    C_METHOD,
    C_QUANT,
    C_ROM,
    C_ROM_MARGIN,
    C_SAT_STEPS,
    C_SENSOR,
    C_SOS,
    C_SUBSTEPS,
    C_TAU_MAX,
    C_TS,
    C_VEL_ALPHA,
    NCTRL_STATE,
    NPRE,
    NREF,
    R_BT,
    R_DTHETA_M,
    R_JM,
    R_KT,
    R_THETA_M,
    S_CTRL,
    S_DE,
    S_DQ_EST,
    S_DTAU,
    S_E,
    S_FAIL,
    S_FAIL_T,
    S_HP,
    S_K,
    S_QM_PREV,
    S_ROM_HI,
    S_ROM_LO,
    S_S,
    S_SATCNT,
    S_TAU_HOLD,
    S_TAU_PREV,
    S_X,
)
from exo_gym.physics.plant import plant_params, rk4_flexible, rk4_rigid
from exo_gym.physics.reference import ref_eval

CONTROLLER = "smc"
# --- controller block: generated copies rebind these three names ---
from exo_gym.control.common import no_init as control_init  # noqa: E402
from exo_gym.control.common import no_prepare as control_prepare  # noqa: E402
from exo_gym.control.smc import smc_law as control_law  # noqa: E402

# --- end of controller block ---


_INLINE = dict(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)


# --- the parts of one control step, each compiled once and inlined by LLVM into run_segment ---

@njit(**_INLINE)
def _tracking_lost(rf, x, err_bound):
    """True when the true tracking error of a joint exceeds the failure bound."""
    bad = False
    for j in range(3):
        if abs(rf[0, j] - x[j]) > err_bound:
            bad = True
    return bad


@njit(**_INLINE)
def _beyond_limits(state, x, ts, margin):
    """The joint-limits channel: time and peak beyond each limit (true q) into the accumulators;
    True when a joint is beyond its limit by more than ``margin`` (failure code 4)."""
    over = False
    for j in range(3):
        ex = max(x[j] - state[S_ROM_HI + j], state[S_ROM_LO + j] - x[j])
        if ex > 0.0:
            state[A_ROM_TIME + j] += ts
            if ex > state[A_ROM_PEAK + j]:
                state[A_ROM_PEAK + j] = ex
            if ex > margin:
                over = True
    return over


@njit(**_INLINE)
def _sense(state, x, noise, k, cfg, sensor, has_noise, alpha, ts, qm, dqm):
    """What the controller sees: noisy, quantised q and a filtered difference for dq, or the truth."""
    if not sensor:
        for j in range(3):
            qm[j] = x[j]
            dqm[j] = x[3 + j]
        return
    for j in range(3):
        qj = x[j]
        if has_noise:
            qj += noise[k, j]
        qs = cfg[C_QUANT + j]
        if qs > 0.0:
            qj = qs * math.floor(qj / qs + 0.5)
        if k > 0:
            state[S_DQ_EST + j] = (alpha * state[S_DQ_EST + j]
                                   + (1.0 - alpha) * (qj - state[S_QM_PREV + j]) / ts)
        state[S_QM_PREV + j] = qj
        qm[j] = qj
        dqm[j] = state[S_DQ_EST + j]


@njit(**_INLINE)
def _limit(state, tau, cfg, sat_steps, t):
    """Clip the command to the actuator limit, count saturated steps and flag failures (codes 1, 3)."""
    for j in range(3):
        lim = cfg[C_TAU_MAX + j]
        raw = tau[j]
        if raw > lim:
            tau[j] = lim
        elif raw < -lim:
            tau[j] = -lim
        if abs(raw) > lim:
            state[S_SATCNT + j] += 1.0
            if state[S_SATCNT + j] > sat_steps:
                state[S_FAIL] = 3.0
                state[S_FAIL_T] = t
        else:
            state[S_SATCNT + j] = 0.0
        if not math.isfinite(tau[j]) or abs(tau[j]) > BLOWUP:    # what is sent, after the limit
            state[S_FAIL] = 1.0
            state[S_FAIL_T] = t


@njit(**_INLINE)
def _highpass(state, cfg, j, u):
    """One sample of joint ``j``'s 4th-order Butterworth high-pass: two DF-II-transposed biquads."""
    for sec in range(2):
        o = C_SOS + 6 * sec
        zi = S_HP + 4 * j + 2 * sec
        yv = cfg[o] * u + state[zi]
        state[zi] = cfg[o + 1] * u - cfg[o + 4] * yv + state[zi + 1]
        state[zi + 1] = cfg[o + 2] * u - cfg[o + 5] * yv
        u = yv
    return u


@njit(**_INLINE)
def _accumulate(state, cfg, k, ts, rf, x, tau, s, e, de, hf_start, last_start):
    """The metric accumulators (A_*) and the signals kept for the next step, from the command sent."""
    for j in range(3):
        tj = tau[j]
        et = rf[0, j] - x[j]
        state[A_E2 + j] += et * et
        if abs(et) > state[A_EMAX + j]:
            state[A_EMAX + j] = abs(et)
        if abs(tj) > state[A_TMAX + j]:
            state[A_TMAX + j] = abs(tj)
        dtau = 0.0
        if k > 0:
            dtau = abs(tj - state[S_TAU_PREV + j])
        state[A_CI + j] += dtau
        state[S_DTAU + j] = dtau
        state[A_EN + j] += abs(tj) * ts
        u = _highpass(state, cfg, j, tj)
        if k >= hf_start:
            dev = tj - state[A_TMEAN + j]
            state[A_TMEAN + j] += dev / (state[A_NHF] + 1.0)
            state[A_TM2 + j] += dev * (tj - state[A_TMEAN + j])
            state[A_HP2 + j] += u * u
        if k >= last_start:
            if s[j] < state[A_SMIN + j]:
                state[A_SMIN + j] = s[j]
            if s[j] > state[A_SMAX + j]:
                state[A_SMAX + j] = s[j]
        state[S_TAU_PREV + j] = tj
        state[S_E + j] = e[j]
        state[S_DE + j] = de[j]
        state[S_S + j] = s[j]
    if k >= hf_start:
        state[A_NHF] += 1.0
    state[A_N] += 1.0


@njit(**_INLINE)
def _record(rec, k, x, rf, tau, s, qm, dqm, measured):
    """Row ``k`` of the recording (:data:`exo_gym.fields.REC_FIELDS`)."""
    for j in range(3):
        rec[0, k, j] = x[j]
        rec[1, k, j] = x[3 + j]
        rec[2, k, j] = rf[0, j]
        rec[3, k, j] = tau[j]
        rec[4, k, j] = s[j]
    if measured:
        for j in range(3):
            rec[5, k, j] = qm[j]
            rec[6, k, j] = dqm[j]


@njit(**_INLINE)
def _applied(state, tau, delay, k):
    """The torque that reaches the actuator during this step: one sample late with a delay."""
    if delay and k > 0:
        tapp = (state[S_TAU_HOLD], state[S_TAU_HOLD + 1], state[S_TAU_HOLD + 2])
    else:
        tapp = (tau[0], tau[1], tau[2])
    for j in range(3):
        state[S_TAU_HOLD + j] = tau[j]
    return tapp


@njit(**_INLINE)
def _plant_step(plant, par, x, tapp, exo, k, flex, lag, dead, h, nsub, n):
    """RK4 over one control step with the torque held; (new state, True when it stayed finite)."""
    if exo.shape[0] > 0:
        dext = (exo[k, 0], exo[k, 1], exo[k, 2])
    else:
        dext = (0.0, 0.0, 0.0)
    if flex:
        xn = rk4_flexible(plant, par, x, tapp, dext, lag, dead, h, nsub)
    else:
        xn = rk4_rigid(plant, par, x, tapp, dext, lag, dead, h, nsub)
    finite = True
    for i in range(n):
        if not math.isfinite(xn[i]) or abs(xn[i]) > BLOWUP:
            finite = False
    return xn, finite


@njit(**_INLINE)
def _transmission_rows(cfg, flex, rf):
    """Rows 5-7 of ``rf`` (zeros: :data:`exo_gym.fields.REF_ROWS`), the transmission, for laws with
    an inner loop on it; they stay 0 with a rigid transmission.  Rows 0-2 take the reference."""
    if flex:
        for j in range(3):
            rf[R_KT, j] = cfg[C_KT + j]
            rf[R_BT, j] = cfg[C_BT + j]
            rf[R_JM, j] = cfg[C_JM + j]


@njit(**_INLINE)
def _plant_flags(cfg):
    """(flexible, actuator lag, dead zone, active plant-state entries) of ``cfg``."""
    flex = cfg[C_FLEX] > 0.0
    lag = cfg[C_ACT_BW] > 0.0 or cfg[C_ACT_BW + 1] > 0.0 or cfg[C_ACT_BW + 2] > 0.0
    dead = cfg[C_BACKLASH] > 0.0 or cfg[C_BACKLASH + 1] > 0.0 or cfg[C_BACKLASH + 2] > 0.0
    n = 15 if flex else (9 if lag else 6)     # active part of the plant state
    return flex, lag, dead, n


@njit(**_INLINE)
def _fail(state, code, t):
    state[S_FAIL] = code
    state[S_FAIL_T] = t


@njit(cache=True, nogil=True, fastmath=FASTMATH, error_model="numpy")
def run_segment(state, k_stop, cfg, gains, plant, nom, exo, noise, ref, rec):
    """Advance one episode from control step ``state[S_K]`` to ``k_stop`` on the calling thread."""
    ts = cfg[C_TS]
    nsub = int(cfg[C_SUBSTEPS])
    h = ts / nsub
    delay = cfg[C_DELAY] > 0.0
    sensor = cfg[C_SENSOR] > 0.0
    flex, lag, dead, n = _plant_flags(cfg)
    has_noise = noise.shape[0] > 0
    record = rec.shape[1] > 0
    measured = record and rec.shape[0] > 5     # rows 5, 6: what the controller saw
    hf_start = int(cfg[C_HF_START])
    last_start = int(cfg[C_LAST_START])
    par = plant_params(cfg, state)
    rom = cfg[C_ROM] > 0.0

    k = int(state[S_K])
    cs = state[S_CTRL:S_CTRL + NCTRL_STATE].copy()
    if k == 0:
        control_init(gains, cs)
    pre = np.zeros(NPRE)
    control_prepare(gains, ts, int(cfg[C_METHOD]), pre)
    rf = np.zeros((NREF, 3))
    _transmission_rows(cfg, flex, rf)
    x = (state[S_X], state[S_X + 1], state[S_X + 2], state[S_X + 3], state[S_X + 4],
         state[S_X + 5], state[S_X + 6], state[S_X + 7], state[S_X + 8], state[S_X + 9],
         state[S_X + 10], state[S_X + 11], state[S_X + 12], state[S_X + 13], state[S_X + 14])
    qm = np.empty(3)
    dqm = np.empty(3)
    tau = np.empty(3)
    s = np.empty(3)
    e = np.empty(3)
    de = np.empty(3)
    ok = True
    while k < k_stop and state[S_FAIL] == 0.0:
        t = k * ts
        ref_eval(ref[0], ref[1], ref[2], ref[3], ref[4], ref[5], ref[6], ref[7], t, rf)
        if _tracking_lost(rf, x, cfg[C_ERR_BOUND]):
            _fail(state, 2.0, t)
            break
        if rom and _beyond_limits(state, x, ts, cfg[C_ROM_MARGIN]):
            _fail(state, 4.0, t)
            break
        _sense(state, x, noise, k, cfg, sensor, has_noise, cfg[C_VEL_ALPHA], ts, qm, dqm)
        if flex:
            # the motor encoder: motor-side angle and rate, collocated with the actuator
            for j in range(3):
                rf[R_THETA_M, j] = x[9 + j]
                rf[R_DTHETA_M, j] = x[12 + j]
        control_law(gains, nom, qm, dqm, rf, cs, pre, ts, tau, s, e, de)
        _limit(state, tau, cfg, cfg[C_SAT_STEPS], t)      # then the metrics of what is sent
        if state[S_FAIL] != 0.0:
            break
        _accumulate(state, cfg, k, ts, rf, x, tau, s, e, de, hf_start, last_start)
        if record:
            _record(rec, k, x, rf, tau, s, qm, dqm, measured)
        tapp = _applied(state, tau, delay, k)
        xn, finite = _plant_step(plant, par, x, tapp, exo, k, flex, lag, dead, h, nsub, n)
        k += 1
        if not finite:
            ok = False
            _fail(state, 1.0, k * ts)
            break
        x = xn
    state[S_K] = k
    if ok:
        for i in range(15):
            state[S_X + i] = x[i]
    for i in range(NCTRL_STATE):
        state[S_CTRL + i] = cs[i]


# A batch runs on the calling thread when it is short (waking numba's threads costs 50-300 us on a
# small VM, more than such a call takes), else on numba's threads, one row per prange iteration.
# A 64-env vector env's decision step (640 control steps) is long enough: on 2 cores, prange ran
# it within 4 % of a hand-made pool that overlapped the wake-up with work, and whole batches 1.8x
# faster (exo-gym bench, kernel and env sections; the closing note of issue 24).  Every row runs
# the same compiled segment wherever it runs, so the bits depend neither on the rule nor on the
# thread count (tests/sim/test_kernel.py).
#: Control steps left (all rows together) from which a batch call goes to numba's threads.
PARALLEL_MIN_STEPS = 500


def run_batch(states, k_stop, cfg, gains, plant, nom, exo, noise, ref, rec):
    """Many episodes to one stop step; arrays carry a leading batch axis."""
    stops = np.full(states.shape[0], int(k_stop), dtype=np.int64)
    _run_rows_where_it_pays(states, stops, cfg, gains, plant, nom, exo, noise, ref, rec)


def run_batch_rows(states, k_stops, cfg, gains, plant, nom, exo, noise, ref, rec):
    """:func:`run_batch` with one stop step per episode (``k_stops``, int64 (B,)).

    For a vector environment whose episodes are out of step after a reset.
    """
    _run_rows_where_it_pays(states, k_stops, cfg, gains, plant, nom, exo, noise, ref, rec)


def _run_rows_where_it_pays(states, k_stops, cfg, gains, plant, nom, exo, noise, ref, rec):
    rows = states.shape[0]
    if rows > 1 and numba.get_num_threads() > 1:
        work = np.subtract(k_stops, states[:, S_K])
        work[states[:, S_FAIL] != 0.0] = 0.0       # a failed row returns at once
        if work.clip(0.0).sum() >= PARALLEL_MIN_STEPS:
            run_rows_parallel(states, k_stops, cfg, gains, plant, nom, exo, noise, ref, rec)
            return
    run_rows(0, rows, states, k_stops, cfg, gains, plant, nom, exo, noise, ref, rec)


@njit(cache=True, nogil=True, fastmath=FASTMATH, error_model="numpy")
def run_rows(b0, b1, states, k_stops, cfg, gains, plant, nom, exo, noise, ref, rec):
    """Rows ``b0 <= b < b1`` of a batch, each to its own stop step, on the calling thread."""
    for b in range(b0, b1):
        run_segment(states[b], k_stops[b], cfg, gains[b], plant[b], nom[b], exo[b], noise[b], ref, rec[b])


@njit(cache=True, nogil=True, parallel=True, fastmath=FASTMATH, error_model="numpy")
def run_rows_parallel(states, k_stops, cfg, gains, plant, nom, exo, noise, ref, rec):
    """Every row of a batch, each to its own stop step, on numba's threads."""
    for b in prange(states.shape[0]):
        run_segment(states[b], k_stops[b], cfg, gains[b], plant[b], nom[b], exo[b], noise[b], ref, rec[b])
