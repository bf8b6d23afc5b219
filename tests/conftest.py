"""The test tiers: ``python -m pytest`` runs the fast tier (minutes), ``python -m pytest --slow`` adds
the tests marked ``@pytest.mark.slow``."""

from __future__ import annotations

import pytest


def pytest_addoption(parser):
    parser.addoption("--slow", action="store_true", default=False,
                     help="also run the slow tier: PPO runs, Ray clusters, SIMD compiles, subprocess "
                          "interrupts")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--slow"):
        return
    skip = pytest.mark.skip(reason="slow tier: run with --slow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
