"""The episode batch of ``ExoLeg-v0``: B episodes' kernel inputs and states, their resets and steps.

:class:`EpisodeBatch` is the part of :class:`~exo_gym.envs.core.ExoLegCore` that holds the
per-row arrays of the kernel (states, plant, exogenous torques, noise, recording), starts
episodes in rows (:meth:`~EpisodeBatch.reset_rows`: the scenario's draws), and advances every
running row by one segment (:meth:`~EpisodeBatch.step`: one decision interval, or a whole
episode in episodic mode) with one kernel call for the batch, or several of
:func:`chunk_steps` control steps for a long segment, so Ctrl-C takes effect between them.

:meth:`~EpisodeBatch.step_row0` is the single env's schedule step: the same per-row compiled
code as :meth:`~EpisodeBatch.step` (see :mod:`exo_gym.envs._compiled`) in two calls with its
constants in one vector.  It is kept because it is measured about 1.45x the single env's
schedule steps/s of a batch of one through :meth:`~EpisodeBatch.step` (the tests check that
both agree to the bit); the episodic single env runs through :meth:`~EpisodeBatch.step`.

The batch reads its configuration from the attributes :class:`~exo_gym.envs.core.ExoLegCore`
sets before :meth:`~EpisodeBatch._allocate` (``sim``, ``mode``, ``n_steps``, the compiled
step's constants, the :class:`~exo_gym.envs.actions.ActionMap` and the
:class:`~exo_gym.envs.observation.ContextObservation`).
"""

from __future__ import annotations

import numpy as np

from exo_gym import fields as fl
from exo_gym.envs._compiled import (
    B_GAINS,
    ENDED,
    FAILED,
    M_REWARD,
    M_STATUS,
    MET,
    RUNNING,
    SNAP,
    after_row0,
    after_segment,
    batch_stops,
    before_row0,
    before_segment,
    episode_end,
    row0_consts,
)
from exo_gym.envs.infos import CoreReset, CoreStep, EpisodeEnd, InfoBuilder, end_info
from exo_gym.physics.model import NPAR
from exo_gym.sim.config import SimConfig

__all__ = ["EpisodeBatch", "chunk_steps"]

_ROW0 = np.zeros(1, dtype=np.intp)
_S_K = fl.S_K
#: CoreStep without NamedTuple's Python-level __new__ (a few tenths of a us per step)
_new_tuple = tuple.__new__
#: step_row0's allocations without two attribute lookups each
_empty = np.empty
_F32 = np.dtype(np.float32)


def chunk_steps(sim: SimConfig, batch: int) -> int:
    """Control steps per kernel call for ``batch`` episodes run together:
    :meth:`SimConfig.chunk_steps <exo_gym.sim.config.SimConfig.chunk_steps>` (about
    :data:`~exo_gym.sim.limits.KERNEL_CHUNK_RK4` RK4 steps per core and call, so Ctrl-C takes
    effect between calls), at most the episode.  A 10 s episode is one call.

    Parameters
    ----------
    sim : SimConfig
    batch : int
        Episodes per call.

    Returns
    -------
    int
        At least 1, at most ``sim.n_steps``.
    """
    return min(sim.chunk_steps(batch), sim.n_steps)


class EpisodeBatch:
    """The episodes of a batch: per-row kernel arrays, resets and steps (see the module).

    Not built on its own: :class:`~exo_gym.envs.core.ExoLegCore` is one, configured.
    """

    def _allocate(self, record: bool) -> None:
        """Per-row kernel inputs and states, sized for the scenario's channels."""
        n, sim, sc = self.num_rows, self.sim, self.sim.scenario
        steps = self.n_steps
        self.states = np.zeros((n, fl.NSTATE))
        self.plant = np.zeros((n, NPAR))
        self.nom = np.broadcast_to(sim.nom_vec, (n, NPAR)).copy()
        # the scenario's exogenous channels, as SimConfig.episode_inputs produces them
        self.exo = np.zeros((n, steps if (sc.has_muscle or sc.has_spasms) else 0, 3))
        self.noise = np.zeros((n, steps if any(sc.noise_std_deg) else 0, 3))
        self.rec = np.zeros((n, 5, steps if record else 0, 3))
        self.scenario_seeds = np.zeros(n, dtype=np.int64)
        self.ref_index = np.zeros(n, dtype=np.int64)     # each row's reference in a set (refset)
        self.ended = np.ones(n, dtype=bool)
        self._obs_shape = (n, self.observation_space.shape[0])
        self._gains_shape = (n, fl.NGAIN, 3)
        self.context = np.zeros(self._obs_shape, np.float32)
        self._u = np.empty((n, self.dim))
        self._snap = np.empty((n, SNAP))
        self._stops = np.zeros(n, dtype=np.int64)      # run_batch_rows' per-row stops (reused)
        self._end_met = np.empty((n, MET))             # episode_end's metrics columns (schedule)
        self._gain_names = tuple(name for name, _ in self.gain_rows)
        self._bind()

    def _bind(self) -> None:
        """The kernel module and the row views of a batch of one (rebuilt after unpickling)."""
        self.kernel = self.sim.kernel
        if self.num_rows == 1:
            self._st0 = self.states[0]
            self._row0_tail = (self.plant[0], self.nom[0], self.exo[0], self.noise[0], self._ref, self.rec[0])

    # pickle stores a view as a copy and cannot store a module: rebuild both
    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in ("kernel", "_st0", "_row0_tail")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._bind()

    def _episode_inputs(self, rng: np.random.Generator, scenario_seed: int | None) -> tuple:
        """(scenario_seed, state0, plant_vec, exo, noise, draw) of a new episode (shared arrays)."""
        if scenario_seed is None:
            scenario_seed = int(rng.integers(2**63))
        if self._nominal_inputs is not None:    # nothing is drawn: reuse the inputs
            return (scenario_seed, *self._nominal_inputs)
        return (scenario_seed, *self.sim.episode_inputs(scenario_seed))

    def reset_rows(self, rows, rngs, scenario_seeds=None, u0=None) -> CoreReset:
        """Start new episodes in ``rows``.

        Parameters
        ----------
        rows : array_like of int
            Rows to reset, each once.
        rngs : sequence of numpy.random.Generator
            One per row: draws the row's scenario seed unless it is pinned.
        scenario_seeds : sequence of (int or None), optional
            One per row: the scenario seed to use (None: draw one).
        u0 : numpy.ndarray, shape (len(rows), dim), optional
            Initial gain coordinates (schedule mode; default 0, the base gains).

        Returns
        -------
        CoreReset
        """
        rows = np.asarray(rows, dtype=np.intp)
        seeds = []
        draws = []
        if self.refset is not None:
            self._reset_set_rows(rows, rngs, scenario_seeds, seeds, draws)
        elif self._nominal_inputs is not None:
            # nothing is drawn: only the seeds are per row (each row's own generator, as the
            # single env draws it); the inputs are copied to all rows at once
            for i in range(rows.size):
                s = None if scenario_seeds is None else scenario_seeds[i]
                seeds.append(int(rngs[i].integers(2**63)) if s is None else s)
            st, pv, exo, noise, draw = self._nominal_inputs
            self.states[rows] = st
            self.plant[rows] = pv
            if exo.shape[0]:
                self.exo[rows] = exo
            if noise.shape[0]:
                self.noise[rows] = noise
            draws = [draw] * rows.size
        else:
            for i, b in enumerate(rows):
                sseed, st, pv, exo, noise, draw = self._episode_inputs(
                    rngs[i], None if scenario_seeds is None else scenario_seeds[i])
                self._put_row(b, st, pv, exo, noise)
                seeds.append(sseed)
                draws.append(draw)
        if self.rec.shape[2]:
            self.rec[rows] = 0.0
        self.scenario_seeds[rows] = seeds
        u0 = np.zeros((rows.size, self.dim)) if u0 is None else u0
        states = self.states[rows]
        g, u, snap = self.action_map.map(u0, states)
        self.ended[rows] = False
        if self.refset is not None:
            ctx = self.refset.contexts
            obs = np.stack([ctx[k](d) for k, d in zip(self.ref_index[rows].tolist(), draws, strict=True)])
            self.context[rows] = obs
            return CoreReset(obs, np.zeros((rows.size, MET)), g, seeds)
        if self.mode == "episodic":
            obs = np.stack([self._context(d) for d in draws])
            self.context[rows] = obs
            return CoreReset(obs, np.zeros((rows.size, MET)), g, seeds)
        obs = np.empty((rows.size, self.observation_space.shape[0]), np.float32)
        met = np.empty((rows.size, MET))
        after_segment(states, self._index, snap, u, self._params, obs, met)
        return CoreReset(obs, met, g, seeds)

    def _reset_set_rows(self, rows, rngs, scenario_seeds, seeds: list, draws: list) -> None:
        """:meth:`reset_rows` with a set of references: each row's seed (drawn from its generator
        as without a set), then its reference from the seed (:meth:`ReferenceSet.draw`), then the
        inputs of that reference's settings."""
        rs = self.refset
        for i, b in enumerate(rows):
            s = None if scenario_seeds is None else scenario_seeds[i]
            sseed = int(rngs[i].integers(2**63)) if s is None else s
            k = rs.draw(sseed)
            st, pv, exo, noise, draw = rs.inputs(k, sseed)
            self.ref_index[b] = k
            self._put_row(b, st, pv, exo, noise)
            seeds.append(sseed)
            draws.append(draw)

    def _put_row(self, b: int, state, plant, exo, noise) -> None:
        """Row ``b``'s episode inputs into the batch arrays (exo and noise only where the
        scenario draws them)."""
        self.states[b] = state
        self.plant[b] = plant
        if exo.shape[0]:
            self.exo[b] = exo
        if noise.shape[0]:
            self.noise[b] = noise

    def reference_names(self, rows) -> list[str]:
        """The references the episodes of ``rows`` track (a set's names; else the one reference's)."""
        if self.refset is None:
            return [str(self.sim.ref.describe().get("name", self.sim.ref.name))] * len(rows)
        return [self.refset.names[k] for k in self.ref_index[np.asarray(rows, dtype=np.intp)].tolist()]

    def step(self, actions: np.ndarray) -> CoreStep:
        """Advance every running row by one decision interval (episodic: one episode).

        Parameters
        ----------
        actions : numpy.ndarray, shape (B, dim)
            One action per row (those of ended rows are mapped but not applied), float64
            or float32 (:func:`action_array` makes other real dtypes so).

        Returns
        -------
        CoreStep
            Rows that had ended before the step keep their state; their entries are
            not meaningful.

        Raises
        ------
        ValueError
            If an action is not finite (nothing is run).
        KeyboardInterrupt
            Between the kernel calls of a long segment (see Notes of the class); the rows
            are then part-way through the segment.
        """
        g = np.empty(self._gains_shape)
        u, snap = self._u, self._snap
        if not before_segment(actions, self._table, self._base, self.states, self._index, g, u, snap):
            self.action_map.not_finite(actions)
        # the rows that run: those not ended before the step (the kernel calls leave `ended` alone)
        ran = np.flatnonzero(~self.ended) if self._episodic else None
        self._advance_batch(g)
        if self._episodic:
            return self._finish_episodes(g, ran)
        obs = np.empty(self._obs_shape, np.float32)
        met = np.empty((self.num_rows, MET))
        if after_segment(self.states, self._index, snap, u, self._params, obs, met):
            # some row is not running: those that ran in this step (not ended before) have just ended
            ended = np.flatnonzero((met[:, M_STATUS] != RUNNING) & ~self.ended)
            if ended.size:
                self.ended[ended] = True
                return _new_tuple(CoreStep, (obs, met, g, self.episode_end(ended)))
        return _new_tuple(CoreStep, (obs, met, g, None))

    def step_row0(self, action: np.ndarray) -> tuple:
        """The single env's schedule step (a batch of one, row 0 running).

        Parameters
        ----------
        action : numpy.ndarray, shape (dim,)
            float64 or float32.

        Returns
        -------
        tuple
            (observation (n_obs,), reward, terminated, truncated, info of the row), as
            ``ExoLegEnv.step`` returns them; an ended episode's info holds its end
            (:func:`~exo_gym.envs.infos.end_info`) and sets ``ended[0]``.

        Raises
        ------
        ValueError
            If the action is not finite (nothing is run).

        Notes
        -----
        :meth:`step` and :func:`~exo_gym.envs.infos.row_info` of a batch of one in two compiled calls
        (:func:`~exo_gym.envs._compiled.before_row0`, :func:`~exo_gym.envs._compiled.after_row0`:
        the same per-row code as :func:`before_segment` and :func:`after_segment`) around the
        kernel call, with their constants in one vector.  The info's arrays are rows of one
        fresh block (RMSE, CI, EN, then the gains the kernel reads), so the step allocates two
        arrays and makes 4 + G views; a numpy view or a numba argument costs about 0.1 us of a
        step whose Python part is a few microseconds (``exo-gym bench``: ``single_env_overhead_us``).
        """
        try:
            c, w, info_of, blk_shape, n_obs, one_call = self._row0_step
        except AttributeError:
            c, w, info_of, blk_shape, n_obs, one_call = self._prepare_row0()
        st = self._st0
        blk = _empty(blk_shape)      # fresh every step: the info's arrays are its rows
        stop = before_row0(action, st, c, blk, w)
        if stop < 0:
            self.action_map.not_finite(action[None])
        g0 = blk[B_GAINS:]
        if one_call:
            self.kernel.run_segment(st, stop, self._cfg, g0, *self._row0_tail)
        else:
            self._run_row0_chunked(stop, g0)
        obs = _empty(n_obs, _F32)
        reward, status = after_row0(st, c, w, obs, blk)
        info = info_of.build(iter(blk))     # rows: RMSE, CI, EN, then the gains in gain_rows order
        if status == RUNNING:
            return obs, reward, False, False, info
        self.ended[0] = True
        end_info(info, self.episode_end(_ROW0), 0)
        return obs, reward, status == FAILED, status != FAILED, info

    def _prepare_row0(self) -> tuple:
        """Build the constants and scratch of :meth:`step_row0` (on its first call).

        Returns
        -------
        tuple
            ``_row0_step``: the consts of :func:`~exo_gym.envs._compiled.row0_consts`, the work
            vector (dim + SNAP,), the :class:`~exo_gym.envs.infos.InfoBuilder`, the block's shape, the
            observation's size and whether a segment is one kernel call.  One attribute (its
            load and unpacking cost less than six), picklable (no view of ``states``).
        """
        if self.num_rows != 1 or self._episodic:
            raise ValueError("step_row0 is the step of a schedule-mode batch of one")
        if tuple(r for _, r in self.gain_rows) != tuple(range(len(self.gain_rows))):
            # the info's gains are the block's rows in order (see _InfoBuilder)
            raise ValueError("gain_rows must be the gain array's first rows, in order")
        consts = row0_consts(self.dim, self._stride, self._index, self._params, self._base, self._table)
        self._row0_step = (consts, np.zeros(self.dim + SNAP), InfoBuilder(self._gain_names),
                      (B_GAINS + self._base.shape[0], 3), self.observation_space.shape[0],
                      self._stride <= self._chunk)
        return self._row0_step

    def _advance_batch(self, g: np.ndarray) -> None:
        """Advance the running rows of a batch (B > 1) by one segment in one kernel call (or in
        calls of ``chunk`` steps for a long segment)."""
        if self.refset is not None:
            self._advance_set(g)
            return
        st = self.states
        args = (self._cfg, g, self.plant, self.nom, self.exo, self.noise, self._ref, self.rec)
        stride = self._stride
        if stride <= self._chunk:
            # in step (the usual case): rows that ended stay put by themselves (failed, or at
            # the last step), so one stop serves the batch; else one stop per row
            stop = batch_stops(st, _S_K, self.ended, stride, self.n_steps, self._stops)
            if stop >= 0:
                self.kernel.run_batch(st, stop, *args)
            elif stop == -2:
                self.kernel.run_batch_rows(st, self._stops, *args)
            return
        ran = np.flatnonzero(~self.ended)
        if not ran.size:
            return
        k0 = st[:, _S_K]
        t = k0[ran]
        chunk = self._chunk
        if t.min() == t.max():
            k = int(t[0])
            stop = min(k + stride, self.n_steps)
            while k < stop:         # a long segment in calls of `chunk` steps (bit-identical)
                k = min(k + chunk, stop)
                self.kernel.run_batch(st, k, *args)
                if np.all(st[ran, fl.S_FAIL] != 0.0):
                    break
            return
        start = k0.astype(np.int64)
        stops = np.where(~self.ended, np.minimum(start + stride, self.n_steps), start)
        j = 1
        while True:
            cut = np.minimum(start + j * chunk, stops)
            self.kernel.run_batch_rows(st, cut, *args)
            if np.array_equal(cut, stops) or np.all(st[ran, fl.S_FAIL] != 0.0):
                return
            j += 1

    def _advance_set(self, g: np.ndarray) -> None:
        """:meth:`_advance_batch` with a set of references: one kernel call (or one per chunk) per
        reference that running rows track, with per-row stops that hold every other row still
        (a row's stop at its own step: the kernel leaves it alone), so each row runs on its own
        reference exactly as a batch of that reference alone would run it."""
        st = self.states
        start = st[:, _S_K].astype(np.int64)
        running = ~self.ended
        for k in np.unique(self.ref_index[running]).tolist():
            mine = running & (self.ref_index == k)
            stops = np.where(mine, np.minimum(start + self._stride, self.n_steps), start)
            args = (self.refset.cfgs[k], g, self.plant, self.nom, self.exo, self.noise,
                    self.refset.refs[k], self.rec)
            j = 1
            while True:         # in calls of `chunk` steps, so Ctrl-C is seen between them
                cut = np.minimum(start + j * self._chunk, stops)
                self.kernel.run_batch_rows(st, cut, *args)
                if np.array_equal(cut, stops) or np.all(st[mine, fl.S_FAIL] != 0.0):
                    break
                j += 1

    def _run_row0_chunked(self, stop: int, gains: np.ndarray) -> None:
        """A batch of one: the segment to ``stop`` in kernel calls of ``chunk`` steps each."""
        st = self._st0
        k = int(st[_S_K])
        while k < stop:
            k = min(k + self._chunk, stop)
            self.kernel.run_segment(st, k, self._cfg, gains, *self._row0_tail)
            if st[fl.S_FAIL] != 0.0:
                break

    def _finish_episodes(self, g: np.ndarray, ran: np.ndarray) -> CoreStep:
        """Episodic mode: the metrics, reward -J and status of the rows whose episode just ran."""
        met = np.zeros((self.num_rows, MET))
        if not ran.size:
            return CoreStep(self.context.copy(), met, g, None)
        end = self.episode_end(ran, met)
        met[ran, M_REWARD] = -end.j
        met[ran, M_STATUS] = np.where(end.failed, FAILED, ENDED)
        self.ended[ran] = True
        return CoreStep(self.context.copy(), met, g, end)

    def episode_end(self, rows, met: np.ndarray | None = None) -> EpisodeEnd:
        """J and failures of ``rows`` (from their kernel states; compiled, see
        :func:`exo_gym.envs._compiled.episode_end`).

        Parameters
        ----------
        rows : array_like of int
        met : numpy.ndarray, shape (B, MET), optional
            Receives the rows' RMSE, CI and EN (columns M_RMSE, M_CI, M_EN).
        """
        rows = np.asarray(rows, dtype=np.intp)
        n = rows.size
        j = np.empty(n)
        code = np.empty(n, np.int64)
        fail_time = np.empty(n)
        met = self._end_met if met is None else met
        if self.refset is None:
            episode_end(self.states, rows, self._end_fields, self._jparams, met, j, code, fail_time)
        else:       # J with the scales and penalty of each row's reference
            ks = self.ref_index[rows]
            for k in np.unique(ks).tolist():
                at = np.flatnonzero(ks == k)
                jk, ck, fk = np.empty(at.size), np.empty(at.size, np.int64), np.empty(at.size)
                episode_end(self.states, rows[at], self._end_fields, self.refset.jparams[k], met, jk, ck, fk)
                j[at], code[at], fail_time[at] = jk, ck, fk
        return EpisodeEnd(rows, j, code != 0, [fl.FAIL_REASONS[c] for c in code.tolist()], fail_time)
