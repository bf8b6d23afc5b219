"""The compiled closed loop: reference, sensor, controller, IRC filter, actuator,
RK4 plant, failure checks and metric accumulation, all in one numba kernel.

Everything that runs once per control step lives here; Python only builds the
inputs (:mod:`exo_gym.simulate`) and reads the accumulators
(:mod:`exo_gym.metrics`).  The same :func:`_segment` serves a whole episode, a
parallel batch of episodes (:func:`run_batch`) and the environment's
decision intervals (a segment of a few control steps that resumes from the
state vector), so there is one loop to trust.

Data layout (flat float64 vectors with the index constants below):

* ``cfg``   - settings shared by a batch (controller, Ts, channels ...)
* ``state`` - everything that carries over between control steps, including
  the metric accumulators; a segment reads and updates it in place.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ._jit import FASTMATH
from .controllers import G_LAM, control_law, irc_matrices_into
from .model import NPAR, accel, gravity_terms  # noqa: F401  (NPAR re-exported)
from .reference import ref_eval

# --- cfg layout ---------------------------------------------------------------
C_CTRL = 0
C_IRC_METHOD = 1
C_TS = 2
C_SUBSTEPS = 3
C_NSTEPS = 4
C_DELAY = 5           # 1: one-sample computation delay
C_SENSOR = 6          # 1: controller sees noisy/quantised q and estimated dq
C_VEL_ALPHA = 7       # first-order velocity filter coefficient exp(-wc Ts)
C_QUANT = 8           # 8..10 encoder quantisation step (rad), 0 = off
C_TAU_MAX = 11        # 11..13 actuator torque limit (Nm), inf = off
C_ACT_BW = 14         # 14..16 actuator bandwidth (rad/s), 0 = ideal actuator
C_BACKLASH = 17       # 17..19 dead zone: rad (flexible) or Nm (rigid)
C_FLEX = 20           # 1: spring-damper transmission between motor and link
C_KT = 21             # 21..23 transmission stiffness (Nm/rad)
C_BT = 24             # 24..26 transmission damping (Nm s/rad)
C_JM = 27             # 27..29 motor-side inertia (kg m^2)
C_HRI_K = 30          # 30..32 wearer's passive joint stiffness (Nm/rad)
C_HRI_B = 33          # 33..35 wearer's passive joint damping (Nm s/rad)
C_HRI_REST = 36       # 36..38 rest angle of the passive joint torque (rad)
C_ERR_BOUND = 39      # failure: |e| above this (rad)
C_SAT_STEPS = 40      # failure: command beyond the limit for more steps than this
C_HF_START = 41       # first step counted in the high-frequency share
C_LAST_START = 42     # first step of the last second (sliding peak-to-peak)
C_SOS = 43            # 43..54 two biquads (b0 b1 b2 a1 a2 unused) of the HF high-pass
NCFG = 55

# --- state layout -------------------------------------------------------------
S_X = 0               # 0..14 plant ODE state: q, dq, tau_act, theta_m, dtheta_m
S_XF = 15             # 15..20 IRC filter state (y, y') per joint
S_V = 21              # 21..23 super-twisting integrator v
S_TAU_PREV = 24       # 24..26 last commanded torque (chattering index)
S_TAU_HOLD = 27       # 27..29 command waiting one sample (delay)
S_QM_PREV = 30        # 30..32 last measured q
S_DQ_EST = 33         # 33..35 velocity estimate
S_HP = 36             # 36..47 high-pass filter state, 2 sections x 2 per joint
S_SATCNT = 48         # 48..50 consecutive saturated steps per joint
S_K = 51              # next control step index
S_FAIL = 52           # 0 ok, 1 non-finite, 2 tracking error, 3 saturation
S_FAIL_T = 53         # time of failure (s)
S_E = 54              # 54..56 last error seen by the controller (rad)
S_DE = 57             # 57..59 last error rate seen by the controller
S_S = 60              # 60..62 last sliding variable
S_DTAU = 63           # 63..65 last |tau[k] - tau[k-1]|
# accumulators
A_E2 = 66             # 66..68 sum of true e^2 (rad^2)
A_CI = 69             # 69..71 sum |dtau|
A_EN = 72             # 72..74 sum |tau| Ts
A_TSUM = 75           # 75..77 sum tau after HF start
A_T2 = 78             # 78..80 sum tau^2 after HF start
A_HP2 = 81            # 81..83 sum highpass(tau)^2 after HF start
A_NHF = 84            # samples after HF start
A_SMIN = 85           # 85..87 min s over the last second
A_SMAX = 88           # 88..90 max s over the last second
A_N = 91              # steps accumulated
A_EMAX = 92           # 92..94 max |e| (rad)
A_TMAX = 95           # 95..97 max |tau| (Nm)
NSTATE = 98

FAIL_REASONS = {0: "", 1: "non-finite state", 2: "tracking error bound exceeded",
                3: "actuator torque limit exceeded too long"}


@njit(cache=True, inline="always")
def _deriv(x, dx, n, plant, cfg, tin, dext, lag, flex, rigid_bl):
    """Right-hand side of the plant ODE for the active part of the state."""
    for j in range(3):
        if lag:
            tm = x[6 + j]
            dx[6 + j] = cfg[C_ACT_BW + j] * (tin[j] - tm)
        else:
            tm = tin[j]
        if flex:
            defl = x[9 + j] - x[j]
            bl = cfg[C_BACKLASH + j]
            if bl > 0.0:
                if defl > bl:
                    defl -= bl
                elif defl < -bl:
                    defl += bl
                else:
                    defl = 0.0
            tl = cfg[C_KT + j] * defl + cfg[C_BT + j] * (x[12 + j] - x[3 + j])
            dx[9 + j] = x[12 + j]
            dx[12 + j] = (tm - tl) / cfg[C_JM + j]
        else:
            tl = tm
            if rigid_bl:
                bl = cfg[C_BACKLASH + j]
                if tl > bl:
                    tl -= bl
                elif tl < -bl:
                    tl += bl
                else:
                    tl = 0.0
        # wearer's passive visco-elastic joint torque plus exogenous HRI torque
        dx[3 + j] = (tl + dext[j] - cfg[C_HRI_K + j] * (x[j] - cfg[C_HRI_REST + j])
                     - cfg[C_HRI_B + j] * x[3 + j])
    a0, a1, a2 = accel(plant, x[0], x[1], x[2], x[3], x[4], x[5], dx[3], dx[4], dx[5])
    dx[0] = x[3]
    dx[1] = x[4]
    dx[2] = x[5]
    dx[3] = a0
    dx[4] = a1
    dx[5] = a2


@njit(cache=True, inline="always")
def _rhs9(p, par, x, tin, dext, lag, rbl):
    """Rigid plant with optional actuator lag, on a 9-tuple (q, dq, tau_act).

    Register-resident twin of :func:`_deriv` for the common case without a
    flexible transmission; ``par`` packs hri_k(3), hri_b(3), hri_rest(3),
    actuator bandwidth(3) and the torque dead band(3).
    """
    if lag:
        ta0, ta1, ta2 = x[6], x[7], x[8]
        d6 = par[9] * (tin[0] - ta0)
        d7 = par[10] * (tin[1] - ta1)
        d8 = par[11] * (tin[2] - ta2)
    else:
        ta0, ta1, ta2 = tin[0], tin[1], tin[2]
        d6 = d7 = d8 = 0.0
    if rbl:
        ta0 = _deadzone(ta0, par[12])
        ta1 = _deadzone(ta1, par[13])
        ta2 = _deadzone(ta2, par[14])
    u0 = ta0 + dext[0] - par[0] * (x[0] - par[6]) - par[3] * x[3]
    u1 = ta1 + dext[1] - par[1] * (x[1] - par[7]) - par[4] * x[4]
    u2 = ta2 + dext[2] - par[2] * (x[2] - par[8]) - par[5] * x[5]
    a0, a1, a2 = accel(p, x[0], x[1], x[2], x[3], x[4], x[5], u0, u1, u2)
    return (x[3], x[4], x[5], a0, a1, a2, d6, d7, d8)


@njit(cache=True, inline="always")
def _deadzone(v, width):
    if v > width:
        return v - width
    if v < -width:
        return v + width
    return 0.0


@njit(cache=True, inline="always")
def _axpy9(x, h, d):
    return (x[0] + h * d[0], x[1] + h * d[1], x[2] + h * d[2], x[3] + h * d[3],
            x[4] + h * d[4], x[5] + h * d[5], x[6] + h * d[6], x[7] + h * d[7],
            x[8] + h * d[8])


@njit(cache=True, inline="always")
def _rk4_rigid(p, par, x, tin, dext, lag, rbl, h, nsub):
    for _ in range(nsub):
        d1 = _rhs9(p, par, x, tin, dext, lag, rbl)
        d2 = _rhs9(p, par, _axpy9(x, 0.5 * h, d1), tin, dext, lag, rbl)
        d3 = _rhs9(p, par, _axpy9(x, 0.5 * h, d2), tin, dext, lag, rbl)
        d4 = _rhs9(p, par, _axpy9(x, h, d3), tin, dext, lag, rbl)
        w = h / 6.0
        x = (x[0] + w * (d1[0] + 2.0 * (d2[0] + d3[0]) + d4[0]),
             x[1] + w * (d1[1] + 2.0 * (d2[1] + d3[1]) + d4[1]),
             x[2] + w * (d1[2] + 2.0 * (d2[2] + d3[2]) + d4[2]),
             x[3] + w * (d1[3] + 2.0 * (d2[3] + d3[3]) + d4[3]),
             x[4] + w * (d1[4] + 2.0 * (d2[4] + d3[4]) + d4[4]),
             x[5] + w * (d1[5] + 2.0 * (d2[5] + d3[5]) + d4[5]),
             x[6] + w * (d1[6] + 2.0 * (d2[6] + d3[6]) + d4[6]),
             x[7] + w * (d1[7] + 2.0 * (d2[7] + d3[7]) + d4[7]),
             x[8] + w * (d1[8] + 2.0 * (d2[8] + d3[8]) + d4[8]))
    return x


@njit(cache=True, fastmath=FASTMATH)
def _segment(state, k_stop, cfg, gains, plant, nom, exo, noise, rkind, rc0, rfa, rfb,
             rfw, rpx, rpc, rperiod, rec_q, rec_dq, rec_qd, rec_tau, rec_s):
    """Advance one episode from control step ``state[S_K]`` to ``k_stop``."""
    ctrl = int(cfg[C_CTRL])
    ts = cfg[C_TS]
    nsub = int(cfg[C_SUBSTEPS])
    h = ts / nsub
    delay = cfg[C_DELAY] > 0.0
    sensor = cfg[C_SENSOR] > 0.0
    alpha = cfg[C_VEL_ALPHA]
    flex = cfg[C_FLEX] > 0.0
    lag = cfg[C_ACT_BW] > 0.0 or cfg[C_ACT_BW + 1] > 0.0 or cfg[C_ACT_BW + 2] > 0.0
    rigid_bl = (not flex) and (cfg[C_BACKLASH] > 0.0 or cfg[C_BACKLASH + 1] > 0.0
                               or cfg[C_BACKLASH + 2] > 0.0)
    n = 15 if flex else (9 if lag else 6)
    has_exo = exo.shape[0] > 0
    has_noise = noise.shape[0] > 0
    record = rec_q.shape[0] > 0
    err_bound = cfg[C_ERR_BOUND]
    sat_steps = cfg[C_SAT_STEPS]
    hf_start = int(cfg[C_HF_START])
    last_start = int(cfg[C_LAST_START])

    par = (cfg[C_HRI_K], cfg[C_HRI_K + 1], cfg[C_HRI_K + 2],
           cfg[C_HRI_B], cfg[C_HRI_B + 1], cfg[C_HRI_B + 2],
           cfg[C_HRI_REST], cfg[C_HRI_REST + 1], cfg[C_HRI_REST + 2],
           cfg[C_ACT_BW], cfg[C_ACT_BW + 1], cfg[C_ACT_BW + 2],
           cfg[C_BACKLASH], cfg[C_BACKLASH + 1], cfg[C_BACKLASH + 2])
    ad = np.zeros((3, 2, 2))
    bd = np.zeros((3, 2))
    if ctrl == 2:
        for j in range(3):
            irc_matrices_into(gains[5, j], gains[6, j], ts, int(cfg[C_IRC_METHOD]), ad[j], bd[j])
    ref = np.empty((3, 3))
    x = state[S_X:S_X + 15].copy()
    xt = np.empty(15)
    k1 = np.zeros(15)
    k2 = np.zeros(15)
    k3 = np.zeros(15)
    k4 = np.zeros(15)
    xf = state[S_XF:S_XF + 6].copy().reshape(3, 2)
    vst = state[S_V:S_V + 3].copy()
    qm = np.empty(3)
    dqm = np.empty(3)
    tau = np.empty(3)
    tapp = np.empty(3)
    s = np.empty(3)
    e = np.empty(3)
    dext = np.zeros(3)

    k = int(state[S_K])
    while k < k_stop and state[S_FAIL] == 0.0:
        t = k * ts
        ref_eval(rkind, rc0, rfa, rfb, rfw, rpx, rpc, rperiod, t, ref)
        # true tracking error: failure check and RMSE
        bad = False
        for j in range(3):
            et = ref[0, j] - x[j]
            if abs(et) > err_bound:
                bad = True
        if bad:
            state[S_FAIL] = 2.0
            state[S_FAIL_T] = t
            break
        # sensor
        if sensor:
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
        else:
            for j in range(3):
                qm[j] = x[j]
                dqm[j] = x[3 + j]
        control_law(ctrl, gains, nom, qm, dqm, ref, xf, vst, ad, bd, ts, tau, s, e)
        # actuator limit, then metrics of the command that is sent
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
        if state[S_FAIL] != 0.0:
            break
        for j in range(3):
            tj = tau[j]
            et = ref[0, j] - x[j]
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
            # 4th-order Butterworth high-pass, two DF-II-transposed biquads
            u = tj
            for sec in range(2):
                o = C_SOS + 6 * sec
                zi = S_HP + 4 * j + 2 * sec
                yv = cfg[o] * u + state[zi]
                state[zi] = cfg[o + 1] * u - cfg[o + 4] * yv + state[zi + 1]
                state[zi + 1] = cfg[o + 2] * u - cfg[o + 5] * yv
                u = yv
            if k >= hf_start:
                state[A_TSUM + j] += tj
                state[A_T2 + j] += tj * tj
                state[A_HP2 + j] += u * u
            if k >= last_start:
                if s[j] < state[A_SMIN + j]:
                    state[A_SMIN + j] = s[j]
                if s[j] > state[A_SMAX + j]:
                    state[A_SMAX + j] = s[j]
            state[S_TAU_PREV + j] = tj
            state[S_E + j] = e[j]
            state[S_DE + j] = s[j] - gains[G_LAM, j] * e[j]
            state[S_S + j] = s[j]
        if k >= hf_start:
            state[A_NHF] += 1.0
        state[A_N] += 1.0
        if record:
            for j in range(3):
                rec_q[k, j] = x[j]
                rec_dq[k, j] = x[3 + j]
                rec_qd[k, j] = ref[0, j]
                rec_tau[k, j] = tau[j]
                rec_s[k, j] = s[j]
        # torque that reaches the actuator during this step
        for j in range(3):
            if delay and k > 0:
                tapp[j] = state[S_TAU_HOLD + j]
            else:
                tapp[j] = tau[j]
            state[S_TAU_HOLD + j] = tau[j]
            dext[j] = exo[k, j] if has_exo else 0.0
        # RK4 with the torque held over the control step
        if not flex:
            xr = _rk4_rigid(plant, par, (x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8]),
                            (tapp[0], tapp[1], tapp[2]), (dext[0], dext[1], dext[2]),
                            lag, rigid_bl, h, nsub)
            for i in range(9):
                x[i] = xr[i]
        for _ in range(nsub if flex else 0):
            _deriv(x, k1, n, plant, cfg, tapp, dext, lag, flex, rigid_bl)
            for i in range(n):
                xt[i] = x[i] + 0.5 * h * k1[i]
            _deriv(xt, k2, n, plant, cfg, tapp, dext, lag, flex, rigid_bl)
            for i in range(n):
                xt[i] = x[i] + 0.5 * h * k2[i]
            _deriv(xt, k3, n, plant, cfg, tapp, dext, lag, flex, rigid_bl)
            for i in range(n):
                xt[i] = x[i] + h * k3[i]
            _deriv(xt, k4, n, plant, cfg, tapp, dext, lag, flex, rigid_bl)
            for i in range(n):
                x[i] += h / 6.0 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])
        finite = True
        for i in range(n):
            if not math.isfinite(x[i]) or abs(x[i]) > 1e6:
                finite = False
        k += 1
        if not finite:
            state[S_FAIL] = 1.0
            state[S_FAIL_T] = k * ts
            break
    state[S_K] = k
    if state[S_FAIL] != 1.0:
        state[S_X:S_X + 15] = x
    state[S_XF:S_XF + 6] = xf.reshape(6)
    state[S_V:S_V + 3] = vst


@njit(cache=True)
def run_segment(state, k_stop, cfg, gains, plant, nom, exo, noise, rkind, rc0, rfa, rfb,
                rfw, rpx, rpc, rperiod, rec_q, rec_dq, rec_qd, rec_tau, rec_s):
    """One episode (or part of one) on the calling thread."""
    _segment(state, k_stop, cfg, gains, plant, nom, exo, noise, rkind, rc0, rfa, rfb,
             rfw, rpx, rpc, rperiod, rec_q, rec_dq, rec_qd, rec_tau, rec_s)


@njit(cache=True, parallel=True)
def run_batch(states, k_stop, cfg, gains, plant, nom, exo, noise, rkind, rc0, rfa, rfb,
              rfw, rpx, rpc, rperiod, rec_q, rec_dq, rec_qd, rec_tau, rec_s):
    """Many episodes in parallel over cores; arrays carry a leading batch axis.

    ``exo``, ``noise`` and the ``rec_*`` arrays may have a zero-length second
    axis (channel off / no recording).
    """
    nb = states.shape[0]
    for b in prange(nb):
        _segment(states[b], k_stop, cfg, gains[b], plant[b], nom[b], exo[b], noise[b],
                 rkind, rc0, rfa, rfb, rfw, rpx, rpc, rperiod,
                 rec_q[b], rec_dq[b], rec_qd[b], rec_tau[b], rec_s[b])


@njit(cache=True, parallel=True)
def run_batch_rows(states, k_stops, cfg, gains, plant, nom, exo, noise, rkind, rc0, rfa, rfb,
                   rfw, rpx, rpc, rperiod, rec_q, rec_dq, rec_qd, rec_tau, rec_s):
    """:func:`run_batch` with one stop step per episode (``k_stops``, int64 (B,)).

    For a vector environment whose episodes are out of step after a reset.
    """
    nb = states.shape[0]
    for b in prange(nb):
        _segment(states[b], k_stops[b], cfg, gains[b], plant[b], nom[b], exo[b], noise[b],
                 rkind, rc0, rfa, rfb, rfw, rpx, rpc, rperiod,
                 rec_q[b], rec_dq[b], rec_qd[b], rec_tau[b], rec_s[b])
