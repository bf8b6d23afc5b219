"""Native vector form of ``ExoLeg-v0``: N episodes advanced by one batched kernel call per step."""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from exo_gym.envs._compiled import info_block, step_outcome
from exo_gym.envs.actions import check_reset_seed
from exo_gym.envs.core import MET, ExoLegCore, action_array, is_int
from exo_gym.envs.exo_leg import JsonSpec, render_row

__all__ = ["ExoLegVectorEnv", "INFO_MODES"]

#: The ``infos`` argument's values (see :class:`ExoLegVectorEnv`).
INFO_MODES = ("full", "ends")


def _reset_mask(mask, n: int) -> np.ndarray:
    """``options["reset_mask"]`` checked as ``SyncVectorEnv`` checks it, in its words (its tests
    assert them, backquotes included); all True if None."""
    if mask is None:
        return np.ones(n, dtype=bool)
    if not isinstance(mask, np.ndarray):
        raise TypeError(f"`options['reset_mask']` must be a numpy array, got {type(mask)}")
    if mask.shape != (n,):
        raise ValueError(f"`options['reset_mask']` must have shape `({n},)`, got {mask.shape}")
    if mask.dtype != np.bool_:
        raise TypeError(f"`options['reset_mask']` must have `dtype=np.bool_`, got {mask.dtype}")
    if not mask.any():
        raise ValueError("`options['reset_mask']` must contain a boolean array with at least one True "
                         f"value, got reset_mask={mask}")
    return mask


def _per_env(value, n: int, name: str, offset: bool = False) -> list:
    """One value per sub-environment from None, an integer (``+ i`` with ``offset``) or n values."""
    if value is None:
        return [None] * n
    if is_int(value):
        return [int(value) + i for i in range(n)] if offset else [int(value)] * n
    if isinstance(value, (Sequence, np.ndarray)) and not isinstance(value, str) and len(value) == n:
        return list(value)
    raise ValueError(f"{name} must be None, an integer or a sequence of {n} values, got {value!r}")


class ExoLegVectorEnv(VectorEnv):
    """``num_envs`` copies of :class:`~exo_gym.envs.exo_leg.ExoLegEnv` in one batch.

    What ``gymnasium.make_vec("exo_gym:ExoLeg-v0", num_envs=N, **kwargs)`` builds
    (the spec's ``vector_entry_point``); ``kwargs`` are those of ``ExoLegEnv`` and:

    * ``autoreset_mode``: ``AutoresetMode.SAME_STEP`` or ``AutoresetMode.NEXT_STEP`` (or
      their values, ``"SameStep"``, ``"NextStep"``); declared in ``metadata["autoreset_mode"]``.
      Default (None): ``SAME_STEP`` in episodic mode, where every step ends every episode and
      next-step autoreset would make every other step a reset step (reward 0, action
      ignored) that RL code stores as a transition; ``NEXT_STEP`` (as ``SyncVectorEnv``) in
      schedule mode.
    * ``max_episode_steps``: the ``TimeLimit`` of every sub-environment (``make_vec``
      passes the registered one); a sub-environment that reaches it is truncated, as
      ``SyncVectorEnv`` of ``gym.make`` envs truncates it.  None: no limit beyond the env's own.
    * ``render_mode``: ``None`` or ``"rgb_array"``; :meth:`render` draws sub-environment 0.
    * ``infos``: ``"full"`` (default) or ``"ends"``.  ``"full"``: every step's infos hold
      every row's ``rmse_deg``, ``chattering_index``, ``control_energy``, ``gains`` and
      ``failed`` (as ``SyncVectorEnv`` of ``gym.make`` envs).  ``"ends"``: those keys only
      for the rows whose episode ended in the step (their masks say which); ``J``,
      ``fail_reason``, ``fail_time``, ``scenario_seed``, ``final_obs`` and ``final_info``
      as with ``"full"``; ``reset`` returns ``scenario_seed`` only.  Either way the infos
      are built for the whole batch at once (compiled code and views of one array).

    A wrapper of the batch core :class:`~exo_gym.envs.core.ExoLegCore` (``self.core``,
    N rows): each step maps the N actions to gains, advances every running episode by
    one decision interval (schedule) or one whole episode (episodic) in a
    single batched kernel call, and computes the N observations, rewards and infos
    in compiled code shared with the single env, so sub-environment ``i`` gives
    exactly the transitions of an ``ExoLegEnv`` reset with seed ``seed + i``, and the
    batch gives exactly those of ``SyncVectorEnv`` with the same autoreset mode.

    Autoreset: with ``NEXT_STEP``, the step after a sub-environment terminates or
    truncates resets it, returning its first observation with reward 0 and ignoring
    its action.  With ``SAME_STEP``, the step that ends an episode resets it at once:
    it returns the new episode's first observation and reset info, the ended
    episode's reward, terminated and truncated, and its last observation and info in
    ``infos["final_obs"]`` and ``infos["final_info"]`` (masks ``"_final_obs"``,
    ``"_final_info"``), so an episodic batch of N yields N episodes a step.
    Infos are batched as ``SyncVectorEnv`` batches them (arrays with ``_key`` masks).
    ``reset(options=...)`` takes ``reset_mask`` (bool array of N), ``scenario_seed``
    (one integer or N) and, in schedule mode, ``gains`` (for all sub-environments).

    Episodes stay in step with each other unless one ends early (a failure)
    and is reset; from then on the batch call takes one stop step per row
    (the kernel's ``run_batch_rows``).
    """

    #: the default mode's (episodic) autoreset mode; an instance's metadata holds its own
    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, num_envs: int = 1, *, autoreset_mode=None,
                 max_episode_steps: int | None = None, render_mode: str | None = None,
                 infos: str = "full", **kwargs) -> None:
        if not is_int(num_envs) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if infos not in INFO_MODES:
            raise ValueError(f"infos must be one of {list(INFO_MODES)}, got {infos!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, "
                             f"got {render_mode!r}")
        mode = None
        if autoreset_mode is not None:
            try:
                mode = AutoresetMode(autoreset_mode)
            except ValueError:
                mode = AutoresetMode.DISABLED
            if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
                raise ValueError(f"autoreset_mode must be None, AutoresetMode.SAME_STEP or NEXT_STEP, "
                                 f"got {autoreset_mode!r}")
        if max_episode_steps is not None and (not is_int(max_episode_steps) or max_episode_steps < 1):
            raise ValueError(f"max_episode_steps must be None or an integer >= 1, got {max_episode_steps!r}")
        self.core = ExoLegCore(num_envs, record=render_mode is not None, **kwargs)
        self.num_envs = n = int(num_envs)
        self.mode = self.core.mode
        if mode is None:
            mode = AutoresetMode.SAME_STEP if self.mode == "episodic" else AutoresetMode.NEXT_STEP
        self.autoreset_mode = mode
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        if self.max_episode_steps is not None and self.max_episode_steps < self.core.max_episode_steps:
            # make_vec passes the registered limit unless told otherwise: say when it cuts episodes
            gym.logger.warn(f"max_episode_steps={self.max_episode_steps} truncates every episode before "
                            f"its end (step {self.core.max_episode_steps}); pass max_episode_steps="
                            f"{self.core.max_episode_steps} to make_vec for full episodes")
        self.render_mode = render_mode
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        self.single_observation_space = self.core.observation_space
        self.single_action_space = self.core.action_space
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        self._rngs: list = [None] * n
        self._seeds: list = [None] * n
        self._elapsed = np.zeros(n, dtype=np.int64)     # steps of each episode (the time limit)
        self._u0 = np.zeros((n, self.core.dim))
        self._obs = np.zeros((n, self.single_observation_space.shape[0]), np.float32)
        self._ready = False
        self.infos = infos
        self._full_infos = infos == "full"
        self._limit = 0 if self.max_episode_steps is None else self.max_episode_steps    # 0: no limit
        self._act_shape = (n, self.core.dim)
        self._all_rows = np.ones(n, dtype=bool)     # read only: the mask of a step every row reports
        self._gain_idx = np.array([row for _, row in self.core.gain_rows], dtype=np.int64)

    # make_vec stores the arguments it was given: keep them as JSON values
    spec = JsonSpec()

    # --- seeding, as SyncVectorEnv reports it: one generator and seed per sub-environment --------
    def _rng(self, i: int):
        if self._rngs[i] is None:       # as Env.np_random: seeded from entropy on first use
            self._rngs[i], self._seeds[i] = seeding.np_random()
        return self._rngs[i]

    @property
    def np_random(self) -> tuple:
        """The sub-environments' random generators (as ``SyncVectorEnv.np_random``)."""
        return tuple(self._rng(i) for i in range(self.num_envs))

    @property
    def np_random_seed(self) -> tuple:
        """The sub-environments' seeds (as ``SyncVectorEnv.np_random_seed``)."""
        self.np_random      # noqa: B018  (seeds the sub-environments never reset, as Env does)
        return tuple(self._seeds)

    # --- resets ------------------------------------------------------------------
    def reset(self, *, seed=None, options: dict | None = None):
        """Reset every sub-environment, or those of ``options["reset_mask"]``.

        Parameters
        ----------
        seed : int or sequence of int, optional
            Sub-environment ``i`` is seeded ``seed + i`` (or ``seed[i]``), each an integer in
            [0, 2**63).
        options : dict, optional
            ``reset_mask``, ``scenario_seed`` (one or N) and, in schedule mode, ``gains``.

        Returns
        -------
        tuple
            (observations of all N, infos of the rows reset).

        Raises
        ------
        TypeError
            If ``reset_mask`` is not a numpy bool array (as ``SyncVectorEnv``).
        """
        n = self.num_envs
        options = dict(options or {})
        mask = _reset_mask(options.pop("reset_mask", None), n)
        if not self._ready and not mask.all():
            raise ValueError("options['reset_mask']: the first reset must reset every sub-environment")
        seeds = [check_reset_seed(s, "seed" if is_int(seed) else f"seed[{i}]")
                 for i, s in enumerate(_per_env(seed, n, "seed", offset=True))]
        pinned = _per_env(options.pop("scenario_seed", None), n, "options['scenario_seed']")
        rows = np.flatnonzero(mask)
        _, u0 = self.core.parse_options(options)       # the options all rows share, checked once
        for i in rows.tolist():
            if pinned[i] is not None:
                pinned[i], _ = self.core.parse_options({"scenario_seed": pinned[i]})
            if seeds[i] is not None:
                self._rngs[i], self._seeds[i] = seeding.np_random(seeds[i])
        self._u0[rows] = u0
        obs, info = self._reset_rows(rows, pinned)
        self._ready = True
        return obs, info

    def _reset_rows(self, rows: np.ndarray, pinned: list | None = None) -> tuple:
        """Start new episodes in ``rows``; returns (all observations, the infos of those rows)."""
        r = self._start(rows, pinned)
        self._obs[rows] = r.obs
        n = self.num_envs
        mask = np.zeros(n, dtype=bool)
        mask[rows] = True
        info: dict = {}
        if self._full_infos:
            met = np.zeros((n, MET))
            met[rows] = r.met
            g = np.zeros((n, *r.gains.shape[1:]))
            g[rows] = r.gains
            self._put_step_info(info, mask, met, g, np.zeros(n, dtype=bool))
        self._put(info, "scenario_seed", rows, mask, self.core.scenario_seeds[rows], np.int64)
        self._put_reference(info, rows, mask)
        return self._obs.copy(), info

    def _start(self, rows: np.ndarray, pinned: list | None = None):
        """New episodes in ``rows`` (the core's :class:`~exo_gym.envs.core.CoreReset` of them)."""
        r = self.core.reset_rows(rows, [self._rng(i) for i in rows],
                                 None if pinned is None else [pinned[i] for i in rows], self._u0[rows])
        self._elapsed[rows] = 0
        return r

    # --- steps ---------------------------------------------------------------------
    def step(self, actions):
        """Step every sub-environment, autoresetting those that end (see the class docstring).

        Returns
        -------
        tuple
            (observations, rewards, terminated, truncated, infos), each batched over N.

        Parameters
        ----------
        actions : array_like, shape (num_envs, dim)
            Real numbers (float64 and float32 as they are, float16 and integers cast to
            float64), clipped to [-1, 1].

        Raises
        ------
        TypeError
            For a scalar action (as ``SyncVectorEnv``) or actions of dtype bool, complex,
            object or strings.
        ValueError
            For actions of the wrong size or with a NaN or an infinity (nothing is run).
        """
        if not self._ready:
            raise RuntimeError("call reset() before step()")
        n = self.num_envs
        core = self.core
        a = action_array(actions, "actions")
        if a.shape != self._act_shape:
            if a.ndim == 0:
                raise TypeError(f"actions must be an array of shape ({n}, {core.dim}), got {actions!r}")
            if a.size != n * core.dim:
                raise ValueError(f"actions must have shape ({n}, {core.dim}), got {a.shape}")
            a = a.reshape(self._act_shape)
        done = core.ended.copy()       # ended last step: reset now (NEXT_STEP; none with SAME_STEP)
        obs, met, g, end = core.step(a)
        # rewards, flags and the time limit of every row in one compiled pass (no per-row Python)
        rewards = np.empty(n)
        terminated = np.empty(n, dtype=bool)
        truncated = np.empty(n, dtype=bool)
        failed = np.empty(n, dtype=bool)
        nfin = step_outcome(met, done, self._elapsed, self._limit, core._episodic, core.ended,
                            rewards, terminated, truncated, failed)
        if self.autoreset_mode is AutoresetMode.SAME_STEP:
            info = self._same_step(obs, met, g, failed, end, terminated | truncated if nfin else None)
            return obs.copy(), rewards, terminated, truncated, info
        reset = np.flatnonzero(done) if done.any() else None
        if reset is not None:
            # the rows reset in this step report their new episode's first observation and info
            r = self._start(reset)
            obs[reset] = r.obs
            met[reset] = r.met
            g[reset] = r.gains
            failed[reset] = False
        self._obs = obs
        info: dict = {}
        if self._full_infos:
            self._put_step_info(info, self._all_rows, met, g, failed)   # every row stepped or reset
        elif nfin:
            self._put_step_info(info, terminated | truncated, met, g, failed)
        if end is not None:
            self._put_end_info(info, end)
        if reset is not None:
            self._put(info, "scenario_seed", reset, done, core.scenario_seeds[reset], np.int64)
            self._put_reference(info, reset, done)
        return obs.copy(), rewards, terminated, truncated, info

    def _same_step(self, obs, met, g, failed, end, fin) -> dict:
        """SAME_STEP: the infos of the rows still running, and for those that ended (``fin``, None
        if none did) their final observation and info, then their reset (as ``SyncVectorEnv``
        batches them)."""
        info: dict = {}
        if fin is None:
            self._obs = obs
            if self._full_infos:
                self._put_step_info(info, self._all_rows, met, g, failed)
            return info
        live = ~fin
        rows = np.flatnonzero(fin)
        final: dict = {}
        self._put_step_info(final, fin, met, g, failed)
        if end is not None:
            self._put_end_info(final, end)
        final_obs = np.full(self.num_envs, None, dtype=object)
        for i, o in zip(rows.tolist(), obs[rows], strict=True):     # the ended rows only
            final_obs[i] = o
        r = self._start(rows)
        obs[rows] = r.obs
        self._obs = obs
        ends = {"final_obs": final_obs, "_final_obs": fin.copy(),
                "final_info": final, "_final_info": fin.copy()}
        top: dict = {}
        if self._full_infos:
            # running rows: their step; ended rows: their new episode's start (every row has a value)
            met[rows] = r.met
            g[rows] = r.gains
            self._put_step_info(top, self._all_rows, met, g, failed & live)
        info = {**top, **ends} if live.any() else {**ends, **top}
        self._put(info, "scenario_seed", rows, fin, self.core.scenario_seeds[rows], np.int64)
        self._put_reference(info, rows, fin)
        return info

    def render(self):
        """An RGB frame (H, W, 3) of sub-environment 0, or None without ``render_mode``."""
        if self.render_mode is None:
            return None
        return render_row(self.core, 0)

    # --- infos, batched as SyncVectorEnv batches them --------------------------------
    def _put(self, info: dict, key: str, rows, mask, values, dtype) -> None:
        values = np.asarray(values)
        arr = np.zeros((self.num_envs, *values.shape[1:]), dtype=dtype)
        arr[rows] = values
        info[key] = arr
        info["_" + key] = mask.copy()

    def _put_reference(self, info: dict, rows, mask) -> None:
        """With a set of references, the reset rows' drawn references, a str per row in an object
        array with None elsewhere (as ``SyncVectorEnv`` batches a str info)."""
        if self.core.refset is not None:
            arr = np.full(self.num_envs, None, dtype=object)
            for i, name in zip(np.asarray(rows).tolist(), self.core.reference_names(rows), strict=True):
                arr[i] = name
            info["reference"] = arr
            info["_reference"] = mask.copy()

    def _put_step_info(self, info: dict, mask: np.ndarray, met: np.ndarray, g: np.ndarray,
                       failed: np.ndarray) -> None:
        """The step infos of the rows of ``mask`` from the batch's metrics rows ``met`` (N, MET),
        gains ``g`` (N, NGAIN, 3) and failures (N,): one compiled call fills one fresh block
        of which every array (and every ``_key`` mask) is a view."""
        names = self.core.gain_rows
        ng = len(names)
        out = np.empty((3 + ng, self.num_envs, 3))
        masks = np.empty((5 + ng, self.num_envs), dtype=bool)
        info_block(met, g, self._gain_idx, mask, out, masks)
        info["rmse_deg"], info["_rmse_deg"] = out[0], masks[0]
        info["chattering_index"], info["_chattering_index"] = out[1], masks[1]
        info["control_energy"], info["_control_energy"] = out[2], masks[2]
        gains: dict = {}
        for k, (name, _) in enumerate(names):
            gains[name], gains["_" + name] = out[3 + k], masks[3 + k]
        info["gains"], info["_gains"] = gains, masks[3 + ng]
        info["failed"], info["_failed"] = failed & mask, masks[4 + ng]

    def _put_end_info(self, info: dict, end) -> None:
        """``J`` of the rows whose episode ended and, for those that failed, ``fail_reason``
        and ``fail_time`` (from the core's :class:`~exo_gym.envs.core.EpisodeEnd`)."""
        rows = end.rows
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[rows] = True
        self._put(info, "J", rows, mask, end.j, np.float64)
        bad = np.flatnonzero(end.failed)
        if bad.size:
            fmask = np.zeros(self.num_envs, dtype=bool)
            fmask[rows[bad]] = True
            reasons = np.full(self.num_envs, None, dtype=object)
            for b in bad.tolist():      # the failed rows only
                reasons[rows[b]] = end.fail_reason[b]
            info["fail_reason"], info["_fail_reason"] = reasons, fmask
            self._put(info, "fail_time", rows[bad], fmask, end.fail_time[bad], np.float64)
