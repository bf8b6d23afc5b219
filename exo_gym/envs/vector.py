"""Native vector form of ``ExoLeg-v0``: N episodes advanced by one batched kernel call per step."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from exo_gym.envs.core import ENDED, FAILED, M_CI, M_EN, M_REWARD, M_RMSE, M_STATUS, ExoLegCore, is_int

__all__ = ["ExoLegVectorEnv"]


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
    (the spec's ``vector_entry_point``); ``kwargs`` are those of ``ExoLegEnv``.
    A wrapper of the batch core :class:`~exo_gym.envs.core.ExoLegCore` (``self.core``,
    N rows): each step maps the N actions to gains, advances every running episode by
    one decision interval (schedule) or one whole episode (episodic) in a
    single batched kernel call, and computes the N observations, rewards and infos
    in compiled code shared with the single env, so sub-environment ``i`` gives
    exactly the transitions of an ``ExoLegEnv`` reset with seed ``seed + i``.

    Autoreset follows Gymnasium's default ``AutoresetMode.NEXT_STEP`` (as
    ``SyncVectorEnv``): the step after a sub-environment terminates or
    truncates resets it, returning its first observation with reward 0 and
    ignoring its action.  Infos are batched as ``SyncVectorEnv`` batches them
    (arrays with ``_key`` masks).  ``reset(options=...)`` takes
    ``reset_mask`` (bool array of N), ``scenario_seed`` (one integer or N) and,
    in schedule mode, ``gains`` (for all sub-environments).

    Episodes stay in step with each other unless one ends early (a failure)
    and is reset; from then on the batch call takes one stop step per row
    (the kernel's ``run_batch_rows``).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, **kwargs) -> None:
        if not is_int(num_envs) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if kwargs.get("render_mode") is not None:
            raise ValueError("render_mode: the vector env does not render; render an ExoLegEnv instead")
        kwargs.pop("render_mode", None)
        self.core = ExoLegCore(num_envs, **kwargs)
        self.num_envs = n = int(num_envs)
        self.mode = self.core.mode
        self.render_mode = None
        self.metadata = dict(type(self).metadata)
        self.single_observation_space = self.core.observation_space
        self.single_action_space = self.core.action_space
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        self._rngs: list = [None] * n
        self._u0 = np.zeros((n, self.core.dim))
        self._obs = np.zeros((n, self.single_observation_space.shape[0]), np.float32)
        self._ready = False

    # --- resets ------------------------------------------------------------------
    def reset(self, *, seed=None, options: dict | None = None):
        """Reset every sub-environment, or those of ``options["reset_mask"]``.

        Parameters
        ----------
        seed : int or sequence of int, optional
            Sub-environment ``i`` is seeded ``seed + i`` (or ``seed[i]``).
        options : dict, optional
            ``reset_mask``, ``scenario_seed`` (one or N) and, in schedule mode, ``gains``.

        Returns
        -------
        tuple
            (observations of all N, infos of the rows reset).
        """
        n = self.num_envs
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(n, dtype=bool)
        elif not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (n,)
                  and mask.any()):
            raise ValueError(f"options['reset_mask'] must be a bool array of shape ({n},) "
                             "with at least one True")
        elif not self._ready and not mask.all():
            raise ValueError("options['reset_mask']: the first reset must reset every sub-environment")
        seeds = _per_env(seed, n, "seed", offset=True)
        pinned = _per_env(options.pop("scenario_seed", None), n, "options['scenario_seed']")
        rows = np.flatnonzero(mask)
        u0 = None
        for i in rows:
            pinned[i], u0 = self.core.parse_options({**options, "scenario_seed": pinned[i]})
            if seeds[i] is not None or self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random(seeds[i])
        if seed is not None and is_int(seed):
            self._np_random, self._np_random_seed = seeding.np_random(seed)
        self._u0[rows] = u0
        obs, info = self._reset_rows(rows, pinned)
        self._ready = True
        return obs, info

    def _reset_rows(self, rows: np.ndarray, pinned: list | None = None) -> tuple:
        """Start new episodes in ``rows``; returns (all observations, the infos of those rows)."""
        r = self.core.reset_rows(rows, [self._rngs[i] for i in rows],
                                 None if pinned is None else [pinned[i] for i in rows], self._u0[rows])
        self._obs[rows] = r.obs
        info = {}
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[rows] = True
        self._put_step_info(info, rows, mask, r.met, r.gains, np.zeros(len(rows), dtype=bool))
        self._put(info, "scenario_seed", rows, mask, self.core.scenario_seeds[rows], np.int64)
        return self._obs.copy(), info

    # --- steps ---------------------------------------------------------------------
    def step(self, actions):
        """Step every sub-environment (resetting those that ended last step, NEXT_STEP autoreset).

        Returns
        -------
        tuple
            (observations, rewards, terminated, truncated, infos), each batched over N.
        """
        if not self._ready:
            raise RuntimeError("call reset() before step()")
        n = self.num_envs
        core = self.core
        a = np.asarray(actions)
        if a.shape != (n, core.dim):
            if a.size != n * core.dim:
                raise ValueError(f"actions must have shape ({n}, {core.dim}), got {a.shape}")
            a = a.reshape(n, core.dim)
        done = core.ended.copy()       # ended last step: reset now (NEXT_STEP autoreset)
        obs, met, g, end = core.step(a)
        rewards = np.zeros(n)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        info: dict = {}
        run = ~done
        rows = np.flatnonzero(run)
        if rows.size:
            self._obs[rows] = obs[rows]
            met = met[rows]
            status = met[:, M_STATUS]
            failed = status == FAILED
            rewards[rows] = met[:, M_REWARD]
            terminated[rows] = True if self.mode == "episodic" else failed
            truncated[rows] = False if self.mode == "episodic" else status == ENDED
            self._put_step_info(info, rows, run, met, g[rows], failed)
            if end is not None:
                self._put_end_info(info, end.rows, end.j, end.metrics)
        reset_rows = np.flatnonzero(done)
        if reset_rows.size:
            _, reset_info = self._reset_rows(reset_rows)
            _merge(info, reset_info)
        return self._obs.copy(), rewards, terminated, truncated, info

    # --- infos, batched as SyncVectorEnv batches them --------------------------------
    def _put(self, info: dict, key: str, rows, mask, values, dtype) -> None:
        values = np.asarray(values)
        arr = np.zeros((self.num_envs, *values.shape[1:]), dtype=dtype)
        arr[rows] = values
        info[key] = arr
        info["_" + key] = mask.copy()

    def _put_step_info(self, info, rows, mask, met, g, failed) -> None:
        self._put(info, "rmse_deg", rows, mask, met[:, M_RMSE:M_RMSE + 3], np.float64)
        self._put(info, "chattering_index", rows, mask, met[:, M_CI:M_CI + 3], np.float64)
        self._put(info, "control_energy", rows, mask, met[:, M_EN:M_EN + 3], np.float64)
        gains: dict = {}
        for name, row in self.core.gain_rows:
            self._put(gains, name, rows, mask, g[:, row, :], np.float64)
        info["gains"] = gains
        info["_gains"] = mask.copy()
        self._put(info, "failed", rows, mask, failed, bool)

    def _put_end_info(self, info, rows, j, m) -> None:
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[rows] = True
        self._put(info, "J", rows, mask, j, np.float64)
        bad = np.flatnonzero(np.asarray(m.failed))
        if bad.size:
            fmask = np.zeros(self.num_envs, dtype=bool)
            fmask[rows[bad]] = True
            reasons = np.full(self.num_envs, None, dtype=object)
            for b in bad:
                reasons[rows[b]] = m.fail_reason[b]
            info["fail_reason"], info["_fail_reason"] = reasons, fmask
            self._put(info, "fail_time", rows[bad], fmask, np.asarray(m.fail_time)[bad], np.float64)


def _merge(info: dict, other: dict) -> None:
    """Merge the batched infos of disjoint rows (arrays, their masks, nested dicts)."""
    for key, value in other.items():
        if key.startswith("_") or key not in info:
            if key.startswith("_") and key in info:
                info[key] = info[key] | value
            else:
                info[key] = value
        elif isinstance(value, dict):
            _merge(info[key], value)
        else:
            mask = other["_" + key]
            info[key][mask] = value[mask]
