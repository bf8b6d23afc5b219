"""Where a command's episodes run: this machine's cores (``local``) or a Ray cluster (``ray``).

Every command that runs many episodes takes ``--backend local|ray``, ``--address ADDR`` and
``--workers N`` (:func:`exo_gym.cli.options.add_backend_options`) and runs inside
:func:`use_backend`, in the manner of ``joblib.parallel_backend``::

    from exo_gym.sim.backend import make_backend, use_backend

    with use_backend(make_backend("ray", workers=8)) as be:
        ...   # every SimConfig.run_batch without recording now runs as Ray tasks

Same seed, same bytes
    An episode's metrics depend only on its SimConfig, gains and seed: the batch kernel runs
    each episode on its own (``prange`` over episodes), so the batch it ran in, the task, the
    worker and the node do not matter (tests compare the bytes).  Every backend returns
    episodes in index order, and every reduction downstream runs in that order.

Backends
    :class:`LocalBackend` runs :meth:`SimConfig.run_batch` in this process on ``workers``
    numba threads.  :class:`exo_gym.sim.ray_backend.RayBackend` (the ``cluster`` extra) cuts
    a batch into tasks of whole blocks of episodes, each run by the same batch kernel on a Ray
    worker that keeps its compiled kernel warm between tasks.  Nothing imports Ray unless the
    ``ray`` backend is chosen.
"""

from __future__ import annotations

import contextlib

import numpy as np

from exo_gym.sim.backend_protocol import Backend, _block_gains

__all__ = ["BACKENDS", "Backend", "LocalBackend", "make_backend", "use_backend", "current_backend"]

#: The backends ``--backend`` accepts.
BACKENDS = ("local", "ray")

_CURRENT: list[Backend] = []


class LocalBackend(Backend):
    """This process, on ``workers`` numba threads (default: all of numba's).

    Parameters
    ----------
    workers : int, optional
        Threads of the batch kernel, in ``[1, NUMBA_NUM_THREADS]``.
    """

    name = "local"

    def __init__(self, workers: int | None = None):
        import numba

        most = numba.config.NUMBA_NUM_THREADS
        if workers is None:
            workers = numba.get_num_threads()
        bad = isinstance(workers, bool) or not isinstance(workers, (int, np.integer))
        if bad or not 1 <= workers <= most:
            raise ValueError(f"--workers must be an integer in [1, {most}] (NUMBA_NUM_THREADS) for the local "
                             f"backend, got {workers!r}")
        self.workers = int(workers)
        self._previous = numba.get_num_threads()
        numba.set_num_threads(self.workers)

    def map_batches(self, cfg, gains, seeds, block):
        seeds = list(seeds)
        for start in range(0, len(seeds), max(1, int(block))):
            stop = min(len(seeds), start + max(1, int(block)))
            yield start, cfg.run_batch(_block_gains(gains, start, stop), seeds[start:stop]).metrics

    def close(self) -> None:
        import numba

        numba.set_num_threads(self._previous)


def make_backend(name: str = "local", address: str | None = None, workers: int | None = None,
                 **options) -> Backend:
    """The backend ``--backend name`` names.

    Parameters
    ----------
    name : {"local", "ray"}
    address : str, optional
        A running Ray cluster to join (``ray start --head`` prints it); without it ``ray``
        starts a cluster on this machine.  Only for ``ray``.
    workers : int, optional
        Episodes at once: numba threads locally, concurrent one-CPU tasks on Ray (default:
        the cluster's CPUs).
    **options
        Further options of the Ray backend (:class:`~exo_gym.sim.ray_backend.RayBackend`).
    """
    if name not in BACKENDS:
        raise ValueError(f"--backend must be one of {list(BACKENDS)}, got {name!r}")
    if name == "local":
        if address is not None:
            raise ValueError("--address needs --backend ray")
        return LocalBackend(workers)
    try:
        import ray  # noqa: F401
    except ImportError:
        raise ValueError("--backend ray needs Ray: pip install 'exo-gym[cluster]'") from None
    from exo_gym.sim.ray_backend import RayBackend

    return RayBackend(address=address, workers=workers, **options)


def current_backend() -> Backend | None:
    """The backend of the innermost :func:`use_backend`, or None."""
    return _CURRENT[-1] if _CURRENT else None


@contextlib.contextmanager
def use_backend(backend: Backend):
    """Run every unrecorded :meth:`SimConfig.run_batch` inside the block on ``backend``, and close
    it at the end."""
    _CURRENT.append(backend)
    try:
        yield backend
    finally:
        _CURRENT.pop()
        backend.close()
