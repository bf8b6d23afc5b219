"""The one contract every backend keeps: :class:`Backend`.

:mod:`exo_gym.sim.backend` (the local backend and the chooser) and
:mod:`exo_gym.sim.ray_backend` both build on it, and neither imports the other's module
for it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator

import numpy as np

__all__ = ["Backend", "_block_gains"]


class Backend:
    """Runs batches of episodes; subclasses say where.

    Attributes
    ----------
    name : str
        ``"local"`` or ``"ray"``.
    workers : int
        Episodes run at once (threads locally, one-CPU tasks on Ray).
    remote : bool
        True when :meth:`SimConfig.run_batch` should hand its batches to this backend.
    """

    name = "base"
    remote = False
    workers = 1

    def map_batches(self, cfg, gains: np.ndarray, seeds: list, block: int) -> Iterator[tuple[int, object]]:
        """Run episodes in blocks; yield ``(start, Metrics)`` per block, in index order.

        Parameters
        ----------
        cfg : SimConfig
        gains : numpy.ndarray, shape (NGAIN, 3) shared by every episode, or (B, NGAIN, 3)
        seeds : list of int or None, length B
        block : int
            Episodes per block (the last may be shorter).
        """
        raise NotImplementedError

    def run_batch(self, cfg, gains: np.ndarray, seeds: list):
        """All of ``map_batches`` as one :class:`~exo_gym.sim.metrics.Metrics`, in index order."""
        from exo_gym.sim.metrics import Metrics

        seeds = list(seeds)
        if not seeds:
            from exo_gym import fields as fl
            from exo_gym.sim.metrics import from_states

            return from_states(np.empty((0, fl.NSTATE)), cfg.dt)
        parts = self.map_batches(cfg, gains, seeds, self.block_for(len(seeds), cfg))
        return Metrics.concat(m for _, m in parts)

    def block_for(self, n: int, cfg=None) -> int:
        """Episodes per block for ``n`` episodes of ``cfg`` when a caller has no preference: the
        whole batch locally (one kernel call on all threads); on Ray, blocks that keep every worker
        busy and amortise a task's overhead (:meth:`RayBackend.block_for`)."""
        return max(1, n)

    def map(self, fn: Callable, calls: Iterable[tuple]) -> Iterator:
        """``fn(*args)`` for each ``args`` of ``calls``, results in order.  ``fn`` must be a
        module-level function (Ray imports it on the workers)."""
        for args in calls:
            yield fn(*args)

    def describe(self) -> dict:
        """What the backend is, for logs and ``timing.json`` (never for result files)."""
        return {"backend": self.name, "workers": self.workers}

    def close(self) -> None:
        """Release what the backend holds."""

    def __enter__(self) -> Backend:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _block_gains(gains: np.ndarray, start: int, stop: int) -> np.ndarray:
    """Gains of episodes ``start:stop`` as a writable (B, NGAIN, 3) array: numba compiles a
    kernel anew for a read-only array (a broadcast view is one), which would take a minute."""
    g = np.asarray(gains, dtype=float)
    if g.ndim == 2:
        return np.repeat(g[None], stop - start, axis=0)
    return g[start:stop]
