"""The ``ray`` section of :mod:`benchmarks.kernel_speed` on a small run."""

from __future__ import annotations

import pytest

from benchmarks.kernel_speed import bench_ray


@pytest.fixture
def ray_backend(ray_session):
    """A backend on the session's private local cluster of 2 CPUs (tests/conftest.py), as in
    tests/sim/test_backend.py."""
    from exo_gym.sim.ray_backend import RayBackend

    be = RayBackend(workers=2)
    yield be
    be.close()
    import ray

    assert ray.is_initialized()        # a backend that joined an open connection leaves it open


def test_bench_ray_reports_the_ratio(ray_backend):
    """The bench's figure on a small run (this process's cluster); its speed is not a test."""
    r = bench_ray(episodes=40, pairs=1, block=10)
    assert r["episodes"] == 40 and r["ray_workers"] == 2
    assert 0 < r["ray_over_local_min"] <= r["ray_over_local"] <= r["ray_over_local_max"]
    assert r["ray_startup_s"] >= 0 and 0 < r["ray_over_local_with_startup"] <= r["ray_over_local"]
    import ray

    assert ray.is_initialized()                  # it used this process's cluster and left it open
