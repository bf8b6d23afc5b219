"""Planar 3-DOF leg (thigh, shank, foot): parameters, M, C, G, F and energy.

The model is derived by Lagrange from Table 1 of Hamza et al. (2026) rather than
copied from the printed matrices, which contain typos (see README, "Model").

Conventions
-----------
* Relative joint angles ``q = (hip, knee, ankle)`` in rad.
* Link ``i`` has the absolute angle ``theta_i = q_1 + ... + q_i + hip_offset``
  from the horizontal; gravity acts along -y.  ``convention="paper"`` uses
  ``hip_offset = 0`` (a leg hanging at rest has ``q1 = -pi/2``);
  ``convention="anatomical"`` measures the hip angle from the downward
  vertical (``hip_offset = -pi/2``, a hanging leg has ``q1 = 0``).
* ``I_i`` is link ``i``'s inertia about its own centre of mass.

Every physics function below is compiled with numba and works on a packed
parameter vector (:func:`pack`), so that the closed-loop kernel and the Python
API evaluate literally the same code.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

import numpy as np
from numba import njit

from exo_gym._jit import FASTMATH
from exo_gym.physics.vecmath import sincos as vsincos
from exo_gym.physics.vecmath import tanh as vtanh

__all__ = ["LegParams", "LegModel", "pack", "NPAR", "JOINTS", "JOINT_LABELS"]

#: The joints, in the order of every per-joint array; their names in tables and figures.
JOINTS = ("hip", "knee", "ankle")
JOINT_LABELS = ("Hip", "Knee", "Ankle")

# Index layout of the packed parameter vector used by the compiled code.
P_M1, P_M2, P_M3 = 0, 1, 2
P_L1, P_L2, P_L3 = 3, 4, 5
P_LC1, P_LC2, P_LC3 = 6, 7, 8
P_I1, P_I2, P_I3 = 9, 10, 11
P_G = 12
P_HIP_OFFSET = 13
P_FV = 14  # 14, 15, 16: viscous friction (Nm s/rad)
P_FC = 17  # 17, 18, 19: Coulomb friction (Nm)
P_FC_EPS = 20  # velocity scale of the smooth Coulomb term tanh(dq / eps)
# derived inertia coefficients (see _mass_terms)
P_A11, P_A22, P_A33, P_A12, P_A13, P_A23 = 21, 22, 23, 24, 25, 26
# derived gravity coefficients g * (first moments of mass)
P_G1, P_G2, P_G3 = 27, 28, 29
NPAR = 30

CONVENTIONS = {"paper": 0.0, "anatomical": -0.5 * math.pi}


@dataclass(frozen=True)
class LegParams:
    """Physical parameters of the leg (defaults: Table 1 of the paper).

    Parameters
    ----------
    m1, m2, m3 : float
        Thigh, shank and foot masses (kg).
    l1, l2, l3 : float
        Link lengths (m).  ``l3`` does not enter the dynamics (the foot is the
        last link) but is kept for kinematics and payload placement.
    lc1, lc2, lc3 : float
        Distance from each link's proximal joint to its centre of mass (m).
    I1, I2, I3 : float
        Inertia of each link about its own centre of mass (kg m^2).
    g : float
        Gravitational acceleration (m/s^2).
    fv : tuple of 3 float
        Viscous friction per joint (Nm s/rad).  The paper names F_v but gives
        no value; the default is zero.
    fc : tuple of 3 float
        Coulomb friction per joint (Nm), smoothed as ``fc * tanh(dq / fc_eps)``.
        Default zero.
    fc_eps : float
        Velocity scale of the smoothed Coulomb term (rad/s).

    Every mass, length, inertia and ``g`` must be finite and > 0; friction
    values must be finite and >= 0.  Anything else raises ``ValueError``
    naming the field.
    """

    m1: float = 2.8
    m2: float = 1.17
    m3: float = 0.6
    l1: float = 0.3
    l2: float = 0.2
    l3: float = 0.08
    lc1: float = 0.15
    lc2: float = 0.1
    lc3: float = 0.04
    I1: float = 0.092
    I2: float = 0.085
    I3: float = 0.062
    g: float = 9.81
    fv: tuple = (0.0, 0.0, 0.0)
    fc: tuple = (0.0, 0.0, 0.0)
    fc_eps: float = 0.01

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            items = value if isinstance(value, (list, tuple)) else [value]
            if any(isinstance(v, (bool, np.bool_, str, bytes)) for v in items):    # True would run as 1
                what = "a number or 3 numbers" if f.name in ("fv", "fc") else "a number"
                raise ValueError(f"LegParams.{f.name} must be {what}, got {value!r}")
            if f.name in ("fv", "fc"):
                try:
                    arr = np.broadcast_to(np.asarray(value, dtype=float), (3,))
                except (TypeError, ValueError):
                    raise ValueError(f"LegParams.{f.name} must be a number or 3 numbers, "
                                     f"got {value!r}") from None
                if not np.all(np.isfinite(arr)) or np.any(arr < 0):
                    raise ValueError(f"LegParams.{f.name} must be finite and >= 0 per joint, got {value!r}")
                object.__setattr__(self, f.name, tuple(float(v) for v in arr))
                continue
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"LegParams.{f.name} must be a number, got {value!r}") from None
            if not math.isfinite(v) or v <= 0:
                raise ValueError(f"LegParams.{f.name} must be finite and > 0, got {value!r}")
            object.__setattr__(self, f.name, v)

    def replace(self, **changes) -> LegParams:
        """Return a copy with some fields changed (validated)."""
        return replace(self, **changes)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["fv"] = list(self.fv)
        d["fc"] = list(self.fc)
        return d

    def with_payload(self, mass: float, distance: float | None = None, link: int = 3) -> LegParams:
        """Add a point mass to a link (default: the foot at its far end).

        The payload is folded into the link's mass, centre of mass and inertia
        about the new centre of mass (parallel-axis theorem), so the model
        structure is unchanged.
        """
        if not (math.isfinite(mass) and mass >= 0):
            raise ValueError(f"payload mass must be finite and >= 0, got {mass!r}")
        if link not in (1, 2, 3):
            raise ValueError(f"payload link must be 1, 2 or 3, got {link!r}")
        if mass == 0:
            return self
        m = getattr(self, f"m{link}")
        lc = getattr(self, f"lc{link}")
        inertia = getattr(self, f"I{link}")
        d = getattr(self, f"l{link}") if distance is None else float(distance)
        m_new = m + mass
        lc_new = (m * lc + mass * d) / m_new
        i_new = inertia + m * (lc - lc_new) ** 2 + mass * (d - lc_new) ** 2
        return self.replace(**{f"m{link}": m_new, f"lc{link}": lc_new, f"I{link}": i_new})


def pack(params: LegParams, convention: str = "paper") -> np.ndarray:
    """Pack parameters into the flat vector the compiled functions use."""
    if convention not in CONVENTIONS:
        raise ValueError(f"convention must be one of {sorted(CONVENTIONS)}, got {convention!r}")
    p = np.zeros(NPAR)
    m1, m2, m3 = params.m1, params.m2, params.m3
    l1, l2 = params.l1, params.l2
    lc1, lc2, lc3 = params.lc1, params.lc2, params.lc3
    p[P_M1:P_M3 + 1] = m1, m2, m3
    p[P_L1:P_L3 + 1] = l1, l2, params.l3
    p[P_LC1:P_LC3 + 1] = lc1, lc2, lc3
    p[P_I1:P_I3 + 1] = params.I1, params.I2, params.I3
    p[P_G] = params.g
    p[P_HIP_OFFSET] = CONVENTIONS[convention]
    p[P_FV:P_FV + 3] = params.fv
    p[P_FC:P_FC + 3] = params.fc
    p[P_FC_EPS] = params.fc_eps
    # M_abs[i][j] = a_ij cos(theta_i - theta_j) in absolute link angles
    p[P_A11] = params.I1 + m1 * lc1**2 + (m2 + m3) * l1**2
    p[P_A22] = params.I2 + m2 * lc2**2 + m3 * l2**2
    p[P_A33] = params.I3 + m3 * lc3**2
    p[P_A12] = (m2 * lc2 + m3 * l2) * l1
    p[P_A13] = m3 * lc3 * l1
    p[P_A23] = m3 * lc3 * l2
    p[P_G1] = params.g * (m1 * lc1 + (m2 + m3) * l1)
    p[P_G2] = params.g * (m2 * lc2 + m3 * l2)
    p[P_G3] = params.g * m3 * lc3
    return p


# ---------------------------------------------------------------------------
# Compiled physics (scalar form: no allocation, so the kernel can inline it)
# ---------------------------------------------------------------------------


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def mass_terms_cs(p, c2, c3, c23):
    """Upper triangle (M00, M01, M02, M11, M12, M22) of M(q) in relative angles.

    M = T^T M_abs T with T the lower-triangular matrix of ones and
    M_abs[i][j] = a_ij cos(theta_i - theta_j); M depends on q2 and q3 only.
    Takes cos(q2), cos(q3), cos(q2 + q3).
    """
    a11, a22, a33 = p[P_A11], p[P_A22], p[P_A33]
    b12 = p[P_A12] * c2
    b13 = p[P_A13] * c23
    b23 = p[P_A23] * c3
    m22 = a33
    m12 = a33 + b23
    m11 = a22 + a33 + 2.0 * b23
    m02 = a33 + b23 + b13
    m01 = a22 + a33 + 2.0 * b23 + b12 + b13
    m00 = a11 + a22 + a33 + 2.0 * (b12 + b13 + b23)
    return m00, m01, m02, m11, m12, m22


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def mass_partials_cs(p, s2, s3, s23):
    """The non-zero upper-triangle entries of dM/dq2 (x00, x01, x02) and of dM/dq3
    (y00, y01, y02, y11, y12); dM/dq1 = 0.  Takes sin(q2), sin(q3), sin(q2 + q3)."""
    e12 = p[P_A12] * s2
    e13 = p[P_A13] * s23
    e23 = p[P_A23] * s3
    return (-2.0 * (e12 + e13), -(e12 + e13), -e13,
            -2.0 * (e13 + e23), -e13 - 2.0 * e23, -e23 - e13, -2.0 * e23, -e23)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def bias_terms_cs(p, s2, s3, s23, dq1, dq2, dq3):
    """h = C(q, dq) dq, with C from Christoffel symbols of the first kind.

    h_k = sum_ij (d_i M_kj - 1/2 d_k M_ij) dq_i dq_j; only d/dq2 and d/dq3
    of M are non-zero.  Takes sin(q2), sin(q3), sin(q2 + q3).
    """
    x00, x01, x02, y00, y01, y02, y11, y12 = mass_partials_cs(p, s2, s3, s23)
    # Mdot = dM/dq2 dq2 + dM/dq3 dq3
    n00 = x00 * dq2 + y00 * dq3
    n01 = x01 * dq2 + y01 * dq3
    n02 = x02 * dq2 + y02 * dq3
    n11 = y11 * dq3
    n12 = y12 * dq3
    mdq0 = n00 * dq1 + n01 * dq2 + n02 * dq3
    mdq1 = n01 * dq1 + n11 * dq2 + n12 * dq3
    mdq2 = n02 * dq1 + n12 * dq2
    # quadratic forms dq^T (dM/dq_k) dq
    qf2 = x00 * dq1 * dq1 + 2.0 * (x01 * dq1 * dq2 + x02 * dq1 * dq3)
    qf3 = (y00 * dq1 * dq1 + y11 * dq2 * dq2
           + 2.0 * (y01 * dq1 * dq2 + y02 * dq1 * dq3 + y12 * dq2 * dq3))
    return mdq0, mdq1 - 0.5 * qf2, mdq2 - 0.5 * qf3


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def gravity_terms_cs(p, c1, c12, c123):
    """G(q) = dV/dq from cos of the absolute link angles (from the horizontal)."""
    g3 = p[P_G3] * c123
    g2 = p[P_G2] * c12 + g3
    g1 = p[P_G1] * c1 + g2
    return g1, g2, g3


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def mass_terms(p, q2, q3):
    """Upper triangle of M(q) from the angles (see :func:`mass_terms_cs`)."""
    return mass_terms_cs(p, math.cos(q2), math.cos(q3), math.cos(q2 + q3))


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def bias_terms(p, q2, q3, dq1, dq2, dq3):
    """h = C(q, dq) dq from the angles (see :func:`bias_terms_cs`)."""
    return bias_terms_cs(p, math.sin(q2), math.sin(q3), math.sin(q2 + q3), dq1, dq2, dq3)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def gravity_terms(p, q1, q2, q3):
    """G(q) = dV/dq with link angles measured from the horizontal."""
    t1 = q1 + p[P_HIP_OFFSET]
    return gravity_terms_cs(p, math.cos(t1), math.cos(t1 + q2), math.cos(t1 + q2 + q3))


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def friction_terms(p, dq1, dq2, dq3, vec=False):
    """Viscous plus smoothed Coulomb friction torque F(dq); ``vec``: the vectorisable tanh
    (:mod:`exo_gym.physics.vecmath`, for the SIMD batch kernel) instead of libm's."""
    f1 = p[P_FV] * dq1
    f2 = p[P_FV + 1] * dq2
    f3 = p[P_FV + 2] * dq3
    if p[P_FC] != 0.0 or p[P_FC + 1] != 0.0 or p[P_FC + 2] != 0.0:
        eps = p[P_FC_EPS]
        if vec:
            f1 += p[P_FC] * vtanh(dq1 / eps)
            f2 += p[P_FC + 1] * vtanh(dq2 / eps)
            f3 += p[P_FC + 2] * vtanh(dq3 / eps)
        else:
            f1 += p[P_FC] * math.tanh(dq1 / eps)
            f2 += p[P_FC + 1] * math.tanh(dq2 / eps)
            f3 += p[P_FC + 2] * math.tanh(dq3 / eps)
    return f1, f2, f3


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def solve_sym3(m00, m01, m02, m11, m12, m22, b0, b1, b2):
    """Solve M x = b for symmetric positive definite 3x3 M (cofactors)."""
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    c11 = m00 * m22 - m02 * m02
    c12 = m01 * m02 - m00 * m12
    c22 = m00 * m11 - m01 * m01
    det = m00 * c00 + m01 * c01 + m02 * c02
    inv = 1.0 / det
    x0 = (c00 * b0 + c01 * b1 + c02 * b2) * inv
    x1 = (c01 * b0 + c11 * b1 + c12 * b2) * inv
    x2 = (c02 * b0 + c12 * b1 + c22 * b2) * inv
    return x0, x1, x2


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def dyn_terms(p, q1, q2, q3, dq1, dq2, dq3, vec=False):
    """M (upper triangle), h = C dq and G at one state, from six trig calls.

    The rest of the trigonometry follows by angle addition; the controller's
    equivalent term and the plant's forward dynamics both use this.  ``vec``: the
    vectorisable sin/cos of :mod:`exo_gym.physics.vecmath` (the SIMD batch kernel's, within
    an ulp of libm's) instead of libm's.
    """
    th1 = q1 + p[P_HIP_OFFSET]
    if vec:
        s1, c1 = vsincos(th1)
        s2, c2 = vsincos(q2)
        s3, c3 = vsincos(q3)
    else:
        s1, c1 = math.sin(th1), math.cos(th1)
        s2, c2 = math.sin(q2), math.cos(q2)
        s3, c3 = math.sin(q3), math.cos(q3)
    c23 = c2 * c3 - s2 * s3
    s23 = s2 * c3 + c2 * s3
    c12 = c1 * c2 - s1 * s2
    s12 = s1 * c2 + c1 * s2
    c123 = c12 * c3 - s12 * s3
    m00, m01, m02, m11, m12, m22 = mass_terms_cs(p, c2, c3, c23)
    h1, h2, h3 = bias_terms_cs(p, s2, s3, s23, dq1, dq2, dq3)
    g1, g2, g3 = gravity_terms_cs(p, c1, c12, c123)
    return m00, m01, m02, m11, m12, m22, h1, h2, h3, g1, g2, g3


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True, _nrt=False)
def accel(p, q1, q2, q3, dq1, dq2, dq3, u1, u2, u3, vec=False):
    """Forward dynamics: ddq = M^-1 (u - C dq - G - F) (``vec``: see :func:`dyn_terms`)."""
    m00, m01, m02, m11, m12, m22, h1, h2, h3, g1, g2, g3 = dyn_terms(p, q1, q2, q3, dq1, dq2, dq3, vec)
    f1, f2, f3 = friction_terms(p, dq1, dq2, dq3, vec)
    return solve_sym3(m00, m01, m02, m11, m12, m22,
                      u1 - h1 - g1 - f1, u2 - h2 - g2 - f2, u3 - h3 - g3 - f3)


@njit(cache=True, fastmath=False)
def _mass_matrix(p, q):
    m00, m01, m02, m11, m12, m22 = mass_terms(p, q[1], q[2])
    out = np.empty((3, 3))
    out[0, 0], out[0, 1], out[0, 2] = m00, m01, m02
    out[1, 0], out[1, 1], out[1, 2] = m01, m11, m12
    out[2, 0], out[2, 1], out[2, 2] = m02, m12, m22
    return out


@njit(cache=True, fastmath=False)
def _mass_matrix_partials(p, q):
    """dM/dq_i as a (3, 3, 3) array indexed [i, row, col]."""
    x00, x01, x02, y00, y01, y02, y11, y12 = mass_partials_cs(
        p, math.sin(q[1]), math.sin(q[2]), math.sin(q[1] + q[2]))
    d = np.zeros((3, 3, 3))
    d[1, 0, 0] = x00
    d[1, 0, 1] = d[1, 1, 0] = x01
    d[1, 0, 2] = d[1, 2, 0] = x02
    d[2, 0, 0] = y00
    d[2, 0, 1] = d[2, 1, 0] = y01
    d[2, 0, 2] = d[2, 2, 0] = y02
    d[2, 1, 1] = y11
    d[2, 1, 2] = d[2, 2, 1] = y12
    return d


@njit(cache=True, fastmath=False)
def _coriolis_matrix(p, q, dq):
    """C_kj = sum_i Gamma_kij dq_i, Gamma_kij = (d_i M_kj + d_j M_ki - d_k M_ij) / 2."""
    d = _mass_matrix_partials(p, q)
    c = np.zeros((3, 3))
    for k in range(3):
        for j in range(3):
            acc = 0.0
            for i in range(3):
                acc += 0.5 * (d[i, k, j] + d[j, k, i] - d[k, i, j]) * dq[i]
            c[k, j] = acc
    return c


class LegModel:
    """Rigid-body dynamics ``M(q) ddq + C(q, dq) dq + G(q) + F(dq) = tau``.

    Parameters
    ----------
    params : LegParams, optional
        Physical parameters; Table 1 when omitted.
    convention : {"paper", "anatomical"}
        Zero of the hip angle: from the horizontal (the paper's) or from the
        downward vertical.

    Examples
    --------
    >>> model = LegModel()
    >>> model.mass_matrix([0.1, 0.2, 0.3]).shape
    (3, 3)
    """

    def __init__(self, params: LegParams | None = None, convention: str = "paper") -> None:
        self.params = LegParams() if params is None else params
        if not isinstance(self.params, LegParams):
            raise ValueError(f"params must be a LegParams, got {type(params).__name__}")
        self.convention = convention
        self.packed = pack(self.params, convention)

    def __repr__(self) -> str:
        return f"LegModel(params={self.params!r}, convention={self.convention!r})"

    @staticmethod
    def _vec(x, name: str) -> np.ndarray:
        a = np.asarray(x, dtype=float)
        if a.shape != (3,):
            raise ValueError(f"{name} must have shape (3,), got {a.shape}")
        return a

    def mass_matrix(self, q) -> np.ndarray:
        """Inertia matrix M(q), symmetric positive definite, shape (3, 3)."""
        return _mass_matrix(self.packed, self._vec(q, "q"))

    def mass_matrix_partials(self, q) -> np.ndarray:
        """dM/dq_i stacked as shape (3, 3, 3), first index i."""
        return _mass_matrix_partials(self.packed, self._vec(q, "q"))

    def coriolis_matrix(self, q, dq) -> np.ndarray:
        """Coriolis/centrifugal matrix C(q, dq) (Christoffel symbols, first kind)."""
        return _coriolis_matrix(self.packed, self._vec(q, "q"), self._vec(dq, "dq"))

    def gravity(self, q) -> np.ndarray:
        """Gravity torque G(q) = dV/dq, shape (3,)."""
        q = self._vec(q, "q")
        return np.array(gravity_terms(self.packed, q[0], q[1], q[2]))

    def friction(self, dq) -> np.ndarray:
        """Friction torque F(dq) = fv dq + fc tanh(dq / fc_eps), shape (3,)."""
        dq = self._vec(dq, "dq")
        return np.array(friction_terms(self.packed, dq[0], dq[1], dq[2]))

    def forward_dynamics(self, q, dq, tau) -> np.ndarray:
        """Joint accelerations for torque ``tau``."""
        q = self._vec(q, "q")
        dq = self._vec(dq, "dq")
        tau = self._vec(tau, "tau")
        return np.array(accel(self.packed, q[0], q[1], q[2], dq[0], dq[1], dq[2],
                              tau[0], tau[1], tau[2]))

    def inverse_dynamics(self, q, dq, ddq) -> np.ndarray:
        """Torque that produces ``ddq``: M ddq + C dq + G + F."""
        q = self._vec(q, "q")
        dq = self._vec(dq, "dq")
        return (self.mass_matrix(q) @ self._vec(ddq, "ddq") + self.coriolis_matrix(q, dq) @ dq
                + self.gravity(q) + self.friction(dq))

    # Energy is computed from link kinematics, independently of M and G, so
    # that tests can check M and G against it.
    def link_angles(self, q) -> np.ndarray:
        q = self._vec(q, "q")
        return np.cumsum(q) + self.packed[P_HIP_OFFSET]

    def com_positions(self, q) -> np.ndarray:
        """Centre-of-mass positions of the three links, shape (3, 2)."""
        p = self.params
        th = self.link_angles(q)
        u = np.stack([np.cos(th), np.sin(th)], axis=1)
        return np.array([p.lc1 * u[0],
                         p.l1 * u[0] + p.lc2 * u[1],
                         p.l1 * u[0] + p.l2 * u[1] + p.lc3 * u[2]])

    def kinetic_energy(self, q, dq) -> float:
        p = self.params
        th = self.link_angles(q)
        w = np.cumsum(self._vec(dq, "dq"))
        du = np.stack([-np.sin(th), np.cos(th)], axis=1) * w[:, None]
        v = np.array([p.lc1 * du[0], p.l1 * du[0] + p.lc2 * du[1],
                      p.l1 * du[0] + p.l2 * du[1] + p.lc3 * du[2]])
        m = np.array([p.m1, p.m2, p.m3])
        inertia = np.array([p.I1, p.I2, p.I3])
        return float(0.5 * np.sum(m * np.sum(v * v, axis=1)) + 0.5 * np.sum(inertia * w * w))

    def potential_energy(self, q) -> float:
        p = self.params
        y = self.com_positions(q)[:, 1]
        return float(p.g * (p.m1 * y[0] + p.m2 * y[1] + p.m3 * y[2]))

    def energy(self, q, dq) -> float:
        """Total mechanical energy (J): kinetic plus gravitational potential."""
        return self.kinetic_energy(q, dq) + self.potential_energy(q)
