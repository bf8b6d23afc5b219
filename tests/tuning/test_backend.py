"""``tune``, ``pareto`` and ``benchmark`` on every backend: the same result files, byte for byte.

The remote path is exercised twice: by :class:`ShuffledBackend`, a stand-in for a cluster that
runs its blocks in a shuffled order, each on a one-thread local backend after a pickle round
trip of its inputs and outputs (what shipping a task to a worker does), and yields them in order;
and by the real Ray backend on a private cluster of this machine (``--backend ray``).
"""

from __future__ import annotations

import json
import pickle
import random
from pathlib import Path

import numpy as np
import pytest

from exo_gym.cli import main
from exo_gym.sim import backend as backend_mod
from exo_gym.sim.backend import Backend, LocalBackend, _block_gains, use_backend


def _run_block(cfg, gains, seeds):
    return cfg.run_batch(np.ascontiguousarray(gains, dtype=float), seeds).metrics


class ShuffledBackend(Backend):
    """A remote backend in this process: blocks run out of order on a fresh one-thread local backend,
    inputs and outputs pickled as if shipped to a worker; results yielded in index order."""

    name = "shuffled"
    remote = True

    def __init__(self, workers: int = 3, block: int = 5, seed: int = 0):
        self.workers = workers
        self._block = block
        self._rng = random.Random(seed)
        self.batches = 0        # map_batches calls
        self.calls = 0          # map calls
        self.tasks = 0

    def block_for(self, n: int, cfg=None) -> int:
        return self._block

    def _on_worker(self, fn, args):
        args = pickle.loads(pickle.dumps(args))
        self.tasks += 1
        with use_backend(LocalBackend(1)):
            return pickle.loads(pickle.dumps(fn(*args)))

    def _shuffled(self, fn, calls: list) -> list:
        order = list(range(len(calls)))
        self._rng.shuffle(order)
        done = {i: self._on_worker(fn, calls[i]) for i in order}
        return [done[i] for i in range(len(calls))]

    def map_batches(self, cfg, gains, seeds, block):
        self.batches += 1
        seeds = list(seeds)
        starts = list(range(0, len(seeds), block))
        calls = [(cfg, _block_gains(gains, s, min(len(seeds), s + block)), seeds[s:s + block])
                 for s in starts]
        yield from zip(starts, self._shuffled(_run_block, calls), strict=True)

    def map(self, fn, calls):
        self.calls += 1
        yield from self._shuffled(fn, list(calls))


def install_shuffled(monkeypatch) -> list:
    """Make ``--backend ray`` give a :class:`ShuffledBackend`; returns the list of those made."""
    made: list[ShuffledBackend] = []
    real = backend_mod.make_backend

    def fake(name="local", address=None, workers=None, **options):
        if name != "ray":
            return real(name, address, workers, **options)
        made.append(ShuffledBackend(workers or 3))
        return made[-1]

    monkeypatch.setattr(backend_mod, "make_backend", fake)
    return made


def private_ray():
    """A backend on the session's private two-CPU Ray cluster (a generator for a fixture that asks
    for ``ray_session``): every ``--backend ray`` command joins it
    (:class:`~exo_gym.sim.ray_backend.RayBackend` uses an open connection)."""
    from exo_gym.sim.ray_backend import RayBackend

    be = RayBackend(workers=2)
    try:
        yield be
    finally:
        be.close()


@pytest.fixture()
def shuffled(monkeypatch):
    """``--backend ray`` gives a :class:`ShuffledBackend` (the one made last is ``shuffled[-1]``)."""
    return install_shuffled(monkeypatch)


@pytest.fixture(scope="module")
def ray_cluster(ray_session):
    yield from private_ray()


def _files(out: Path, names) -> dict[str, bytes]:
    return {n: (out / n).read_bytes() for n in names}


def _run(argv, out: Path, *backend) -> None:
    assert main([*argv, "--quiet", "--out", str(out), *backend]) == 0


TUNE = ["tune", "--controller", "smc", "--scenario", "realistic", "--seeds", "3", "--held-out-seeds", "3",
        "--duration", "0.4", "--budget", "60"]
PARETO = ["pareto", "--controller", "smc", "--scenario", "realistic", "--seeds", "2", "--held-out-seeds", "2",
          "--duration", "0.4", "--budget", "20", "--eps", "2"]
BENCH = ["benchmark", "--scenario", "realistic", "--controllers", "smc,smc_irc", "--seeds", "2",
         "--held-out", "3", "--budget", "20", "--duration", "0.4", "--no-figures"]


def test_tune_same_bytes_on_every_backend_and_worker_count(tmp_path, shuffled, capsys):
    _run(TUNE, tmp_path / "w1", "--workers", "1")
    _run(TUNE, tmp_path / "w2", "--backend", "local", "--workers", "2")
    _run(TUNE, tmp_path / "remote", "--backend", "ray")
    capsys.readouterr()
    be = shuffled[-1]
    assert be.batches > 3 and be.tasks > be.batches      # every search batch went there, in blocks
    ref = _files(tmp_path / "w1", ["result.json"])
    for run in ("w2", "remote"):
        assert _files(tmp_path / run, ["result.json"]) == ref, run
    d = json.loads(ref["result.json"])
    assert d["evaluations"] > 0 and d["held_out"]["cases"]["held_out_seeds"]["tuned"]
    timing = {r: json.loads((tmp_path / r / "timing.json").read_text())["backend"] for r in ("w1", "remote")}
    assert timing["w1"] == {"backend": "local", "workers": 1}
    assert timing["remote"] == {"backend": "shuffled", "workers": 3}


def test_tune_grid_one_remote_batch_per_population(tmp_path, shuffled, capsys):
    """The grid is one population: one run_batch, however big, for the backend to cut into tasks."""
    argv = ["tune", "--controller", "smc_irc", "--params", "wn,zeta", "--method", "grid", "--duration", "0.4",
            "--budget", "25"]
    _run(argv, tmp_path / "local")
    _run(argv, tmp_path / "remote", "--backend", "ray")
    capsys.readouterr()
    assert _files(tmp_path / "remote", ["result.json"]) == _files(tmp_path / "local", ["result.json"])
    be = shuffled[-1]
    # the grid's 25 episodes in 5 blocks; Table 3 (report, penalty) and the held-out check: a few more
    assert be.batches <= 6 and be.tasks >= 5


def test_pareto_same_bytes_local_and_remote(tmp_path, shuffled, capsys):
    _run(PARETO, tmp_path / "local")
    _run(PARETO, tmp_path / "remote", "--backend", "ray", "--workers", "2")
    capsys.readouterr()
    assert shuffled[-1].tasks > 0
    names = ["pareto.json", "front.csv", "checkpoint.json"]
    assert _files(tmp_path / "remote", names) == _files(tmp_path / "local", names)


def test_benchmark_same_bytes_local_and_remote(tmp_path, shuffled, capsys):
    _run(BENCH, tmp_path / "local")
    _run(BENCH, tmp_path / "remote", "--backend", "ray")
    capsys.readouterr()
    assert shuffled[-1].tasks > 0
    names = ["benchmark.json", "leaderboard.md", "leaderboard.csv", "gains/smc.json", "gains/smc_irc.json"]
    assert _files(tmp_path / "remote", names) == _files(tmp_path / "local", names)
    timing = json.loads((tmp_path / "remote" / "timing.json").read_text())
    assert timing["backend"]["backend"] == "shuffled"


@pytest.mark.parametrize("argv, names, workers", [
    (TUNE, ["result.json"], 2),
    (PARETO, ["pareto.json", "front.csv", "checkpoint.json"], 1),
    (BENCH, ["benchmark.json", "leaderboard.md", "leaderboard.csv", "gains/smc.json"], 2),
], ids=["tune", "pareto", "benchmark"])
def test_same_bytes_local_and_ray(argv, names, workers, tmp_path, ray_cluster, capsys):
    _run(argv, tmp_path / "local")
    _run(argv, tmp_path / "ray", "--backend", "ray", "--workers", str(workers))
    capsys.readouterr()
    assert _files(tmp_path / "ray", names) == _files(tmp_path / "local", names)
    be = json.loads((tmp_path / "ray" / "timing.json").read_text())["backend"]
    assert be["backend"] == "ray" and be["workers"] == workers and sum(be["tasks_by_node"].values()) > 10


def test_remote_population_is_one_batch_up_to_the_memory_limit():
    """Locally a population is split at max_batch (the scenario's arrays); remotely it goes whole."""
    from tuning.problem import TuningProblem

    p = TuningProblem("smc", "lam", scenario="realistic", n_seeds=2, n_held_out=2, duration=0.2,
                      max_batch_bytes=1.0)
    assert p.batch_episodes() == p.max_batch == 1
    garr = np.repeat(p.table3_array[None], 5, axis=0)
    calls = p.batch_calls
    ref = p.evaluate_arrays(garr)            # (runs the failure penalty's batch first)
    assert p.batch_calls == calls + 5
    be = ShuffledBackend(block=4)
    with use_backend(be):
        assert p.batch_episodes() > 1000
        remote = p.evaluate_arrays(garr)
    assert p.batch_calls == calls + 6 and be.batches == 1 and be.tasks == 3     # 10 episodes, blocks of 4
    np.testing.assert_array_equal(remote.rows(), ref.rows())
