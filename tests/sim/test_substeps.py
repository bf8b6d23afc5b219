"""RK4 substep convergence: the default of 4 substeps per 2 ms control step is converged.

SMC and ST-SMC trajectories are smooth functions of the integration error, so a
single 10 s episode's metrics are compared directly.  The SMC + IRC loop is
chaotic at Table 3 gains (the filtered switching term settles into an irregular
oscillation): a 1e-9 deg change of the initial state already moves one
episode's RMSE by a few percent, so doubling the substeps does too, and the
substep claim can only hold for its statistics.  Its test compares ensemble
means over many starts perturbed by 1e-11 rad (seeded).
"""

from __future__ import annotations

import numpy as np
import pytest

import exo_gym as eg
from exo_gym import fields as fl
from exo_gym.sim.config import SimConfig
from exo_gym.sim.metrics import from_states

KEYS = ("rmse_deg", "control_energy", "chattering_index")


def _rel_change(a, b) -> dict:
    return {k: float(np.max(np.abs(getattr(a, k) / getattr(b, k) - 1.0))) for k in KEYS}


@pytest.mark.parametrize("controller", ["smc", "stsmc"])
def test_single_episode_metrics_converged_at_4_substeps(controller):
    m4 = eg.simulate(controller, substeps=4, record=False).metrics
    m8 = eg.simulate(controller, substeps=8, record=False).metrics
    change = _rel_change(m4, m8)
    assert all(v < 0.01 for v in change.values()), change


def _perturbed_ensemble(controller: str, substeps: int, offsets: np.ndarray):
    cfg = SimConfig(controller=controller, substeps=substeps)
    _, garr = cfg.gains_array()
    st0, pv, exo, noise, _ = cfg.episode_inputs(None)
    b = offsets.shape[0]
    states = np.tile(st0, (b, 1))
    states[:, fl.S_X:fl.S_X + 3] += offsets
    empty = np.zeros((b, 0, 3))
    cfg.kernel.run_batch(states, cfg.n_steps, cfg.cfg, np.tile(garr, (b, 1, 1)), np.tile(pv, (b, 1)),
                         np.tile(cfg.nom_vec, (b, 1)), empty, empty, cfg.ref_args(), np.zeros((b, 5, 0, 3)))
    m = from_states(states, cfg.dt)
    assert not m.failed.any()
    return m


def test_smc_irc_ensemble_metrics_converged_at_4_substeps():
    offsets = np.random.default_rng(2024).normal(0.0, 1e-11, (128, 3))
    m4 = _perturbed_ensemble("smc_irc", 4, offsets)
    m8 = _perturbed_ensemble("smc_irc", 8, offsets)
    change = {k: float(np.max(np.abs(getattr(m4, k).mean(axis=0) / getattr(m8, k).mean(axis=0) - 1.0)))
              for k in KEYS}
    assert all(v < 0.01 for v in change.values()), change
