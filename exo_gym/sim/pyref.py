"""Plain-Python closed-loop reference of the nominal loop (slow, for tests and the ``python``
section of ``exo-gym bench``).

Everything here is derived and written again on purpose, independently of the
compiled code: the inertia matrix is built as ``M = T^T M_abs T`` from numpy
matrices, ``C`` from Christoffel symbols of analytic ``dM/dq``, ``G`` as the
gradient of the potential energy, the references from their own formulas, and
the loop is a Python ``for`` over control steps with RK4 substeps.  Only the
discrete IRC filter matrices are taken from :func:`exo_gym.control.irc_matrices`
(their discretisation is tested against scipy separately).  Each controller's
plain-numpy law lives in its own module beside the compiled one
(:attr:`ControllerSpec.python_law`).

The step order is the kernel's (:func:`exo_gym.sim.kernel._segment`) for the
nominal scenario: reference at ``t = k Ts``, error-bound check, control law on
the true state, metric samples, RK4 over the step with the torque held.

Examples
--------
>>> out = simulate_python("smc", duration=0.1)
>>> out["q"].shape
(50, 3)
"""

from __future__ import annotations

import math

import numpy as np

from exo_gym.control.registry import get_controller, make_gains
from exo_gym.fields import BLOWUP
from exo_gym.physics.model import LegParams
from exo_gym.physics.reference import FourierGait, SineReference, TabulatedReference

__all__ = ["PyLeg", "py_reference", "simulate_python"]

_HIP_OFFSET = {"paper": 0.0, "anatomical": -0.5 * math.pi}
# theta = T q + offset: link i's absolute angle is the sum of the joint angles up to i
_T = np.tril(np.ones((3, 3)))


class PyLeg:
    """Numpy dynamics of the leg in absolute link angles, mapped to joint angles.

    Parameters
    ----------
    params : LegParams, optional
        Table 1 when omitted.
    convention : {"paper", "anatomical"}
    """

    def __init__(self, params: LegParams | None = None, convention: str = "paper") -> None:
        p = LegParams() if params is None else params
        if convention not in _HIP_OFFSET:
            raise ValueError(f"convention must be one of {sorted(_HIP_OFFSET)}, got {convention!r}")
        self.params = p
        self.offset = _HIP_OFFSET[convention]
        m = np.array([p.m1, p.m2, p.m3])
        length = np.array([p.l1, p.l2, p.l3])
        lc = np.array([p.lc1, p.lc2, p.lc3])
        inertia = np.array([p.I1, p.I2, p.I3])
        # Link i's centre of mass is sum_{j<i} l_j u_j + lc_i u_i, u_j the unit vector of link j.
        # KE = 1/2 sum_ij A_ij cos(theta_i - theta_j) w_i w_j with w = dtheta, where A_ij (i < j)
        # collects every mass beyond link j that moves with link i's full length.
        a = np.zeros((3, 3))
        for i in range(3):
            a[i, i] = inertia[i] + m[i] * lc[i] ** 2 + m[i + 1:].sum() * length[i] ** 2
            for j in range(i + 1, 3):
                a[i, j] = a[j, i] = length[i] * (m[j] * lc[j] + m[j + 1:].sum() * length[j])
        self.a = a
        # V = g sum_i P_i sin(theta_i), P_i the first moment of mass carried by link i
        self.first_moment = np.array([m[i] * lc[i] + m[i + 1:].sum() * length[i] for i in range(3)])
        self.g = p.g
        self.fv = np.array(p.fv)
        self.fc = np.array(p.fc)
        self.fc_eps = p.fc_eps

    def theta(self, q) -> np.ndarray:
        return _T @ np.asarray(q, dtype=float) + np.array([self.offset, self.offset, self.offset])

    def mass_matrix(self, q) -> np.ndarray:
        th = self.theta(q)
        m_abs = self.a * np.cos(th[:, None] - th[None, :])
        return _T.T @ m_abs @ _T

    def mass_partials(self, q) -> np.ndarray:
        """dM/dq_k stacked as (3, 3, 3), first index k, differentiated analytically."""
        th = self.theta(q)
        d_abs = -self.a * np.sin(th[:, None] - th[None, :])
        out = np.empty((3, 3, 3))
        for k in range(3):
            # d theta / d q_k = T[:, k]; d cos(th_i - th_j) = -sin(.) (dth_i - dth_j)
            dth = _T[:, k]
            dm_abs = d_abs * (dth[:, None] - dth[None, :])
            out[k] = _T.T @ dm_abs @ _T
        return out

    def coriolis_matrix(self, q, dq) -> np.ndarray:
        """C_kj = sum_i Gamma_kij dq_i with Gamma_kij = (d_i M_kj + d_j M_ki - d_k M_ij) / 2."""
        d = self.mass_partials(q)
        dq = np.asarray(dq, dtype=float)
        gamma = 0.5 * (np.transpose(d, (1, 2, 0)) + np.transpose(d, (1, 0, 2)) - d)  # [k, j, i]
        return gamma @ dq

    def gravity(self, q) -> np.ndarray:
        """G = dV/dq = T^T dV/dtheta."""
        th = self.theta(q)
        return _T.T @ (self.g * self.first_moment * np.cos(th))

    def friction(self, dq) -> np.ndarray:
        dq = np.asarray(dq, dtype=float)
        f = self.fv * dq
        if np.any(self.fc != 0.0):
            f = f + self.fc * np.tanh(dq / self.fc_eps)
        return f

    def accel(self, q, dq, tau) -> np.ndarray:
        rhs = tau - self.coriolis_matrix(q, dq) @ dq - self.gravity(q) - self.friction(dq)
        return np.linalg.solve(self.mass_matrix(q), rhs)


def _fourier_fn(coef_deg: np.ndarray, w: float, period: float):
    """theta(x) = theta0 + sum_h a_h sin(h w x) + b_h cos(h w x), x = 100 t / period, degrees."""
    coef = np.radians(np.asarray(coef_deg, dtype=float))
    c0, a, b = coef[:, 0], coef[:, 1::2], coef[:, 2::2]
    hw = w * np.arange(1, a.shape[1] + 1)
    rate = 100.0 / period

    def f(t: float):
        arg = hw * (rate * t)
        sn, cs = np.sin(arg), np.cos(arg)
        q = c0 + (a * sn + b * cs).sum(axis=1)
        dq = rate * (hw * (a * cs - b * sn)).sum(axis=1)
        ddq = -rate**2 * (hw**2 * (a * sn + b * cs)).sum(axis=1)
        return q, dq, ddq

    return f


def _sine_fn(amp_deg, freq_hz, offset_deg, phase_deg):
    amp, off, ph = np.radians(amp_deg), np.radians(offset_deg), np.radians(phase_deg)
    om = 2.0 * math.pi * np.asarray(freq_hz, dtype=float)

    def f(t: float):
        arg = om * t + ph
        return off + amp * np.sin(arg), amp * om * np.cos(arg), -amp * om**2 * np.sin(arg)

    return f


def py_reference(reference="fourier", gait_period: float = 2.0):
    """A function ``t -> (q_d, dq_d, ddq_d)`` (rad) for a reference name or object.

    Fourier and sine references are evaluated from their parameters by the
    formulas above; a tabulated one through scipy's own spline evaluation.
    """
    if isinstance(reference, str) and reference == "fourier":
        reference = FourierGait(gait_period=gait_period)
    elif isinstance(reference, str) and reference == "sine":
        reference = SineReference()
    if isinstance(reference, FourierGait):
        return _fourier_fn(reference.coefficients, reference.w, reference.gait_period)
    if isinstance(reference, SineReference):
        return _sine_fn(reference.amplitude_deg, reference.frequency_hz, reference.offset_deg,
                        reference.phase_deg)
    if isinstance(reference, TabulatedReference):
        spl, period = reference.spline, reference.gait_period

        def f(t: float):
            tt = t - period * math.floor(t / period)
            return spl(tt), spl(tt, 1), spl(tt, 2)

        return f
    raise ValueError(f"reference must be 'fourier', 'sine' or a Reference object, got {reference!r}")


def simulate_python(controller: str = "smc_irc", gains=None, duration: float = 10.0, dt: float = 0.002,
                    substeps: int = 4, gait_period: float = 2.0, reference="fourier", plant=None,
                    nominal=None, convention: str = "paper", initial_offset_deg=0.0,
                    irc_method: str = "zoh", error_bound_deg: float = 30.0,
                    joint_limits: dict | None = None) -> dict:
    """Simulate the nominal closed loop in plain Python.

    Parameters mirror :func:`exo_gym.sim.config` (nominal scenario only):
    ``gains`` is a gains object, a dict or ``None`` (Table 3); ``plant`` and
    ``nominal`` are :class:`LegParams` (``nominal`` defaults to ``plant``).
    ``joint_limits`` switches on the wearer's end stops with the keys ``lower_deg``,
    ``upper_deg``, ``stiffness``, ``damping``, ``margin_deg`` (3 values each but the margin;
    :class:`~exo_gym.sim.scenario.Scenario`'s ``rom_*`` fields), and adds ``rom_time_s`` and
    ``rom_peak_deg`` to the output.

    Returns
    -------
    dict
        ``t, q, dq, q_d, tau, s`` (arrays (steps, 3) at the control instants;
        ``tau`` the commanded torque), ``rmse_deg``, ``chattering_index``,
        ``control_energy`` (each (3,)), ``steps`` and ``failed``.
    """
    spec = get_controller(controller)
    if spec.python_law is None:
        raise ValueError(f"controller {controller} has no plain-Python law (ControllerSpec.python_law)")
    g_obj = make_gains(controller, gains)
    g = {name: g_obj.per_joint(name) for name in g_obj.names()}
    plant_p = LegParams() if plant is None else plant
    leg = PyLeg(plant_p, convention)
    nom = PyLeg(plant_p if nominal is None else nominal, convention)
    ref = py_reference(reference, gait_period)
    n = int(round(duration / dt))
    h = dt / substeps
    bound = math.radians(error_bound_deg)
    stops = _EndStops(joint_limits) if joint_limits is not None else None

    state: dict = spec.python_init(g, dt, irc_method) if spec.python_init is not None else {}

    qd0, dqd0, _ = ref(0.0)
    q = qd0 + np.radians(np.broadcast_to(np.asarray(initial_offset_deg, dtype=float), (3,)))
    dq = np.array(dqd0, dtype=float)
    rec = {key: np.zeros((n, 3)) for key in ("q", "dq", "q_d", "tau", "s")}
    failed = False
    k = 0
    for k in range(n):
        qd, dqd, ddqd = ref(k * dt)
        e = qd - q
        if np.any(np.abs(e) > bound):
            failed = True
            break
        if stops is not None and stops.past_margin(q, dt):
            failed = True
            break
        de = dqd - dq
        # a law without lam (computed torque) gets tau_eq = M^ ddq_d + C^ dq + G^ + F^ and the
        # step's M^, e, de in state["loop"]
        lam = g["lam"] if "lam" in g else np.zeros(3)
        s = de + lam * e
        m_nom = nom.mass_matrix(q)
        tau_eq = (m_nom @ (ddqd + lam * de) + nom.coriolis_matrix(q, dq) @ dq
                  + nom.gravity(q) + nom.friction(dq))
        state["loop"] = {"M": m_nom, "e": e, "de": de}
        tau = spec.python_law(g, tau_eq, s, dt, state)
        if "lam" not in g and "s" in state["loop"]:
            s = state["loop"]["s"]
        if not (np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= BLOWUP)):
            failed = True
            break
        for key, val in (("q", q), ("dq", dq), ("q_d", qd), ("tau", tau), ("s", s)):
            rec[key][k] = val
        def acc(qs, dqs, tau=tau):
            # the torque the links feel: the command, and the wearer's end stops if on
            return leg.accel(qs, dqs, tau if stops is None else tau + stops.torque(qs, dqs))

        for _ in range(substeps):  # RK4, torque held over the control step
            k1q, k1v = dq, acc(q, dq)
            k2q, k2v = dq + 0.5 * h * k1v, acc(q + 0.5 * h * k1q, dq + 0.5 * h * k1v)
            k3q, k3v = dq + 0.5 * h * k2v, acc(q + 0.5 * h * k2q, dq + 0.5 * h * k2v)
            k4q, k4v = dq + h * k3v, acc(q + h * k3q, dq + h * k3v)
            q = q + h / 6.0 * (k1q + 2.0 * (k2q + k3q) + k4q)
            dq = dq + h / 6.0 * (k1v + 2.0 * (k2v + k3v) + k4v)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))
                and np.all(np.abs(q) <= BLOWUP) and np.all(np.abs(dq) <= BLOWUP)):
            failed = True
            k += 1
            break
    else:
        k = n
    out = {key: val[:k] for key, val in rec.items()}
    out["t"] = np.arange(k) * dt
    e = out["q_d"] - out["q"]
    tau = out["tau"]
    out["rmse_deg"] = np.degrees(np.sqrt(np.mean(e * e, axis=0))) if k else np.zeros(3)
    out["chattering_index"] = np.abs(np.diff(tau, axis=0)).sum(axis=0)
    out["control_energy"] = np.abs(tau).sum(axis=0) * dt
    out["steps"] = k
    out["failed"] = failed
    if stops is not None:
        out["rom_time_s"] = stops.time
        out["rom_peak_deg"] = np.degrees(stops.peak)
    return out


class _EndStops:
    """The wearer's joint limits: a spring-damper beyond them that only pushes, and the time and
    the peak of the excursions sampled at the control instants."""

    def __init__(self, spec: dict) -> None:
        self.lo = np.radians(np.broadcast_to(np.asarray(spec["lower_deg"], dtype=float), (3,)))
        self.hi = np.radians(np.broadcast_to(np.asarray(spec["upper_deg"], dtype=float), (3,)))
        self.k = np.broadcast_to(np.asarray(spec["stiffness"], dtype=float), (3,))
        self.b = np.broadcast_to(np.asarray(spec["damping"], dtype=float), (3,))
        self.margin = math.radians(float(spec["margin_deg"]))
        self.time = np.zeros(3)
        self.peak = np.zeros(3)

    def torque(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        above = np.minimum(-self.k * (q - self.hi) - self.b * dq, 0.0)
        below = np.maximum(self.k * (self.lo - q) - self.b * dq, 0.0)
        return np.where(q > self.hi, above, np.where(q < self.lo, below, 0.0))

    def past_margin(self, q: np.ndarray, dt: float) -> bool:
        excursion = np.maximum(np.maximum(q - self.hi, self.lo - q), 0.0)
        self.time += np.where(excursion > 0.0, dt, 0.0)
        self.peak = np.maximum(self.peak, excursion)
        return bool(np.any(excursion > self.margin))
