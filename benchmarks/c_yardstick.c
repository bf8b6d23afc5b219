/* exo-gym scalar C yardstick: the closed loop of exo_gym/sim/kernel.py for smc_irc, in C99.
 * Not compiled on its own: benchmarks/c_yardstick.py (c_source) puts the #defines of the field
 * offsets and gain rows of this version of exo-gym (exo_gym/fields.py) in front of it. */

#include <math.h>

/* The arrays never alias (one state, read-only inputs): say so, as a C programmer would. */
#ifndef YARD_RESTRICT
#define YARD_RESTRICT restrict
#endif

/* M (upper triangle), h = C dq, G at one state from six trig calls (model.dyn_terms) */
static inline void dyn_terms(const double *YARD_RESTRICT p, double q1, double q2, double q3,
                             double dq1, double dq2, double dq3, double *o)
{
    const double th1 = q1 + p[P_HIP_OFFSET];
    const double s1 = sin(th1), c1 = cos(th1);
    const double s2 = sin(q2), c2 = cos(q2);
    const double s3 = sin(q3), c3 = cos(q3);
    const double c23 = c2 * c3 - s2 * s3;
    const double s23 = s2 * c3 + c2 * s3;
    const double c12 = c1 * c2 - s1 * s2;
    const double s12 = s1 * c2 + c1 * s2;
    const double c123 = c12 * c3 - s12 * s3;
    /* mass_terms_cs */
    const double a11 = p[P_A11], a22 = p[P_A22], a33 = p[P_A33];
    const double b12 = p[P_A12] * c2, b13 = p[P_A13] * c23, b23 = p[P_A23] * c3;
    o[5] = a33;
    o[4] = a33 + b23;
    o[3] = a22 + a33 + 2.0 * b23;
    o[2] = a33 + b23 + b13;
    o[1] = a22 + a33 + 2.0 * b23 + b12 + b13;
    o[0] = a11 + a22 + a33 + 2.0 * (b12 + b13 + b23);
    /* mass_partials_cs, bias_terms_cs */
    const double e12 = p[P_A12] * s2, e13 = p[P_A13] * s23, e23 = p[P_A23] * s3;
    const double x00 = -2.0 * (e12 + e13), x01 = -(e12 + e13), x02 = -e13;
    const double y00 = -2.0 * (e13 + e23), y01 = -e13 - 2.0 * e23, y02 = -e23 - e13;
    const double y11 = -2.0 * e23, y12 = -e23;
    const double n00 = x00 * dq2 + y00 * dq3;
    const double n01 = x01 * dq2 + y01 * dq3;
    const double n02 = x02 * dq2 + y02 * dq3;
    const double n11 = y11 * dq3;
    const double n12 = y12 * dq3;
    const double mdq0 = n00 * dq1 + n01 * dq2 + n02 * dq3;
    const double mdq1 = n01 * dq1 + n11 * dq2 + n12 * dq3;
    const double mdq2 = n02 * dq1 + n12 * dq2;
    const double qf2 = x00 * dq1 * dq1 + 2.0 * (x01 * dq1 * dq2 + x02 * dq1 * dq3);
    const double qf3 = (y00 * dq1 * dq1 + y11 * dq2 * dq2
                        + 2.0 * (y01 * dq1 * dq2 + y02 * dq1 * dq3 + y12 * dq2 * dq3));
    o[6] = mdq0;
    o[7] = mdq1 - 0.5 * qf2;
    o[8] = mdq2 - 0.5 * qf3;
    /* gravity_terms_cs */
    const double g3 = p[P_G3] * c123;
    const double g2 = p[P_G2] * c12 + g3;
    o[11] = g3;
    o[10] = g2;
    o[9] = p[P_G1] * c1 + g2;
}

/* viscous plus smoothed Coulomb friction (model.friction_terms) */
static inline void friction(const double *YARD_RESTRICT p, double dq1, double dq2, double dq3,
                            double *f)
{
    f[0] = p[P_FV] * dq1;
    f[1] = p[P_FV + 1] * dq2;
    f[2] = p[P_FV + 2] * dq3;
    if (p[P_FC] != 0.0 || p[P_FC + 1] != 0.0 || p[P_FC + 2] != 0.0) {
        const double eps = p[P_FC_EPS];
        f[0] += p[P_FC] * tanh(dq1 / eps);
        f[1] += p[P_FC + 1] * tanh(dq2 / eps);
        f[2] += p[P_FC + 2] * tanh(dq3 / eps);
    }
}

static inline double deadzone(double v, double width)
{
    if (v > width)
        return v - width;
    if (v < -width)
        return v + width;
    return 0.0;
}

/* rigid transmission (plant.rhs_rigid): d = dx/dt for x = (q, dq, tau_act) */
static inline void rhs_rigid(const double *YARD_RESTRICT p, const double *YARD_RESTRICT cfg,
                             const double *x, const double *tin, const double *dext,
                             int lag, int dead, double *d)
{
    double ta0, ta1, ta2;
    if (lag) {
        ta0 = x[6];
        ta1 = x[7];
        ta2 = x[8];
        d[6] = cfg[C_ACT_BW] * (tin[0] - ta0);
        d[7] = cfg[C_ACT_BW + 1] * (tin[1] - ta1);
        d[8] = cfg[C_ACT_BW + 2] * (tin[2] - ta2);
    } else {
        ta0 = tin[0];
        ta1 = tin[1];
        ta2 = tin[2];
        d[6] = d[7] = d[8] = 0.0;
    }
    if (dead) {
        ta0 = deadzone(ta0, cfg[C_BACKLASH]);
        ta1 = deadzone(ta1, cfg[C_BACKLASH + 1]);
        ta2 = deadzone(ta2, cfg[C_BACKLASH + 2]);
    }
    /* the wearer's passive torque and the exogenous torque (plant._links) */
    const double u0 = ta0 + dext[0] - cfg[C_HRI_K] * (x[0] - cfg[C_HRI_REST]) - cfg[C_HRI_B] * x[3];
    const double u1 = ta1 + dext[1] - cfg[C_HRI_K + 1] * (x[1] - cfg[C_HRI_REST + 1])
                      - cfg[C_HRI_B + 1] * x[4];
    const double u2 = ta2 + dext[2] - cfg[C_HRI_K + 2] * (x[2] - cfg[C_HRI_REST + 2])
                      - cfg[C_HRI_B + 2] * x[5];
    /* model.accel: ddq = M^-1 (u - C dq - G - F), model.solve_sym3 by cofactors */
    double t[12], f[3];
    dyn_terms(p, x[0], x[1], x[2], x[3], x[4], x[5], t);
    friction(p, x[3], x[4], x[5], f);
    const double m00 = t[0], m01 = t[1], m02 = t[2], m11 = t[3], m12 = t[4], m22 = t[5];
    const double b0 = u0 - t[6] - t[9] - f[0];
    const double b1 = u1 - t[7] - t[10] - f[1];
    const double b2 = u2 - t[8] - t[11] - f[2];
    const double c00 = m11 * m22 - m12 * m12;
    const double c01 = m02 * m12 - m01 * m22;
    const double c02 = m01 * m12 - m02 * m11;
    const double c11 = m00 * m22 - m02 * m02;
    const double c12 = m01 * m02 - m00 * m12;
    const double c22 = m00 * m11 - m01 * m01;
    const double det = m00 * c00 + m01 * c01 + m02 * c02;
    const double inv = 1.0 / det;
    d[0] = x[3];
    d[1] = x[4];
    d[2] = x[5];
    d[3] = (c00 * b0 + c01 * b1 + c02 * b2) * inv;
    d[4] = (c01 * b0 + c11 * b1 + c12 * b2) * inv;
    d[5] = (c02 * b0 + c12 * b1 + c22 * b2) * inv;
}

/* ref_eval, Fourier kind: q_d, dq_d, ddq_d into rf[0..2][j] */
static inline void ref_fourier(const double *YARD_RESTRICT c0, const double *YARD_RESTRICT fa,
                               const double *YARD_RESTRICT fb, const double *YARD_RESTRICT fw,
                               long nh, double t, double rf[3][3])
{
    double w1 = -1.0, s1 = 0.0, c1 = 1.0;
    for (int j = 0; j < 3; ++j) {
        if (fw[j] != w1) {   /* joints usually share the base frequency */
            w1 = fw[j];
            s1 = sin(w1 * t);
            c1 = cos(w1 * t);
        }
        double q = c0[j], dq = 0.0, ddq = 0.0, sn = s1, cs = c1;
        for (long h = 0; h < nh; ++h) {
            const double w = w1 * (double)(h + 1);
            const double a = fa[j * nh + h], b = fb[j * nh + h];
            q += a * sn + b * cs;
            dq += w * (a * cs - b * sn);
            ddq -= w * w * (a * sn + b * cs);
            const double sn2 = sn * c1 + cs * s1;   /* harmonic h + 2 by angle addition */
            cs = cs * c1 - sn * s1;
            sn = sn2;
        }
        rf[0][j] = q;
        rf[1][j] = dq;
        rf[2][j] = ddq;
    }
}

/* One episode of the smc_irc loop from control step state[S_K] to k_stop (kernel._segment). */
void exo_yard_run(double *YARD_RESTRICT state, long k_stop, const double *YARD_RESTRICT cfg,
                  const double *YARD_RESTRICT gains, const double *YARD_RESTRICT plant,
                  const double *YARD_RESTRICT nom, const double *YARD_RESTRICT exo, long n_exo,
                  const double *YARD_RESTRICT noise, long n_noise, const double *YARD_RESTRICT pre,
                  const double *YARD_RESTRICT c0, const double *YARD_RESTRICT fa,
                  const double *YARD_RESTRICT fb, const double *YARD_RESTRICT fw, long nh)
{
    const double ts = cfg[C_TS];
    const int nsub = (int)cfg[C_SUBSTEPS];
    const double h = ts / nsub;
    const int delay = cfg[C_DELAY] > 0.0;
    const int sensor = cfg[C_SENSOR] > 0.0;
    const double alpha = cfg[C_VEL_ALPHA];
    const int lag = cfg[C_ACT_BW] > 0.0 || cfg[C_ACT_BW + 1] > 0.0 || cfg[C_ACT_BW + 2] > 0.0;
    const int dead = cfg[C_BACKLASH] > 0.0 || cfg[C_BACKLASH + 1] > 0.0 || cfg[C_BACKLASH + 2] > 0.0;
    const int n = lag ? 9 : 6;   /* active part of the rigid plant's state */
    const int has_exo = n_exo > 0, has_noise = n_noise > 0;
    const double err_bound = cfg[C_ERR_BOUND], sat_steps = cfg[C_SAT_STEPS];
    const long hf_start = (long)cfg[C_HF_START], last_start = (long)cfg[C_LAST_START];
    const double *lam = gains + 3 * G_LAM, *kk = gains + 3 * G_K, *phi = gains + 3 * G_PHI;

    long k = (long)state[S_K];
    double cs[NCTRL_STATE];
    for (int i = 0; i < NCTRL_STATE; ++i)
        cs[i] = state[S_CTRL + i];
    double x[9], xn[9], xs[9], d1[9], d2[9], d3[9], d4[9];
    for (int i = 0; i < 9; ++i)
        x[i] = state[S_X + i];
    double rf[3][3], qm[3], dqm[3], tau[3], s[3], e[3], de[3], tapp[3], dext[3];
    int ok = 1;
    while (k < k_stop && state[S_FAIL] == 0.0) {
        const double t = (double)k * ts;
        ref_fourier(c0, fa, fb, fw, nh, t, rf);
        /* true tracking error: failure check */
        int bad = 0;
        for (int j = 0; j < 3; ++j)
            if (fabs(rf[0][j] - x[j]) > err_bound)
                bad = 1;
        if (bad) {
            state[S_FAIL] = 2.0;
            state[S_FAIL_T] = t;
            break;
        }
        /* sensor: what the controller sees */
        if (sensor) {
            for (int j = 0; j < 3; ++j) {
                double qj = x[j];
                if (has_noise)
                    qj += noise[3 * k + j];
                const double qs = cfg[C_QUANT + j];
                if (qs > 0.0)
                    qj = qs * floor(qj / qs + 0.5);
                if (k > 0)
                    state[S_DQ_EST + j] = (alpha * state[S_DQ_EST + j]
                                           + (1.0 - alpha) * (qj - state[S_QM_PREV + j]) / ts);
                state[S_QM_PREV + j] = qj;
                qm[j] = qj;
                dqm[j] = state[S_DQ_EST + j];
            }
        } else {
            for (int j = 0; j < 3; ++j) {
                qm[j] = x[j];
                dqm[j] = x[3 + j];
            }
        }
        /* control law: SMC equivalent term with the nominal model (common.smc_equivalent) ... */
        {
            const double e0 = rf[0][0] - qm[0], e1 = rf[0][1] - qm[1], e2 = rf[0][2] - qm[2];
            const double de0 = rf[1][0] - dqm[0], de1 = rf[1][1] - dqm[1], de2 = rf[1][2] - dqm[2];
            const double a0 = rf[2][0] + lam[0] * de0;
            const double a1 = rf[2][1] + lam[1] * de1;
            const double a2 = rf[2][2] + lam[2] * de2;
            double tn[12], f[3];
            dyn_terms(nom, qm[0], qm[1], qm[2], dqm[0], dqm[1], dqm[2], tn);
            friction(nom, dqm[0], dqm[1], dqm[2], f);
            tau[0] = tn[0] * a0 + tn[1] * a1 + tn[2] * a2 + tn[6] + tn[9] + f[0];
            tau[1] = tn[1] * a0 + tn[3] * a1 + tn[4] * a2 + tn[7] + tn[10] + f[1];
            tau[2] = tn[2] * a0 + tn[4] * a1 + tn[5] * a2 + tn[8] + tn[11] + f[2];
            e[0] = e0;
            e[1] = e1;
            e[2] = e2;
            s[0] = de0 + lam[0] * e0;
            s[1] = de1 + lam[1] * e1;
            s[2] = de2 + lam[2] * e2;
            for (int j = 0; j < 3; ++j)
                de[j] = s[j] - lam[j] * e[j];
        }
        /* ... plus the IRC-filtered switching term (smc_irc.irc_law) */
        for (int j = 0; j < 3; ++j) {
            double r = s[j] / phi[j];
            r = r > 1.0 ? 1.0 : (r < -1.0 ? -1.0 : r);
            const double w = kk[j] * r;
            const double y = cs[2 * j], dy = cs[2 * j + 1];
            tau[j] += y;
            const int o = 6 * j;
            cs[2 * j] = pre[o] * y + pre[o + 1] * dy + pre[o + 4] * w;
            cs[2 * j + 1] = pre[o + 2] * y + pre[o + 3] * dy + pre[o + 5] * w;
        }
        /* actuator limit, then metrics of the command that is sent */
        for (int j = 0; j < 3; ++j) {
            const double lim = cfg[C_TAU_MAX + j], raw = tau[j];
            if (raw > lim)
                tau[j] = lim;
            else if (raw < -lim)
                tau[j] = -lim;
            if (fabs(raw) > lim) {
                state[S_SATCNT + j] += 1.0;
                if (state[S_SATCNT + j] > sat_steps) {
                    state[S_FAIL] = 3.0;
                    state[S_FAIL_T] = t;
                }
            } else {
                state[S_SATCNT + j] = 0.0;
            }
            if (!isfinite(tau[j]) || fabs(tau[j]) > BLOWUP) {
                state[S_FAIL] = 1.0;
                state[S_FAIL_T] = t;
            }
        }
        if (state[S_FAIL] != 0.0)
            break;
        for (int j = 0; j < 3; ++j) {
            const double tj = tau[j], et = rf[0][j] - x[j];
            state[A_E2 + j] += et * et;
            if (fabs(et) > state[A_EMAX + j])
                state[A_EMAX + j] = fabs(et);
            if (fabs(tj) > state[A_TMAX + j])
                state[A_TMAX + j] = fabs(tj);
            double dtau = 0.0;
            if (k > 0)
                dtau = fabs(tj - state[S_TAU_PREV + j]);
            state[A_CI + j] += dtau;
            state[S_DTAU + j] = dtau;
            state[A_EN + j] += fabs(tj) * ts;
            /* 4th-order Butterworth high-pass, two DF-II-transposed biquads */
            double u = tj;
            for (int sec = 0; sec < 2; ++sec) {
                const int o = C_SOS + 6 * sec, zi = S_HP + 4 * j + 2 * sec;
                const double yv = cfg[o] * u + state[zi];
                state[zi] = cfg[o + 1] * u - cfg[o + 4] * yv + state[zi + 1];
                state[zi + 1] = cfg[o + 2] * u - cfg[o + 5] * yv;
                u = yv;
            }
            if (k >= hf_start) {
                const double dev = tj - state[A_TMEAN + j];
                state[A_TMEAN + j] += dev / (state[A_NHF] + 1.0);
                state[A_TM2 + j] += dev * (tj - state[A_TMEAN + j]);
                state[A_HP2 + j] += u * u;
            }
            if (k >= last_start) {
                if (s[j] < state[A_SMIN + j])
                    state[A_SMIN + j] = s[j];
                if (s[j] > state[A_SMAX + j])
                    state[A_SMAX + j] = s[j];
            }
            state[S_TAU_PREV + j] = tj;
            state[S_E + j] = e[j];
            state[S_DE + j] = de[j];
            state[S_S + j] = s[j];
        }
        if (k >= hf_start)
            state[A_NHF] += 1.0;
        state[A_N] += 1.0;
        /* torque that reaches the actuator during this step (one sample late with a delay) */
        for (int j = 0; j < 3; ++j) {
            tapp[j] = (delay && k > 0) ? state[S_TAU_HOLD + j] : tau[j];
            state[S_TAU_HOLD + j] = tau[j];
            dext[j] = has_exo ? exo[3 * k + j] : 0.0;
        }
        /* RK4 with the torque held over the control step (plant.rk4) */
        for (int i = 0; i < 9; ++i)
            xn[i] = x[i];
        for (int sub = 0; sub < nsub; ++sub) {
            const double hh = 0.5 * h, w = h / 6.0;
            rhs_rigid(plant, cfg, xn, tapp, dext, lag, dead, d1);
            for (int i = 0; i < 9; ++i)
                xs[i] = xn[i] + hh * d1[i];
            rhs_rigid(plant, cfg, xs, tapp, dext, lag, dead, d2);
            for (int i = 0; i < 9; ++i)
                xs[i] = xn[i] + hh * d2[i];
            rhs_rigid(plant, cfg, xs, tapp, dext, lag, dead, d3);
            for (int i = 0; i < 9; ++i)
                xs[i] = xn[i] + h * d3[i];
            rhs_rigid(plant, cfg, xs, tapp, dext, lag, dead, d4);
            for (int i = 0; i < 9; ++i)
                xn[i] = xn[i] + w * (d1[i] + 2.0 * (d2[i] + d3[i]) + d4[i]);
        }
        int finite = 1;
        for (int i = 0; i < n; ++i)
            if (!isfinite(xn[i]) || fabs(xn[i]) > BLOWUP)
                finite = 0;
        ++k;
        if (!finite) {
            ok = 0;
            state[S_FAIL] = 1.0;
            state[S_FAIL_T] = (double)k * ts;
            break;
        }
        for (int i = 0; i < 9; ++i)
            x[i] = xn[i];
    }
    state[S_K] = (double)k;
    if (ok)
        for (int i = 0; i < 9; ++i)
            state[S_X + i] = x[i];
    for (int i = 0; i < NCTRL_STATE; ++i)
        state[S_CTRL + i] = cs[i];
}
