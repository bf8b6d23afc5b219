"""Backends: ``local`` and ``ray`` return the bytes a direct :meth:`SimConfig.run_batch` returns.

One private Ray cluster of 2 CPUs serves the whole module (starting one takes seconds); the
worker-kill and two-node tests are in ``test_ray_cluster.py``.
"""

from __future__ import annotations

import dataclasses
import socket
import subprocess
import sys

import numba
import numpy as np
import pytest

from exo_gym.sim.backend import LocalBackend, current_backend, make_backend, use_backend
from exo_gym.sim.config import SimConfig
from exo_gym.sim.metrics import Metrics

# short realistic episodes: every disturbance of the scenario, in a fraction of a second each
CFG = dict(controller="smc_irc", scenario="realistic", duration=1.0)


def _gains(cfg: SimConfig, n: int) -> np.ndarray:
    """(n, NGAIN, 3): Table 3 scaled by a seeded factor, one gain set in 7 blowing up (a failed
    episode with a reason, so that the reasons are compared too)."""
    _, g = cfg.gains_array()
    _, bad = cfg.gains_array(lam=1e308)
    rng = np.random.default_rng(5)
    out = np.stack([g * rng.uniform(0.7, 1.3) for _ in range(n)])
    out[3::7] = bad
    return out


def _same(a: Metrics, b: Metrics) -> None:
    """Every metric byte for byte, the failure reasons equal."""
    assert len(a) == len(b)
    for f in dataclasses.fields(Metrics):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, list):
            assert x == y, f.name
        else:
            assert x.dtype == y.dtype and x.shape == y.shape, f.name
            assert x.tobytes() == y.tobytes(), f.name


@pytest.fixture(scope="module")
def cfg():
    return SimConfig(**CFG)


@pytest.fixture(scope="module")
def direct(cfg):
    """The reference: one direct kernel call per gains layout, seeds 100..139."""
    seeds = list(range(100, 140))
    per = _gains(cfg, len(seeds))
    _, table3 = cfg.gains_array()
    shared = cfg.run_batch(np.broadcast_to(table3, per.shape), seeds).metrics
    return seeds, per, table3, cfg.run_batch(per, seeds).metrics, shared


# --- local -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("block", [1, 6, 40, 1000])
def test_local_backend_is_the_direct_batch(cfg, direct, block):
    seeds, per, table3, want_per, want_shared = direct
    with LocalBackend() as be:
        parts = list(be.map_batches(cfg, per, seeds, block))
        assert [s for s, _ in parts] == list(range(0, len(seeds), block))
        _same(Metrics.concat(m for _, m in parts), want_per)
        _same(be.run_batch(cfg, table3, seeds), want_shared)      # (NGAIN, 3): shared by all


def test_local_backend_on_one_thread_is_the_same(cfg, direct):
    seeds, per, _, want, _ = direct
    threads = numba.get_num_threads()
    with LocalBackend(1) as be:
        assert numba.get_num_threads() == 1
        _same(be.run_batch(cfg, per, seeds), want)
    assert numba.get_num_threads() == threads       # close() puts the thread count back


@pytest.mark.parametrize("workers", [0, -1, numba.config.NUMBA_NUM_THREADS + 1, 1.5, True, "2"])
def test_local_workers_are_checked(workers):
    with pytest.raises(ValueError, match="--workers"):
        LocalBackend(workers)


def test_an_empty_batch_is_empty_metrics(cfg):
    _, g = cfg.gains_array()
    m = LocalBackend().run_batch(cfg, g, [])
    assert len(m) == 0 and m.rmse_deg.shape == (0, 3) and m.fail_reason == []


def test_make_backend_names_the_option():
    with pytest.raises(ValueError, match="--backend"):
        make_backend("dask")
    with pytest.raises(ValueError, match="--address"):
        make_backend("local", address="127.0.0.1:6379")
    with pytest.raises(ValueError, match="--workers"):
        make_backend("local", workers=0)
    be = make_backend("local", workers=1)
    assert isinstance(be, LocalBackend) and be.describe() == {"backend": "local", "workers": 1}
    be.close()


def test_use_backend_nests_and_closes():
    outer, inner = LocalBackend(), LocalBackend(1)
    assert current_backend() is None
    with use_backend(outer):
        with use_backend(inner):
            assert current_backend() is inner
        assert current_backend() is outer
        assert numba.get_num_threads() == outer.workers   # the inner one's close() restored it
    assert current_backend() is None


def test_exo_gym_does_not_import_ray():
    """Ray is an optional extra: the simulator, the CLI's many-episode commands and the local
    backend never import it."""
    code = ("import sys\n"
            "import exo_gym.sim.config, exo_gym.sim.backend, exo_gym.cli, exo_gym.cli.robustness\n"
            "from exo_gym.sim.backend import make_backend\n"
            "make_backend('local').close()\n"
            "bad = sorted(m for m in sys.modules if m == 'ray' or m.startswith('ray.'))\n"
            "assert not bad, bad\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr


# --- ray -------------------------------------------------------------------------------------------

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_address_is_one_line_naming_the_option():
    """Nothing listens there: refused at once (ray.init alone would wait a minute), one line."""
    from exo_gym.sim.ray_backend import RayBackend

    port = _free_port()
    for address, what in ((f"127.0.0.1:{port}", "no Ray cluster answers"), ("nonsense", "host:port"),
                          ("ray://127.0.0.1:10001", "host:port"), ("127.0.0.1:99999", "host:port")):
        with pytest.raises(ValueError, match="--address") as err:
            RayBackend(address=address)
        assert what in str(err.value) and "\n" not in str(err.value)


@pytest.fixture(scope="module")
def ray_backend(ray_session):
    """A backend on the session's private local cluster of 2 CPUs (tests/conftest.py, which also
    checks that the backend that started Ray stops it)."""
    from exo_gym.sim.ray_backend import RayBackend

    be = RayBackend(workers=2)
    yield be
    be.close()
    import ray

    assert ray.is_initialized()        # a backend that joined an open connection leaves it open


def test_ray_backend_options_are_checked(ray_backend):
    from exo_gym.sim.ray_backend import RayBackend

    for kw, what in ((dict(workers=0), "--workers"), (dict(workers=2.0), "--workers"),
                     (dict(task_episodes=0), "task_episodes"), (dict(max_retries=-1), "max_retries")):
        with pytest.raises(ValueError, match=what):
            RayBackend(**kw)


@pytest.mark.parametrize("block", [1, 7, 40])
def test_ray_map_batches_is_the_direct_batch(cfg, direct, ray_backend, block):
    seeds, per, table3, want_per, want_shared = direct
    parts = list(ray_backend.map_batches(cfg, per, seeds, block))
    assert [s for s, _ in parts] == list(range(0, len(seeds), block))      # in index order
    _same(Metrics.concat(m for _, m in parts), want_per)
    _same(Metrics.concat(m for _, m in ray_backend.map_batches(cfg, table3, seeds, block)), want_shared)


@pytest.mark.parametrize("workers", [1, 2])
def test_ray_run_batch_is_the_direct_batch_on_any_worker_count(cfg, direct, ray_backend, workers):
    from exo_gym.sim.ray_backend import RayBackend

    seeds, per, _, want, _ = direct
    be = RayBackend(workers=workers)     # this process is connected: uses that cluster, leaves it open
    assert be.window == (1 if workers == 1 else 4)
    assert be.block_for(len(seeds), cfg) == (10 if workers == 1 else 5)
    _same(be.run_batch(cfg, per, seeds), want)
    be.close()
    import ray

    assert ray.is_initialized()


def test_blocks_fit_the_task_memory(ray_backend):
    from exo_gym.sim.ray_backend import MAX_BLOCK, TASK_BYTES

    long = SimConfig(controller="smc_irc", scenario="realistic", duration=10.0)
    nominal = SimConfig(controller="smc_irc", duration=10.0)
    assert ray_backend.block_for(1_000_000, long) == TASK_BYTES // long.episode_bytes()
    assert ray_backend.block_for(1_000_000, nominal) == MAX_BLOCK
    assert ray_backend.block_for(3, nominal) == 1


def test_use_backend_sends_unrecorded_batches_to_ray(cfg, direct, ray_backend):
    """Inside use_backend(ray), SimConfig.run_batch runs on the cluster (same bytes); a recorded
    batch stays here (its signals are not shipped back)."""
    from exo_gym.sim.ray_backend import RayBackend

    seeds, per, _, want, _ = direct
    be = RayBackend()
    with use_backend(be):
        res = cfg.run_batch(per, seeds)
        assert sum(be.tasks_by_node.values()) > 0 and res.draws == []
        _same(res.metrics, want)
        done = sum(be.tasks_by_node.values())
        rec = cfg.run_batch(per[:2], seeds[:2], record=True)
        assert sum(be.tasks_by_node.values()) == done and len(rec.draws) == 2
        _same(rec.metrics, want[:2])
    assert be.describe()["nodes"] == 1


def _episode_rmse(cfg: SimConfig, gains: np.ndarray, seed: int) -> tuple[int, bytes]:
    """A generic remote call: one episode's RMSE bytes and the numba threads it ran on."""
    return numba.get_num_threads(), cfg.run_batch(gains[None], [seed]).metrics.rmse_deg.tobytes()


def _refuse(x):
    raise ValueError(f"refused {x}")


def test_ray_map_is_ordered_and_ships_configs(cfg, direct, ray_backend):
    seeds, per, _, want, _ = direct
    out = list(ray_backend.map(_episode_rmse, ((cfg, per[i], seeds[i]) for i in range(12))))
    assert [t for t, _ in out] == [1] * 12          # a task holds one CPU: numba at one thread
    assert [r for _, r in out] == [want.rmse_deg[i:i + 1].tobytes() for i in range(12)]


def _kernel_signatures(cfg: SimConfig) -> list[str]:
    """The batch kernel's compiled signatures in this process (its one row loop)."""
    kn = cfg.kernel
    return sorted(f"run_rows{s}" for s in kn.run_rows.signatures)


def test_workers_run_the_drivers_compiled_kernel(cfg, direct, ray_backend):
    """What the workers ran (blocks of both gains layouts, of one episode too, a generic call)
    used the signature the driver compiled and cached: no read-only-array variant, which numba
    would compile anew (a minute per worker)."""
    seeds, per, table3, _, _ = direct
    for block in (1, 5):
        list(ray_backend.map_batches(cfg, per[:10], seeds[:10], block))
        list(ray_backend.map_batches(cfg, table3, seeds[:10], block))
    list(ray_backend.map(_episode_rmse, [(cfg, per[i], seeds[i]) for i in range(4)]))
    with LocalBackend(1) as be:      # the workers' numba thread count: the driver's serial loop too
        be.run_batch(cfg, per[:2], seeds[:2])
        be.run_batch(cfg, table3, seeds[:2])
    here = _kernel_signatures(cfg)
    there = list(ray_backend.map(_kernel_signatures, [(cfg,)] * 6))
    assert any(there) and all(set(sig) <= set(here) for sig in there), (here, there)


def test_ray_results_are_writable_as_local_ones(cfg, direct, ray_backend):
    seeds, per, _, _, _ = direct
    m = ray_backend.run_batch(cfg, per[:3], seeds[:3])
    assert m.rmse_deg.flags.writeable and m.failed.flags.writeable


def test_ray_task_errors_are_the_simulations(ray_backend):
    """An exception in a task arrives as that exception (what local would raise), not retried."""
    with pytest.raises(ValueError, match="refused 3"):
        list(ray_backend.map(_refuse, [(3,)]))


def test_leaving_early_cancels_and_the_backend_goes_on(cfg, direct, ray_backend):
    seeds, per, _, want, _ = direct
    it = ray_backend.map_batches(cfg, per, seeds, 2)
    start, first = next(it)
    it.close()                                      # cancels the tasks still in flight
    assert start == 0
    _same(first, want[0:2])
    _same(ray_backend.run_batch(cfg, per, seeds), want)
