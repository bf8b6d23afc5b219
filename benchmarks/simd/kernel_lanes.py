"""The SIMD batch kernel: the closed loop of :mod:`exo_gym.sim.kernel` for many episodes at once,
laid out structure-of-arrays with the episode ("lane") index innermost.

Every episode of a batch executes the same instructions on different numbers, so each
control step here is one loop over lanes whose body is the whole closed loop (sensor,
law, limit, failure checks, accumulators, RK4 of the rigid plant) with every branch
that depends on an episode's numbers written as a select; LLVM turns that loop into
packed ``pd`` instructions, 4 (AVX2) or 8 (AVX-512) episodes per instruction.  What is
shared by the batch is evaluated once per step: the reference and the scenario's
switches (``cfg``).  The model's trigonometry and the plant's Coulomb friction use
:mod:`exo_gym.physics.vecmath` (within a few ulp of libm), since libm calls do not
vectorise.

It covers the rigid transmission and unrecorded batches whose episodes start at the same
step, for controllers with a lane law (:data:`benchmarks.simd.laws.LAWS`);
:func:`benchmarks.simd.run_batch` uses it where it applies and sends everything else to the
per-episode kernel (``SimConfig.run_batch`` itself always runs the per-episode kernel).
Results agree with the per-episode kernel to the bound stated and tested in
``tests/benchmarks/test_simd_kernel.py``, not to the bit (another rounding of sin/cos and
other fused multiply-adds).

Like :mod:`exo_gym.sim.kernel`, a template: :func:`benchmarks.simd.lanes_kernel_for` writes
one copy per controller with the controller block rebound (through
:func:`exo_gym.sim.compiled.load_kernel`).

Arguments of :func:`run_lanes`, each batch array with a leading task axis T (one parallel
task each) and the lane axis W (a multiple of 8) last: ``ST`` (T, NSTATE, W) states,
``k_stop``, ``cfg`` (NCFG,), ``G`` (T, NGAIN, 3, W), ``PL`` and ``NOM`` (T, NPAR, W) plant
and nominal model vectors, ``EXO`` and ``NOISE`` (T, N, 3, W), or (T, 1, 3, W) zeros when
the channel is off (``has_exo``, ``has_noise`` false: the loop then reads row 0, so that no
load depends on a branch), ``ref`` the reference's array tuple.
"""

from __future__ import annotations

import math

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
    A_SMAX,
    A_SMIN,
    A_TM2,
    A_TMAX,
    A_TMEAN,
    BLOWUP,
    C_ACT_BW,
    C_BACKLASH,
    C_DELAY,
    C_ERR_BOUND,
    C_HF_START,
    C_LAST_START,
    C_METHOD,
    C_QUANT,
    C_SAT_STEPS,
    C_SENSOR,
    C_SOS,
    C_SUBSTEPS,
    C_TAU_MAX,
    C_TS,
    C_VEL_ALPHA,
    NCTRL_STATE,
    NGAIN,
    NPRE,
    NREF,
    NSTATE,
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
    S_S,
    S_SATCNT,
    S_TAU_HOLD,
    S_TAU_PREV,
    S_X,
)
from exo_gym.physics.model import NPAR
from exo_gym.physics.plant import plant_params, rk4_rigid_vec
from exo_gym.physics.reference import ref_eval

CONTROLLER = "smc"
# --- controller block: generated copies rebind these three names ---
from benchmarks.simd.laws import smc_lanes as control_lanes  # noqa: E402
from exo_gym.control.common import no_init as control_init  # noqa: E402
from exo_gym.control.common import no_prepare as control_prepare  # noqa: E402

# --- end of controller block ---

assert NPAR == 30, "_column below lists the model vector's 30 entries"

#: Episodes per parallel task, a multiple of 8 (one AVX-512 register, two AVX2 ones); batches are
#: padded to a multiple of it.  It is a compile-time constant so that LLVM knows the distance
#: between the rows of the state array and can prove that a row's writes do not overlap another
#: row's reads; with a run-time width that proof fails, the run-time check falls back to the
#: scalar copy of the loop, and the kernel runs at a third of the per-episode kernel's speed.
LANES = 32


@njit(cache=True, inline="always")
def _column(A, b):
    """Column ``b`` of an (NPAR, B) array as a tuple: the model functions index it like the vector."""
    return (A[0, b], A[1, b], A[2, b], A[3, b], A[4, b], A[5, b], A[6, b], A[7, b], A[8, b], A[9, b],
            A[10, b], A[11, b], A[12, b], A[13, b], A[14, b], A[15, b], A[16, b], A[17, b], A[18, b],
            A[19, b], A[20, b], A[21, b], A[22, b], A[23, b], A[24, b], A[25, b], A[26, b], A[27, b],
            A[28, b], A[29, b])


@njit(cache=True, inline="always")
def _put(A, i, b, value, on):
    """``A[i, b] = value`` where ``on``, else unchanged: a select and a store, not a branch.

    Every load of the loop body is unconditional: LLVM may not move a load out of a branch
    (it cannot prove the address valid there), and a branch it cannot turn into a select
    keeps the loop scalar."""
    old = A[i, b]
    A[i, b] = value if on else old


@njit(cache=True, inline="always", fastmath=FASTMATH, error_model="numpy")
def _joint_accumulate(ST, cfg, j, b, tj, et, sj, ej, dej, first, hf, last, ts, ok):
    """The metric accumulators and per-step signals of joint ``j``, as the per-episode kernel."""
    _put(ST, A_E2 + j, b, ST[A_E2 + j, b] + et * et, ok)
    _put(ST, A_EMAX + j, b, max(ST[A_EMAX + j, b], abs(et)), ok)
    _put(ST, A_TMAX + j, b, max(ST[A_TMAX + j, b], abs(tj)), ok)
    prev = ST[S_TAU_PREV + j, b]
    dtau = abs(tj - prev) if first else 0.0
    _put(ST, A_CI + j, b, ST[A_CI + j, b] + dtau, ok)
    _put(ST, S_DTAU + j, b, dtau, ok)
    _put(ST, A_EN + j, b, ST[A_EN + j, b] + abs(tj) * ts, ok)
    # 4th-order Butterworth high-pass, two DF-II-transposed biquads
    u = tj
    for sec in range(2):
        o = C_SOS + 6 * sec
        zi = S_HP + 4 * j + 2 * sec
        z0 = ST[zi, b]
        z1 = ST[zi + 1, b]
        yv = cfg[o] * u + z0
        _put(ST, zi, b, cfg[o + 1] * u - cfg[o + 4] * yv + z1, ok)
        _put(ST, zi + 1, b, cfg[o + 2] * u - cfg[o + 5] * yv, ok)
        u = yv
    okhf = ok & hf
    mean = ST[A_TMEAN + j, b]
    dev = tj - mean
    mean_new = mean + dev / (ST[A_NHF, b] + 1.0)
    _put(ST, A_TMEAN + j, b, mean_new, okhf)
    _put(ST, A_TM2 + j, b, ST[A_TM2 + j, b] + dev * (tj - mean_new), okhf)
    _put(ST, A_HP2 + j, b, ST[A_HP2 + j, b] + u * u, okhf)
    smin = ST[A_SMIN + j, b]
    smax = ST[A_SMAX + j, b]
    _put(ST, A_SMIN + j, b, sj if sj < smin else smin, ok & last)
    _put(ST, A_SMAX + j, b, sj if sj > smax else smax, ok & last)
    _put(ST, S_TAU_PREV + j, b, tj, ok)
    _put(ST, S_E + j, b, ej, ok)
    _put(ST, S_DE + j, b, dej, ok)
    _put(ST, S_S + j, b, sj, ok)


@njit(cache=True, inline="always", fastmath=FASTMATH, error_model="numpy")
def _limit(ST, cfg, j, b, raw, sat_steps, live):
    """Torque limit of joint ``j``: (sent torque, failure code 3 / 1 / 0), saturation count kept."""
    lim = cfg[C_TAU_MAX + j]
    tj = lim if raw > lim else (-lim if raw < -lim else raw)     # NaN passes, and fails below
    over = abs(raw) > lim
    cnt = ST[S_SATCNT + j, b] + 1.0 if over else 0.0
    _put(ST, S_SATCNT + j, b, cnt, live)
    code = 3.0 if over & (cnt > sat_steps) else 0.0
    blow = not (abs(tj) <= BLOWUP)          # also true for NaN: what is sent, after the limit
    return tj, 1.0 if blow else code


@njit(cache=True, inline="always", fastmath=FASTMATH, error_model="numpy")
def _measure(ST, cfg, NOISE, kn, j, b, x, has_noise, alpha, ts, first, live):
    """What the sensor of joint ``j`` reports: (q, dq), its filter state kept (``kn``: the noise
    row, 0 when the channel is off and ``NOISE`` holds one row of zeros)."""
    nz = NOISE[kn, j, b]
    qj = x + nz if has_noise else x
    qs = cfg[C_QUANT + j]
    qq = qs * math.floor(qj / qs + 0.5)          # inf or NaN for qs = 0, then not selected
    qj = qq if qs > 0.0 else qj
    est = ST[S_DQ_EST + j, b]
    qprev = ST[S_QM_PREV + j, b]
    filt = alpha * est + (1.0 - alpha) * (qj - qprev) / ts
    est = filt if first else est
    _put(ST, S_DQ_EST + j, b, est, live)
    _put(ST, S_QM_PREV + j, b, qj, live)
    return qj, est


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _lanes(ST, k_stop, cfg, G, PL, NOM, EXO, NOISE, has_exo, has_noise, ref, PRE):
    """Advance one task's :data:`LANES` lanes to ``k_stop``; the loops over ``b`` vectorise.

    Each loop runs over the arrays' whole last axis, whose length the check below pins to the
    constant :data:`LANES`: LLVM then knows that rows ``ST[i]`` and ``ST[j]`` do not overlap."""
    nb = ST.shape[1]
    if (nb != LANES or G.shape[2] != LANES or PL.shape[1] != LANES or NOM.shape[1] != LANES
            or EXO.shape[2] != LANES or NOISE.shape[2] != LANES or PRE.shape[1] != LANES):
        raise ValueError("every batch array of a task must have LANES lanes")
    ts = cfg[C_TS]
    nsub = int(cfg[C_SUBSTEPS])
    h = ts / nsub
    delay = cfg[C_DELAY] > 0.0
    sensor = cfg[C_SENSOR] > 0.0
    alpha = cfg[C_VEL_ALPHA]
    lag = cfg[C_ACT_BW] > 0.0 or cfg[C_ACT_BW + 1] > 0.0 or cfg[C_ACT_BW + 2] > 0.0
    dead = cfg[C_BACKLASH] > 0.0 or cfg[C_BACKLASH + 1] > 0.0 or cfg[C_BACKLASH + 2] > 0.0
    err_bound = cfg[C_ERR_BOUND]
    sat_steps = cfg[C_SAT_STEPS]
    hf_start = int(cfg[C_HF_START])
    last_start = int(cfg[C_LAST_START])
    par = plant_params(cfg, np.zeros(NSTATE))     # no per-episode channels (joint limits) here
    # the law's state as its own array, not a view of ST: LLVM checks at run time that the arrays
    # the loop writes do not overlap, and a view would fail that check and run the scalar loop
    CS = ST[S_CTRL:S_CTRL + NCTRL_STATE].copy()
    rf = np.zeros((NREF, 3))        # rows 3-7 (transmission) stay 0: rigid only
    XN = np.empty((9, nb))          # the plant's state through the substeps
    DRIVE = np.empty((6, nb))       # torque held over the step, exogenous torque
    OK = np.empty(nb, dtype=np.bool_)
    k = 0
    for b in range(nb):         # failed episodes stopped earlier; the others are all at k
        k = max(k, int(ST[S_K, b]))
    while k < k_stop:
        t = k * ts
        ref_eval(ref[0], ref[1], ref[2], ref[3], ref[4], ref[5], ref[6], ref[7], t, rf)
        first = k > 0
        hf = k >= hf_start
        last = k >= last_start
        nlive = 0
        kn = k if has_noise else 0
        kx = k if has_exo else 0
        for b in range(nb):
            live = ST[S_FAIL, b] == 0.0
            x = (ST[S_X, b], ST[S_X + 1, b], ST[S_X + 2, b], ST[S_X + 3, b], ST[S_X + 4, b],
                 ST[S_X + 5, b], ST[S_X + 6, b], ST[S_X + 7, b], ST[S_X + 8, b], ST[S_X + 9, b],
                 ST[S_X + 10, b], ST[S_X + 11, b], ST[S_X + 12, b], ST[S_X + 13, b], ST[S_X + 14, b])
            # true tracking error: failure check (no short-circuit: no branch in the loop)
            bad = ((abs(rf[0, 0] - x[0]) > err_bound) | (abs(rf[0, 1] - x[1]) > err_bound)
                   | (abs(rf[0, 2] - x[2]) > err_bound))
            run = live & (not bad)
            srun = run & sensor
            m0, w0 = _measure(ST, cfg, NOISE, kn, 0, b, x[0], has_noise, alpha, ts, first, srun)
            m1, w1 = _measure(ST, cfg, NOISE, kn, 1, b, x[1], has_noise, alpha, ts, first, srun)
            m2, w2 = _measure(ST, cfg, NOISE, kn, 2, b, x[2], has_noise, alpha, ts, first, srun)
            q0 = m0 if sensor else x[0]
            q1 = m1 if sensor else x[1]
            q2 = m2 if sensor else x[2]
            v0 = w0 if sensor else x[3]
            v1 = w1 if sensor else x[4]
            v2 = w2 if sensor else x[5]
            r = control_lanes(G, _column(NOM, b), q0, q1, q2, v0, v1, v2, rf, CS, PRE, ts, b, run)
            t0, c0 = _limit(ST, cfg, 0, b, r[0], sat_steps, run)
            t1, c1 = _limit(ST, cfg, 1, b, r[1], sat_steps, run)
            t2, c2 = _limit(ST, cfg, 2, b, r[2], sat_steps, run)
            # the per-episode kernel's order: joint by joint, saturation (3) then blow-up (1)
            code = c0
            code = c1 if c1 != 0.0 else code
            code = c2 if c2 != 0.0 else code
            ok = run & (code == 0.0)
            _joint_accumulate(ST, cfg, 0, b, t0, rf[0, 0] - x[0], r[3], r[6], r[9], first, hf, last, ts, ok)
            _joint_accumulate(ST, cfg, 1, b, t1, rf[0, 1] - x[1], r[4], r[7], r[10], first, hf, last, ts, ok)
            _joint_accumulate(ST, cfg, 2, b, t2, rf[0, 2] - x[2], r[5], r[8], r[11], first, hf, last, ts, ok)
            _put(ST, A_NHF, b, ST[A_NHF, b] + 1.0, ok & hf)
            _put(ST, A_N, b, ST[A_N, b] + 1.0, ok)
            # torque that reaches the actuator during this step (one sample late with a delay)
            h0, h1, h2 = ST[S_TAU_HOLD, b], ST[S_TAU_HOLD + 1, b], ST[S_TAU_HOLD + 2, b]
            late = delay & first
            tapp = (h0 if late else t0, h1 if late else t1, h2 if late else t2)
            _put(ST, S_TAU_HOLD, b, t0, ok)
            _put(ST, S_TAU_HOLD + 1, b, t1, ok)
            _put(ST, S_TAU_HOLD + 2, b, t2, ok)
            d0, d1, d2 = EXO[kx, 0, b], EXO[kx, 1, b], EXO[kx, 2, b]
            DRIVE[0, b] = tapp[0]
            DRIVE[1, b] = tapp[1]
            DRIVE[2, b] = tapp[2]
            DRIVE[3, b] = d0 if has_exo else 0.0
            DRIVE[4, b] = d1 if has_exo else 0.0
            DRIVE[5, b] = d2 if has_exo else 0.0
            for i in range(9):
                XN[i, b] = x[i]
            OK[b] = ok
            # failure before the plant moves: reason and time, and the step the episode stopped at
            reason = 2.0 if live & bad else (code if run else 0.0)
            failing = reason != 0.0
            _put(ST, S_FAIL_T, b, t, failing)
            _put(ST, S_FAIL, b, reason, failing)
            _put(ST, S_K, b, float(k), failing)
        # RK4 with the torque held over the control step; one loop over lanes per substep, so
        # that the loop over lanes is the innermost loop (the only kind LLVM vectorises)
        for _ in range(nsub):
            for b in range(nb):
                x = (XN[0, b], XN[1, b], XN[2, b], XN[3, b], XN[4, b], XN[5, b], XN[6, b], XN[7, b],
                     XN[8, b], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                xn = rk4_rigid_vec(_column(PL, b), par, x, (DRIVE[0, b], DRIVE[1, b], DRIVE[2, b]),
                                   (DRIVE[3, b], DRIVE[4, b], DRIVE[5, b]), lag, dead, h, 1)
                for i in range(9):
                    XN[i, b] = xn[i]
        for b in range(nb):
            ok = OK[b]
            finite = ((abs(XN[0, b]) <= BLOWUP) & (abs(XN[1, b]) <= BLOWUP) & (abs(XN[2, b]) <= BLOWUP)
                      & (abs(XN[3, b]) <= BLOWUP) & (abs(XN[4, b]) <= BLOWUP) & (abs(XN[5, b]) <= BLOWUP))
            fin_lag = (abs(XN[6, b]) <= BLOWUP) & (abs(XN[7, b]) <= BLOWUP) & (abs(XN[8, b]) <= BLOWUP)
            finite = finite & (fin_lag | (not lag))     # false for NaN and inf too
            moved = ok & finite
            for i in range(9):
                _put(ST, S_X + i, b, XN[i, b], moved)
            blown = ok & (not finite)
            _put(ST, S_FAIL_T, b, (k + 1) * ts, blown)
            _put(ST, S_FAIL, b, 1.0, blown)
            _put(ST, S_K, b, k + 1.0, ok)
            nlive += 1 if moved else 0
        k += 1
        if nlive == 0:
            break
    ST[S_CTRL:S_CTRL + NCTRL_STATE] = CS


@njit(cache=True)
def _task(ST, k_stop, cfg, G, PL, NOM, EXO, NOISE, has_exo, has_noise, ref):
    """One parallel task: the law's per-episode setup, then :func:`_lanes`."""
    nb = ST.shape[1]
    ts = cfg[C_TS]
    method = int(cfg[C_METHOD])
    PRE = np.zeros((NPRE, nb))
    g = np.empty((NGAIN, 3))
    pre = np.zeros(NPRE)
    cs = np.empty(NCTRL_STATE)
    for b in range(nb):
        for i in range(NGAIN):
            for j in range(3):
                g[i, j] = G[i, j, b]
        pre[:] = 0.0
        control_prepare(g, ts, method, pre)
        PRE[:, b] = pre
        if ST[S_K, b] == 0.0:           # the law's initial state at step 0
            for i in range(NCTRL_STATE):
                cs[i] = ST[S_CTRL + i, b]
            control_init(g, cs)
            for i in range(NCTRL_STATE):
                ST[S_CTRL + i, b] = cs[i]
    _lanes(ST, k_stop, cfg, G, PL, NOM, EXO, NOISE, has_exo, has_noise, ref, PRE)


@njit(cache=True, parallel=True)
def run_lanes(ST, k_stop, cfg, G, PL, NOM, EXO, NOISE, has_exo, has_noise, ref):
    """Every lane to ``k_stop``; the leading axis of every batch array is the parallel task."""
    for c in prange(ST.shape[0]):
        _task(ST[c], k_stop, cfg, G[c], PL[c], NOM[c], EXO[c], NOISE[c], has_exo, has_noise, ref)
