"""Inputs and numpy hand computations shared by the control-law tests."""

from __future__ import annotations

import numpy as np

from exo_gym.physics.model import LegParams, pack

TS = 0.002
# nominal model with friction and a payload, so that each term of tau_eq matters
NOMINAL = LegParams(fv=(0.3, 0.2, 0.1), fc=(0.4, 0.2, 0.1)).with_payload(0.4)
# per joint: saturated positive, inside the boundary layer, saturated negative
S_TARGET = np.array([0.05, -0.01, -0.3])


def inputs(seed: int = 0):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-1.5, 1.5, 3)
    dq = rng.uniform(-3, 3, 3)
    lam = np.array([60.0, 65.0, 50.0])
    e = rng.uniform(-0.01, 0.01, 3)
    de = S_TARGET - lam * e
    ref = np.empty((3, 3))
    ref[0] = q + e
    ref[1] = dq + de
    ref[2] = rng.uniform(-20, 20, 3)
    return q, dq, ref, e, de


def tau_eq(model, q, dq, ref, lam, de):
    return (model.mass_matrix(q) @ (ref[2] + lam * de) + model.coriolis_matrix(q, dq) @ dq
            + model.gravity(q) + model.friction(dq))


def step(law, gains, q, dq, ref, cs, pre):
    tau, s, e, de = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    law(gains, pack(NOMINAL), q, dq, ref, cs, pre, TS, tau, s, e, de)
    return tau, s, e, de
