"""The ``ray`` backend: a command's episodes as Ray tasks, on this machine or a cluster.

Only this module imports Ray, and only :func:`exo_gym.sim.backend.make_backend` imports this
module (when ``--backend ray`` is chosen), so ``exo_gym`` runs without the ``cluster`` extra.

How a batch runs
    :meth:`RayBackend.map_batches` ships the :class:`~exo_gym.sim.config.SimConfig` once
    (``ray.put``) and cuts the episodes into blocks; each block is one task that runs
    :meth:`SimConfig.run_batch` -- the same batch kernel as ``local`` -- on a Ray worker with
    numba at one thread (the task holds one CPU).  Workers are long-lived processes: a worker
    imports exo-gym and loads the compiled kernel from numba's on-disk cache once, then keeps it
    for every later task.  At most a window of tasks is in flight (twice the workers, so a worker
    finishing a task finds the next one queued); results are handed back in index order, the
    out-of-order ones buffered until their turn.

Same seed, same bytes
    An episode's metrics depend on its config, gains and seed only, so blocks, workers and nodes
    change nothing: ``ray`` returns the bytes ``local`` returns (``tests/sim/test_backend.py``).

Faults
    A task whose worker process dies (killed, out of memory, node lost) is run again by Ray, up to
    ``max_retries`` times; since a block's result depends only on its inputs, the retried block is
    the same bytes (``tests/sim/test_ray_cluster.py`` kills a worker mid-run).  An exception raised
    by the simulation itself is not retried: it is raised in the driver as it would be locally.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import pickle
import socket
from collections.abc import Callable, Iterable, Iterator

import numpy as np
import ray

from exo_gym.io import first_line
from exo_gym.sim.backend import CONNECT_TIMEOUT_S, check_address
from exo_gym.sim.backend_protocol import Backend

__all__ = ["RayBackend", "TASK_BYTES", "MAX_BLOCK"]

#: Largest block (episodes per task) :meth:`RayBackend.block_for` picks.
MAX_BLOCK = 2000
#: Arrays one task may allocate for its episodes (the scenario's draws), which caps the block:
#: 64 MB is ~130 ``realistic`` 10 s episodes, a few seconds of work per task.
TASK_BYTES = 64 << 20


# --- what runs on a worker ---------------------------------------------------------------------
#
# Everything crosses between driver and workers pickled in band (bytes), not as Ray's zero-copy
# arrays: those arrive read-only, and numba compiles a second specialisation of every kernel for
# read-only arrays -- a worker would compile for a minute although the driver's kernels are in
# the disk cache.  Results come back writable too, as local ones are.  The copies are small
# (a config is a few kB; a block's metrics 12 numbers x 3 joints per episode).

def _dumps(obj) -> bytes:
    return ray.cloudpickle.dumps(obj)


class _InBand:
    """An object on its way to a worker, pickled in band (a SimConfig's controller travels by
    name: :meth:`SimConfig.__getstate__ <exo_gym.sim.config.SimConfig.__getstate__>`), with the
    plug-in files this process loaded, which the worker loads first so that the name is known
    there (:mod:`exo_gym.control.plugins`; installed plug-ins a worker discovers itself)."""

    def __init__(self, obj):
        self.obj = obj

    def __reduce__(self):
        from exo_gym.control.plugins import loaded_files

        return _in_band, (loaded_files(), _dumps(self.obj))


def _in_band(plugin_files: tuple, data: bytes):
    """On the worker: load the driver's plug-in files (once per worker process), then unpickle
    (bytes this process's driver pickled, not a user's file)."""
    from exo_gym.control.plugins import load_files

    load_files(plugin_files)
    return pickle.loads(data)


def _on_worker(limited: bool):
    """Settings of this task on its worker: one numba thread (the task holds one CPU), and the
    driver's limits (it has checked the whole run; ``--no-limits`` there lifts them here too)."""
    import numba

    from exo_gym.sim import limits

    numba.set_num_threads(1)
    return contextlib.nullcontext() if limited else limits.unlimited()


@ray.remote(num_cpus=1)
def _run_block(cfg, gains: np.ndarray, seeds: list, limited: bool) -> bytes:
    """Episodes ``seeds`` of ``cfg`` with ``gains`` ((NGAIN, 3) shared or (B, NGAIN, 3)): their
    Metrics and the node that ran them, pickled."""
    with _on_worker(limited):
        g = np.array(gains, dtype=float)          # a writable copy (see above)
        if g.ndim == 2:
            g = np.repeat(g[None], len(seeds), axis=0)   # not broadcast_to: a read-only view
        m = cfg.run_batch(g, seeds).metrics
    return _dumps((m, ray.get_runtime_context().get_node_id()))


@ray.remote(num_cpus=1)
def _call(fn: Callable, limited: bool, plugin_files: tuple, *args) -> bytes:
    from exo_gym.control.plugins import load_files

    load_files(plugin_files)        # for a call whose arguments are all plain (not in band)
    with _on_worker(limited):
        out = fn(*args)
    return _dumps((out, ray.get_runtime_context().get_node_id()))


# --- the driver's side -------------------------------------------------------------------------

def _same_address(a: str, b: str) -> bool:
    """Whether two host:port addresses name one endpoint (host names resolved)."""
    def key(x: str):
        host, _, port = x.rpartition(":")
        try:
            host = socket.gethostbyname(host.strip("[]"))
        except OSError:
            pass
        return host, port

    return a == b or key(a) == key(b)


class RayBackend(Backend):
    """Episodes as one-CPU Ray tasks of whole blocks, on a private cluster or a joined one.

    Parameters
    ----------
    address : str, optional
        ``host:port`` of a running cluster's head node (``ray start --head`` prints it), or
        ``"auto"`` for the one ``ray start`` started on this machine.  Without it a private
        cluster of ``workers`` CPUs starts on this machine and stops at :meth:`close`.  If this
        process is already connected to Ray (``ray.init`` was called), that connection is used
        and left open.
    workers : int, optional
        Tasks at once (default: the cluster's CPUs).  On a private cluster at most this
        machine's CPUs.
    task_episodes : int, optional
        Episodes per task for :meth:`run_batch` (default: :meth:`block_for`).
    max_retries : int
        Times Ray runs a task again whose worker died.
    connect_timeout : float, optional
        Seconds ``address`` has to answer as a Ray cluster before it is refused
        (:func:`exo_gym.sim.backend.check_address`; default
        :data:`~exo_gym.sim.backend.CONNECT_TIMEOUT_S`).

    Attributes
    ----------
    tasks_by_node : dict
        Tasks finished per Ray node id (for :meth:`describe`: did every node work?).
    """

    name = "ray"
    remote = True

    def __init__(self, address: str | None = None, workers: int | None = None,
                 task_episodes: int | None = None, max_retries: int = 3,
                 connect_timeout: float | None = None):
        for opt, v, low in (("--workers", workers, 1), ("task_episodes", task_episodes, 1),
                            ("max_retries", max_retries, 0)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low):
                raise ValueError(f"{opt} must be an integer >= {low}, got {v!r}")
        if max_retries is None:
            raise ValueError("max_retries must be an integer >= 0, got None")
        self.address = address
        self.task_episodes = None if task_episodes is None else int(task_episodes)
        self.max_retries = int(max_retries)
        self.tasks_by_node: dict[str, int] = {}
        self._owner = False
        # nothing from Ray or its workers on this terminal, only the command's own progress:
        # workers' output (a first-compile note, warnings) goes to Ray's log files; their
        # exceptions come back with their results
        quiet = {"log_to_driver": False, "logging_level": logging.ERROR}
        timeout = CONNECT_TIMEOUT_S if connect_timeout is None else connect_timeout
        target = None if address is None else check_address(address, timeout)
        if ray.is_initialized():
            # someone else's connection (ray.init in this process): use it, leave it open
            here = ray.get_runtime_context().gcs_address
            if target not in (None, "auto") and not _same_address(target, here):
                raise ValueError(f"--address {address}: this process is already connected to the Ray "
                                 f"cluster at {here}")
        elif address is None:
            most = os.cpu_count() or 1
            if workers is not None and workers > most:
                raise ValueError(f"--workers must be <= {most} (this machine's CPUs) without --address, "
                                 f"got {workers}")
            # the workers inherit this process's environment (EXO_GYM_KERNEL_DIR: the driver's
            # kernel cache, so no worker compiles what the driver has).  No runtime_env: workers
            # of one would not be the ones Ray starts with the cluster, and cost seconds more
            ray.init(address="local", num_cpus=workers or most, include_dashboard=False, **quiet)
            self._owner = True
        else:
            try:
                ray.init(address=target, **quiet)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise ValueError(f"--address {address}: {first_line(exc)}") from None
            self._owner = True
        cpus = int(ray.cluster_resources().get("CPU", 0))
        if cpus < 1:
            self.close()
            raise ValueError(f"--address {address}: the Ray cluster has no CPUs")
        self.cluster_cpus = cpus
        if workers is not None and workers > cpus:
            # more tasks at once than CPUs only queue: refused as it is without a cluster
            self.close()
            raise ValueError(f"--workers must be <= {cpus} (the Ray cluster's CPUs), got {workers}")
        self.workers = int(workers) if workers is not None else cpus
        # queue one task ahead per worker, unless that would run more than --workers at once
        self.window = self.workers if self.workers < cpus else 2 * self.workers

    # --- running ------------------------------------------------------------------------------
    def block_for(self, n: int, cfg=None) -> int:
        """Episodes per task for ``n`` episodes: about four tasks per worker (so that uneven
        tasks even out and the last round is short), at most :data:`MAX_BLOCK` and what fits
        :data:`TASK_BYTES` of the config's draws."""
        if self.task_episodes is not None:
            return self.task_episodes
        cap = MAX_BLOCK
        if cfg is not None:
            cap = min(cap, max(1, TASK_BYTES // max(1, cfg.episode_bytes())))
        return max(1, min(cap, math.ceil(n / (4 * self.workers))))

    def map_batches(self, cfg, gains, seeds, block):
        seeds = list(seeds)
        block = max(1, int(block))
        g = np.asarray(gains, dtype=float)
        if g.ndim == 3 and g.shape[0] != len(seeds):
            raise ValueError(f"gains has {g.shape[0]} gain sets for {len(seeds)} seeds")
        if not seeds:
            return
        from exo_gym.sim import limits

        cfg_ref = ray.put(_InBand(cfg))
        limited = limits.limits_enabled()
        task = _run_block.options(max_retries=self.max_retries)

        def submit(start: int):
            stop = min(len(seeds), start + block)
            gb = g if g.ndim == 2 else np.ascontiguousarray(g[start:stop])
            return task.remote(cfg_ref, gb, seeds[start:stop], limited)

        yield from self._ordered(submit, range(0, len(seeds), block))

    def map(self, fn: Callable, calls: Iterable[tuple]) -> Iterator:
        """``fn(*args)`` for each ``args`` of ``calls`` as Ray tasks (one CPU, numba at one thread),
        results in order.  ``fn`` must be a module-level function; an argument object shared by
        several calls (a config, a policy) is shipped once."""
        from exo_gym.sim import limits

        limited = limits.limits_enabled()
        task = _call.options(max_retries=self.max_retries)
        shipped: dict[int, tuple] = {}      # id -> (object, ref): the object keeps its id alive

        def ship(a):
            if a is None or isinstance(a, (bool, int, float, str, bytes)):
                return a
            if id(a) not in shipped:
                shipped[id(a)] = (a, ray.put(_InBand(a)))
            return shipped[id(a)][1]

        from exo_gym.control.plugins import loaded_files

        files = loaded_files()

        def submit(args):
            return task.remote(fn, limited, files, *(ship(a) for a in args))

        for _, out in self._ordered(submit, calls):
            yield out

    def _ordered(self, submit: Callable, items: Iterable) -> Iterator:
        """``(item, result)`` of ``submit(item)``'s task for each item, in order, with at most
        :attr:`window` tasks in flight.  Cancels what is in flight if the caller stops (an
        exception, Ctrl-C, or leaving the loop early)."""
        items = iter(items)
        queue: list = []                     # submitted items, in order: [item, ref, result?]
        pending: dict = {}                   # ref -> its entry of queue
        more = True
        try:
            while True:
                # keep the window full; buffer at most a few windows ahead of the oldest result
                while more and len(pending) < self.window and len(queue) < 4 * self.window:
                    try:
                        item = next(items)
                    except StopIteration:
                        more = False
                        break
                    entry = [item, submit(item), None]
                    queue.append(entry)
                    pending[entry[1]] = entry
                if not queue:
                    return
                head = queue[0]
                if head[1] in pending:
                    # a short timeout keeps the driver responsive to Ctrl-C
                    ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                    for ref in ready:
                        entry = pending.pop(ref)
                        entry[2], node = self._get(ref)
                        self.tasks_by_node[node] = self.tasks_by_node.get(node, 0) + 1
                    continue
                queue.pop(0)
                yield head[0], head[2]
        except BaseException:
            for ref in pending:
                with contextlib.suppress(Exception):
                    ray.cancel(ref)
            raise

    @staticmethod
    def _get(ref):
        """A finished task's result; its exception as the simulation raised it (what ``local``
        would raise), chained to Ray's report with the worker's traceback."""
        try:
            # bytes our own task (_run_block, _call) returned through the cluster's object store,
            # never a file a user opens; ray.get deserializes every Ray object this way anyway
            return pickle.loads(ray.get(ref))
        except ray.exceptions.RayTaskError as exc:
            cause = getattr(exc, "cause", None)
            if isinstance(cause, Exception):
                raise cause from exc
            raise
        except ray.exceptions.RayError as exc:
            raise RuntimeError(f"a Ray task failed and was not retried or failed every retry: "
                               f"{first_line(exc)}") from exc

    # --- bookkeeping --------------------------------------------------------------------------
    def describe(self) -> dict:
        out = {"backend": self.name, "workers": self.workers, "address": self.address or "local",
               "ray": ray.__version__, "tasks_by_node": dict(self.tasks_by_node)}
        if ray.is_initialized():
            out["nodes"] = sum(1 for n in ray.nodes() if n.get("Alive"))
            out["cluster_cpus"] = int(ray.cluster_resources().get("CPU", 0))
        return out

    def close(self) -> None:
        """Disconnect from Ray (and stop the private cluster) if this backend connected."""
        if self._owner and ray.is_initialized():
            ray.shutdown()
        self._owner = False
