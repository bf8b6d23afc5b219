"""The test tiers: ``python -m pytest`` runs the fast tier (minutes), ``python -m pytest --slow`` adds
the tests marked ``@pytest.mark.slow``."""

from __future__ import annotations

import pytest


def pytest_addoption(parser):
    parser.addoption("--slow", action="store_true", default=False,
                     help="also run the slow tier: PPO runs, Ray clusters, SIMD compiles, subprocess "
                          "interrupts")


def pytest_collection_modifyitems(config, items):
    for item in items:       # a test on the session's Ray cluster is in the slow tier by what it uses
        if "ray_session" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.slow)
    if config.getoption("--slow"):
        return
    skip = pytest.mark.skip(reason="slow tier: run with --slow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def ray_session():
    """The test session's one Ray instance: a private local cluster of two CPUs, started by the first
    test that asks for it and stopped after the last.  Every :class:`RayBackend` and ``--backend ray``
    command of the session joins it (a backend uses an open connection and leaves it open), instead
    of starting Ray anew (seconds each time).  Tests of a multi-node cluster start their own nodes."""
    pytest.importorskip("ray")
    import ray

    from exo_gym.sim.ray_backend import RayBackend

    owner = RayBackend(workers=2)
    yield owner
    owner.close()
    assert not ray.is_initialized()      # the backend that started Ray is the one that stops it
