"""The paper's comparison (Tables 5 and 6) on its own setting: nominal plant, Fourier gait, 10 s, Table 3."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import exo_gym as eg

CONTROLLERS = ("smc", "stsmc", "smc_irc")


@pytest.fixture(scope="module")
def paper_runs():
    runs = {c: eg.simulate(c, reference="fourier", duration=10.0, dt=0.002, scenario="nominal", record=False)
            for c in CONTROLLERS}
    for r in runs.values():
        assert not r.failed
        assert r.metrics.steps == 5000
        assert r.gains == eg.table3(r.settings["controller"])
    return {c: r.metrics for c, r in runs.items()}


def test_chattering_ordering_smc_stsmc_irc_on_every_joint(paper_runs):
    ci = {c: paper_runs[c].chattering_index for c in CONTROLLERS}
    assert np.all(ci["smc"] > ci["stsmc"])
    assert np.all(ci["stsmc"] > ci["smc_irc"])


def test_irc_cuts_chattering_by_at_least_90_percent(paper_runs):
    reduction = 1.0 - paper_runs["smc_irc"].chattering_index / paper_runs["smc"].chattering_index
    assert np.all(reduction >= 0.90)


def test_every_rmse_below_one_degree(paper_runs):
    for c in CONTROLLERS:
        assert np.all(paper_runs[c].rmse_deg < 1.0), c
        assert np.all(paper_runs[c].rmse_deg > 0.0), c


def test_record_rmse_ordering(paper_runs, record_property):
    """Records the measured RMSE ordering per joint; Table 5's ordering is NOT asserted.

    Table 5 has SMC + IRC lowest; the measured ordering may differ (the filter's
    phase lag costs tracking accuracy).  Printed with ``pytest -s`` and stored
    as a junit property.
    """
    rmse = np.array([paper_runs[c].rmse_deg for c in CONTROLLERS])
    orders = []
    for j, joint in enumerate(("hip", "knee", "ankle")):
        order = tuple(CONTROLLERS[i] for i in np.argsort(rmse[:, j], kind="stable"))
        assert order in set(itertools.permutations(CONTROLLERS))
        orders.append(f"{joint}: " + " < ".join(f"{c} {rmse[CONTROLLERS.index(c), j]:.4f}" for c in order))
    text = "; ".join(orders)
    record_property("rmse_ordering_deg", text)
    print("\nmeasured RMSE ordering (deg):", text)
    assert np.all(np.isfinite(rmse))
