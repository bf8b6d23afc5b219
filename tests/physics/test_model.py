"""Physics of the leg model: structure of M and C, energy, Lagrange's equations, parameters."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from exo_gym.physics.model import LegModel, LegParams, bias_terms, dyn_terms
from exo_gym.sim.pyref import PyLeg

FRICTION = LegParams(fv=(0.3, 0.2, 0.1), fc=(0.5, 0.3, 0.2))


def random_states(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-math.pi, math.pi, (n, 3))
    dq = rng.uniform(-6.0, 6.0, (n, 3))
    return q, dq, rng


def test_mass_matrix_symmetric_positive_definite():
    model = LegModel()
    q, _, _ = random_states(500)
    for qi in q:
        m = model.mass_matrix(qi)
        assert np.array_equal(m, m.T)
        assert np.linalg.eigvalsh(m).min() > 1e-3


def test_mass_matrix_independent_of_hip_angle():
    model = LegModel()
    q, _, rng = random_states(50)
    for qi in q:
        shifted = qi + np.array([rng.uniform(-3, 3), 0.0, 0.0])
        np.testing.assert_allclose(model.mass_matrix(shifted), model.mass_matrix(qi), rtol=0, atol=1e-14)


def test_matrices_equal_independent_numpy_derivation():
    """The compiled M, C, G against pyref's M = T^T M_abs T build (own a_ij, own dM/dq)."""
    model, ref = LegModel(FRICTION), PyLeg(FRICTION)
    q, dq, _ = random_states(200, seed=1)
    for qi, dqi in zip(q, dq, strict=True):
        np.testing.assert_allclose(model.mass_matrix(qi), ref.mass_matrix(qi), rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(model.coriolis_matrix(qi, dqi), ref.coriolis_matrix(qi, dqi),
                                   rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(model.gravity(qi), ref.gravity(qi), rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(model.friction(dqi), ref.friction(dqi), rtol=1e-13, atol=1e-14)


def test_mdot_minus_2c_skew_symmetric():
    model = LegModel()
    q, dq, rng = random_states(200, seed=2)
    h = 1e-6
    for qi, dqi in zip(q, dq, strict=True):
        mdot = (model.mass_matrix(qi + h * dqi) - model.mass_matrix(qi - h * dqi)) / (2 * h)
        c = model.coriolis_matrix(qi, dqi)
        n = mdot - 2.0 * c
        scale = np.abs(mdot).max() + np.abs(c).max()
        np.testing.assert_allclose(n + n.T, 0.0, atol=1e-7 * scale)
        # equivalently Mdot = C + C^T, and x^T N x = 0 for any x
        np.testing.assert_allclose(mdot, c + c.T, atol=1e-7 * scale)
        x = rng.normal(size=3)
        assert abs(x @ n @ x) < 1e-7 * scale * (x @ x)


def test_coriolis_times_dq_equals_kernel_bias_term():
    model = LegModel(FRICTION)
    p = model.packed
    q, dq, _ = random_states(200, seed=3)
    for qi, dqi in zip(q, dq, strict=True):
        cdq = model.coriolis_matrix(qi, dqi) @ dqi
        h = np.array(bias_terms(p, qi[1], qi[2], *dqi))
        np.testing.assert_allclose(h, cdq, rtol=1e-12, atol=1e-12)
        terms = dyn_terms(p, *qi, *dqi)
        m = model.mass_matrix(qi)
        np.testing.assert_allclose(terms[:6], m[np.triu_indices(3)], rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(terms[6:9], cdq, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(terms[9:], model.gravity(qi), rtol=1e-13, atol=1e-12)


def test_gravity_is_gradient_of_potential_energy():
    model = LegModel()
    q, _, _ = random_states(200, seed=4)
    h = 1e-6
    for qi in q:
        grad = np.array([(model.potential_energy(qi + h * e) - model.potential_energy(qi - h * e)) / (2 * h)
                         for e in np.eye(3)])
        np.testing.assert_allclose(model.gravity(qi), grad, rtol=0, atol=1e-7)


def test_mass_matrix_is_hessian_of_kinetic_energy():
    model = LegModel()
    q, dq, _ = random_states(100, seed=5)
    h = 1e-2  # the kinetic energy is quadratic in dq: central differences are exact up to rounding
    eye = np.eye(3)
    for qi, dqi in zip(q, dq, strict=True):
        hess = np.empty((3, 3))
        for i in range(3):
            for j in range(3):
                ke = [model.kinetic_energy(qi, dqi + h * (si * eye[i] + sj * eye[j]))
                      for si, sj in ((1, 1), (1, -1), (-1, 1), (-1, -1))]
                hess[i, j] = (ke[0] - ke[1] - ke[2] + ke[3]) / (4 * h * h)
        np.testing.assert_allclose(hess, model.mass_matrix(qi), rtol=0, atol=1e-9)
        assert model.kinetic_energy(qi, dqi) == pytest.approx(0.5 * dqi @ model.mass_matrix(qi) @ dqi,
                                                              rel=1e-12)


def test_inverse_dynamics_satisfies_euler_lagrange_equations():
    """tau = d/dt dT/ddq - dT/dq + dV/dq, all by finite differences of the energy functions."""
    model = LegModel()
    q, dq, rng = random_states(40, seed=6)
    eye = np.eye(3)
    hv, hq, ht = 1e-3, 1e-6, 1e-5

    def momentum(qq, vv):
        return np.array([(model.kinetic_energy(qq, vv + hv * e) - model.kinetic_energy(qq, vv - hv * e))
                         / (2 * hv) for e in eye])

    for qi, dqi in zip(q, dq, strict=True):
        ddq = rng.uniform(-20, 20, 3)
        dp_dt = (momentum(qi + ht * dqi + 0.5 * ht**2 * ddq, dqi + ht * ddq)
                 - momentum(qi - ht * dqi + 0.5 * ht**2 * ddq, dqi - ht * ddq)) / (2 * ht)
        dl_dq = np.array([(model.kinetic_energy(qi + hq * e, dqi) - model.potential_energy(qi + hq * e)
                           - model.kinetic_energy(qi - hq * e, dqi) + model.potential_energy(qi - hq * e))
                          / (2 * hq) for e in eye])
        tau = dp_dt - dl_dq
        np.testing.assert_allclose(model.inverse_dynamics(qi, dqi, ddq), tau, rtol=0, atol=1e-5)


def test_inverse_dynamics_inverts_forward_dynamics():
    model = LegModel(FRICTION)
    q, dq, rng = random_states(200, seed=7)
    for qi, dqi in zip(q, dq, strict=True):
        tau = rng.uniform(-30, 30, 3)
        ddq = model.forward_dynamics(qi, dqi, tau)
        np.testing.assert_allclose(model.inverse_dynamics(qi, dqi, ddq), tau, rtol=1e-10, atol=1e-10)


def _rk4_unforced(model: LegModel, q, dq, h: float, n: int, every: int = 10):
    zero = np.zeros(3)

    def f(x, v):
        return v, model.forward_dynamics(x, v, zero)

    energy, kinetic = [model.energy(q, dq)], [model.kinetic_energy(q, dq)]
    for k in range(1, n + 1):
        a1, b1 = f(q, dq)
        a2, b2 = f(q + 0.5 * h * a1, dq + 0.5 * h * b1)
        a3, b3 = f(q + 0.5 * h * a2, dq + 0.5 * h * b2)
        a4, b4 = f(q + h * a3, dq + h * b3)
        q = q + h / 6 * (a1 + 2 * (a2 + a3) + a4)
        dq = dq + h / 6 * (b1 + 2 * (b2 + b3) + b4)
        if k % every == 0:
            energy.append(model.energy(q, dq))
            kinetic.append(model.kinetic_energy(q, dq))
    return np.array(energy), np.array(kinetic)


def test_unforced_frictionless_motion_conserves_energy():
    model = LegModel()
    energy, kinetic = _rk4_unforced(model, np.array([0.4, 0.6, -0.3]), np.array([1.0, -2.0, 3.0]),
                                    h=2e-3, n=2500)  # 5 s
    assert kinetic.max() > 10.0 and kinetic.min() < 0.5 * kinetic.max()  # the leg really swings
    drift = np.abs(energy - energy[0]).max() / kinetic.max()
    assert drift < 1e-6


def test_viscous_friction_dissipates_energy():
    model = LegModel(LegParams(fv=(0.2, 0.2, 0.2)))
    energy, _ = _rk4_unforced(model, np.array([0.4, 0.6, -0.3]), np.array([1.0, -2.0, 3.0]),
                              h=2e-3, n=500, every=5)
    assert np.all(np.diff(energy) < 0)


def test_anatomical_convention_is_paper_convention_shifted_in_hip():
    paper, anat = LegModel(), LegModel(convention="anatomical")
    q, dq, _ = random_states(100, seed=8)
    shift = np.array([-0.5 * math.pi, 0.0, 0.0])  # anatomical q1 = paper q1 + 90 deg
    for qi, dqi in zip(q, dq, strict=True):
        np.testing.assert_allclose(anat.gravity(qi), paper.gravity(qi + shift), rtol=0, atol=1e-12)
        np.testing.assert_allclose(anat.mass_matrix(qi), paper.mass_matrix(qi), rtol=0, atol=1e-15)
        np.testing.assert_allclose(anat.coriolis_matrix(qi, dqi), paper.coriolis_matrix(qi, dqi),
                                   rtol=0, atol=1e-14)
        tau = np.array([1.0, -2.0, 0.5])
        np.testing.assert_allclose(anat.forward_dynamics(qi, dqi, tau),
                                   paper.forward_dynamics(qi + shift, dqi, tau), rtol=1e-10, atol=1e-10)
    # a leg hanging straight down is an equilibrium: q = 0 (anatomical), q1 = -90 deg (paper)
    np.testing.assert_allclose(anat.gravity(np.zeros(3)), 0.0, atol=1e-12)
    np.testing.assert_allclose(paper.gravity(shift), 0.0, atol=1e-12)
    # and the minimum of the potential energy
    assert anat.potential_energy(np.zeros(3)) < anat.potential_energy(np.array([0.1, -0.1, 0.1]))
    with pytest.raises(ValueError, match="convention"):
        LegModel(convention="upside-down")


SCALAR_FIELDS = ("m1", "m2", "m3", "l1", "l2", "l3", "lc1", "lc2", "lc3", "I1", "I2", "I3", "g", "fc_eps")


@pytest.mark.parametrize("name", SCALAR_FIELDS)
@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, "heavy"])
def test_legparams_rejects_bad_scalar(name, bad):
    with pytest.raises(ValueError, match=rf"LegParams\.{name} must"):
        LegParams(**{name: bad})
    with pytest.raises(ValueError, match=rf"LegParams\.{name} must"):
        LegParams().replace(**{name: bad})


@pytest.mark.parametrize("name", ["fv", "fc"])
@pytest.mark.parametrize("bad", [-0.1, (0.1, -0.1, 0.1), math.nan, (1.0, 2.0), "sticky"])
def test_legparams_rejects_bad_friction(name, bad):
    with pytest.raises(ValueError, match=rf"LegParams\.{name} must"):
        LegParams(**{name: bad})


def test_legparams_defaults_replace_and_frozen():
    p = LegParams()
    table1 = dict(m1=2.8, m2=1.17, m3=0.6, l1=0.3, l2=0.2, l3=0.08, lc1=0.15, lc2=0.1, lc3=0.04,
                  I1=0.092, I2=0.085, I3=0.062, g=9.81)
    assert {k: getattr(p, k) for k in table1} == table1
    assert p.fv == (0.0, 0.0, 0.0) and p.fc == (0.0, 0.0, 0.0)
    q = p.replace(m1=3.0, fv=0.1)
    assert q.m1 == 3.0 and q.fv == (0.1, 0.1, 0.1) and p.m1 == 2.8
    assert {k: getattr(q, k) for k in table1 if k != "m1"} == {k: v for k, v in table1.items() if k != "m1"}
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.m1 = 1.0  # type: ignore[misc]


@pytest.mark.parametrize("link", [1, 2, 3])
def test_payload_folding_conserves_mass_moments_and_energy(link):
    base = LegParams()
    mass, dist = 0.7, {1: 0.25, 2: 0.2, 3: 0.08}[link]
    folded = base.with_payload(mass, distance=dist, link=link)
    m0, lc0, i0 = (getattr(base, f"{k}{link}") for k in ("m", "lc", "I"))
    m1, lc1, i1 = (getattr(folded, f"{k}{link}") for k in ("m", "lc", "I"))
    assert m1 == pytest.approx(m0 + mass, rel=1e-15)
    assert m1 * lc1 == pytest.approx(m0 * lc0 + mass * dist, rel=1e-14)  # first moment
    assert i1 + m1 * lc1**2 == pytest.approx(i0 + m0 * lc0**2 + mass * dist**2, rel=1e-14)  # about joint
    # the folded model's energies equal the base leg plus an explicit point mass
    mb, mf = LegModel(base), LegModel(folded)
    lengths = np.array([base.l1, base.l2, base.l3])
    q, dq, _ = random_states(20, seed=9)
    for qi, dqi in zip(q, dq, strict=True):
        th, w = mb.link_angles(qi), np.cumsum(dqi)
        arm = np.append(lengths[:link - 1], dist)
        pos = sum(a * np.array([math.cos(t), math.sin(t)]) for a, t in zip(arm, th[:link], strict=True))
        vel = sum(a * wi * np.array([-math.sin(t), math.cos(t)])
                  for a, t, wi in zip(arm, th[:link], w[:link], strict=True))
        assert mf.potential_energy(qi) == pytest.approx(mb.potential_energy(qi) + mass * base.g * pos[1],
                                                        rel=1e-12, abs=1e-12)
        ke_point = 0.5 * mass * vel @ vel
        assert mf.kinetic_energy(qi, dqi) == pytest.approx(mb.kinetic_energy(qi, dqi) + ke_point, rel=1e-12)
    assert base.with_payload(0.0) is base
    with pytest.raises(ValueError, match="payload mass"):
        base.with_payload(-1.0)
    with pytest.raises(ValueError, match="payload link"):
        base.with_payload(1.0, link=4)
