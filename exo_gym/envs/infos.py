"""What the batch core returns, and the infos of one row.

:class:`CoreStep`, :class:`CoreReset` and :class:`EpisodeEnd` are the results of
:class:`~exo_gym.envs.core.ExoLegCore`'s steps and resets; :func:`row_info` and
:func:`end_info` turn a row of them into the ``info`` dict of ``ExoLegEnv``;
:class:`InfoBuilder` builds the same dict for the single env's fast step.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from exo_gym.envs._compiled import M_CI, M_EN, M_RMSE

__all__ = ["EpisodeEnd", "CoreStep", "CoreReset", "InfoBuilder", "row_info", "end_info"]


class EpisodeEnd(NamedTuple):
    """Rows whose episode ended in a step, with their J and failures.

    Their RMSE, CI and EN are the metrics row of the step (:attr:`CoreStep.met`);
    :func:`exo_gym.sim.metrics.from_states` of ``core.states[rows]`` gives the rest of
    :class:`~exo_gym.sim.metrics.Metrics` until the rows are reset.
    """

    rows: np.ndarray         #: (n,) row indices
    j: np.ndarray            #: (n,) J of each episode (the penalty for a failure)
    failed: np.ndarray       #: (n,) bool
    fail_reason: list        #: n str (``""`` if the episode did not fail)
    fail_time: np.ndarray    #: (n,) s (NaN if the episode did not fail)


class CoreStep(NamedTuple):
    """What :meth:`~exo_gym.envs.core.ExoLegCore.step` returns (fresh arrays, safe to keep)."""

    obs: np.ndarray      #: (B, n_obs) float32: every row's observation after the step
    met: np.ndarray      #: (B, MET): per-row metrics, reward (column M_REWARD) and status (M_STATUS)
    gains: np.ndarray    #: (B, NGAIN, 3): the gains the actions mapped to
    end: EpisodeEnd | None   #: the rows whose episode ended in this step, None if none did


class CoreReset(NamedTuple):
    """What :meth:`~exo_gym.envs.core.ExoLegCore.reset_rows` returns for the rows it reset (in order)."""

    obs: np.ndarray      #: (n, n_obs) float32 first observations
    met: np.ndarray      #: (n, MET) metrics at t = 0 (zeros), reward 0, status RUNNING
    gains: np.ndarray    #: (n, NGAIN, 3) the initial gains
    scenario_seeds: list  #: n ints: the scenario seed of each new episode


class InfoBuilder:
    """The single env's info from an iterator over its step's block
    (:meth:`~exo_gym.envs.core.ExoLegCore.step_row0`).

    ``build(rows)`` is a function generated for the controller's gain names: one dict display
    whose entries take ``next(rows)`` in order (RMSE, CI, EN, then each gain).  It builds the
    info in about 0.75 us, 0.35 us less than a loop or ``dict(zip(names, rows))`` around the
    same row views: a third of a microsecond of the step's Python overhead.  Pickled as its names
    (a generated function cannot be pickled).
    """

    __slots__ = ("names", "build")

    def __init__(self, names: tuple) -> None:
        if not all(isinstance(n, str) for n in names):
            raise TypeError("gain names must be strings")
        self.names = tuple(names)
        gains = ", ".join(f"{n!r}: nxt(rows)" for n in self.names)      # repr: a valid str literal
        src = ("def build(rows, nxt=next):\n"
               "    return {'rmse_deg': nxt(rows), 'chattering_index': nxt(rows), "
               f"'control_energy': nxt(rows), 'gains': {{{gains}}}, 'failed': False}}\n")
        namespace: dict = {}
        # as dataclasses build their __init__: source made from the validated names alone (each a
        # str literal by repr), never from a file or a user's text
        exec(compile(src, "<exo_gym.envs.infos info builder>", "exec"), namespace)   # noqa: S102
        self.build = namespace["build"]

    def __reduce__(self):
        return InfoBuilder, (self.names,)


def row_info(met_row: np.ndarray, gains_row: np.ndarray, gain_rows: tuple) -> dict:
    """The info of one row's step or reset, from its metrics row and (NGAIN, 3) gain array.

    Keys: ``rmse_deg``, ``chattering_index``, ``control_energy`` (views of ``met_row``),
    ``gains`` (name -> per-joint array, for each (name, row) of ``gain_rows``) and
    ``failed`` (False; see :func:`end_info`).
    """
    return {"rmse_deg": met_row[M_RMSE:M_RMSE + 3], "chattering_index": met_row[M_CI:M_CI + 3],
            "control_energy": met_row[M_EN:M_EN + 3],
            "gains": {name: gains_row[row] for name, row in gain_rows}, "failed": False}


def end_info(info: dict, end: EpisodeEnd, i: int) -> dict:
    """Add the end of episode ``i`` of ``end`` to a row's info: ``J`` and, after a failure,
    ``failed`` True, ``fail_reason`` and ``fail_time`` (s)."""
    info["J"] = float(end.j[i])
    if end.failed[i]:
        info["failed"] = True
        info["fail_reason"] = end.fail_reason[i]
        info["fail_time"] = float(end.fail_time[i])
    return info
