"""Native vector form of ``ExoLeg-v0``: N episodes advanced by one batched kernel call per step."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from exo_gym.envs.core import ENDED, FAILED, SNAP
from exo_gym.envs.exo_leg import ExoLegEnv, _is_int
from exo_gym.physics.model import NPAR
from exo_gym.sim import fields as kn
from exo_gym.sim.metrics import from_states

__all__ = ["ExoLegVectorEnv"]

def _per_env(value, n: int, name: str, offset: bool = False) -> list:
    """One value per sub-environment from None, an integer (``+ i`` with ``offset``) or n values."""
    if value is None:
        return [None] * n
    if _is_int(value):
        return [int(value) + i for i in range(n)] if offset else [int(value)] * n
    if isinstance(value, (Sequence, np.ndarray)) and not isinstance(value, str) and len(value) == n:
        return list(value)
    raise ValueError(f"{name} must be None, an integer or a sequence of {n} values, got {value!r}")


class ExoLegVectorEnv(VectorEnv):
    """``num_envs`` copies of :class:`~exo_gym.envs.exo_leg.ExoLegEnv` in one batch.

    What ``gymnasium.make_vec("exo_gym:ExoLeg-v0", num_envs=N, **kwargs)`` builds
    (the spec's ``vector_entry_point``); ``kwargs`` are those of ``ExoLegEnv``.
    Each step maps the N actions to gains, advances every running episode by
    one decision interval (schedule) or one whole episode (episodic) in a
    single :func:`exo_gym.sim.kernel.run_batch` call, and computes the N
    observations, rewards and infos in compiled code shared with the single
    env, so sub-environment ``i`` gives exactly the transitions of an
    ``ExoLegEnv`` reset with seed ``seed + i``.

    Autoreset follows Gymnasium's default ``AutoresetMode.NEXT_STEP`` (as
    ``SyncVectorEnv``): the step after a sub-environment terminates or
    truncates resets it, returning its first observation with reward 0 and
    ignoring its action.  Infos are batched as ``SyncVectorEnv`` batches them
    (arrays with ``_key`` masks).  ``reset(options=...)`` takes
    ``reset_mask`` (bool array of N), ``scenario_seed`` (one integer or N) and,
    in schedule mode, ``gains`` (for all sub-environments).

    Episodes stay in step with each other unless one ends early (a failure)
    and is reset; from then on the batch call takes one stop step per row
    (:func:`exo_gym.sim.kernel.run_batch_rows`).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, **kwargs) -> None:
        if not _is_int(num_envs) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if kwargs.get("render_mode") is not None:
            raise ValueError("render_mode: the vector env does not render; render an ExoLegEnv instead")
        kwargs.pop("render_mode", None)
        self.env = ExoLegEnv(**kwargs)
        self.num_envs = n = int(num_envs)
        self.mode = self.env.mode
        self.render_mode = None
        self.metadata = dict(type(self).metadata)
        self.single_observation_space = self.env.observation_space
        self.single_action_space = self.env.action_space
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)

        sim = self.env.sim
        sc = sim.scenario
        steps = sim.n_steps
        self._states = np.zeros((n, kn.NSTATE))
        self._plant = np.zeros((n, NPAR))
        self._nom = np.broadcast_to(sim.nom_vec, (n, NPAR)).copy()
        # the scenario's exogenous channels, as SimConfig.episode_inputs produces them
        self._exo = np.zeros((n, steps if (sc.has_muscle or sc.has_spasms) else 0, 3))
        self._noise = np.zeros((n, steps if any(sc.noise_std_deg) else 0, 3))
        self._rec = np.zeros((n, 5, 0, 3))
        self._rngs: list = [None] * n
        self._scenario_seeds = np.zeros(n, dtype=np.int64)
        self._u0 = np.zeros((n, self.env.space.dim))
        self._obs = np.zeros((n, self.single_observation_space.shape[0]), np.float32)
        self._autoreset = np.zeros(n, dtype=bool)
        self._u_buf = np.empty((n, self.env.space.dim))
        self._snap_buf = np.empty((n, SNAP))
        self._ready = False

    # --- resets ------------------------------------------------------------------
    def reset(self, *, seed=None, options: dict | None = None):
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
            pinned[i], u0 = self.env._parse_options({**options, "scenario_seed": pinned[i]})
            if seeds[i] is not None or self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random(seeds[i])
        if seed is not None and _is_int(seed):
            self._np_random, self._np_random_seed = seeding.np_random(seed)
        self._u0[rows] = u0
        obs, info = self._reset_rows(rows, pinned)
        self._ready = True
        return obs, info

    def _reset_rows(self, rows: np.ndarray, pinned: list | None = None) -> tuple:
        """Start new episodes in ``rows``; returns (all observations, the infos of those rows)."""
        draws = []
        for i in rows:
            sseed, st, pv, exo, noise, draw = self.env._episode(
                self._rngs[i], None if pinned is None else pinned[i])
            self._states[i] = st
            self._plant[i] = pv
            if exo.shape[0]:
                self._exo[i] = exo
            if noise.shape[0]:
                self._noise[i] = noise
            self._scenario_seeds[i] = sseed
            draws.append(draw)
        obs, met, g = self.env._reset_obs(self._states[rows], self._u0[rows], draws)
        self._obs[rows] = obs
        self._autoreset[rows] = False
        info = {}
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[rows] = True
        self._put_step_info(info, rows, mask, met, g, np.zeros(len(rows), dtype=bool))
        self._put(info, "scenario_seed", rows, mask, self._scenario_seeds[rows], np.int64)
        return self._obs.copy(), info

    # --- steps ---------------------------------------------------------------------
    def step(self, actions):
        if not self._ready:
            raise RuntimeError("call reset() before step()")
        n = self.num_envs
        env = self.env
        a = np.asarray(actions)
        if a.shape != (n, env.space.dim):
            if a.size != n * env.space.dim:
                raise ValueError(f"actions must have shape ({n}, {env.space.dim}), got {a.shape}")
            a = a.reshape(n, env.space.dim)
        st = self._states
        g, u, snap = env._before(a, st, self._u_buf, self._snap_buf)
        done = self._autoreset.copy()
        run = ~done
        rewards = np.zeros(n)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        info: dict = {}
        rows = np.flatnonzero(run)
        if rows.size:
            self._advance(run, g)
            if self.mode == "episodic":
                m = from_states(st[rows], env.sim.dt)
                j = np.asarray(env.objective.value(m), dtype=float).reshape(-1)
                rewards[rows] = -j
                terminated[rows] = True
                met = np.zeros((rows.size, 9))
                met[:, 0:3], met[:, 3:6], met[:, 6:9] = m.rmse_deg, m.chattering_index, m.control_energy
                self._put_step_info(info, rows, run, met, g[rows], np.asarray(m.failed))
                self._put_end_info(info, rows, j, m)
            else:
                obs, met, _ = env._after(st, snap, u)
                self._obs[rows] = obs[rows]
                met = met[rows]
                status = met[:, 10]
                failed = status == FAILED
                rewards[rows] = np.where(failed, -env._penalty, -met[:, 9])
                terminated[rows] = failed
                truncated[rows] = status == ENDED
                self._put_step_info(info, rows, run, met, g[rows], failed)
                ended = rows[status != 0]
                if ended.size:
                    m = from_states(st[ended], env.sim.dt)
                    self._put_end_info(info, ended, np.asarray(env.objective.value(m), float).reshape(-1), m)
        reset_rows = np.flatnonzero(done)
        if reset_rows.size:
            _, reset_info = self._reset_rows(reset_rows)
            _merge(info, reset_info)
        self._autoreset = terminated | truncated
        return self._obs.copy(), rewards, terminated, truncated, info

    def _advance(self, run: np.ndarray, g: np.ndarray) -> None:
        """Advance the rows in ``run`` by one decision interval (or episode): one kernel call."""
        env = self.env
        st = self._states
        nmax = env.sim.n_steps
        ds = nmax if self.mode == "episodic" else env.decision_steps
        args = (env._cfg, g, self._plant, self._nom, self._exo, self._noise, env._ref, self._rec)
        kernel = env.sim.kernel
        k0 = st[:, kn.S_K]
        t = k0[run]
        if t.min() == t.max():
            # in step (the usual case): rows that ended stay put by themselves (failed, or at
            # the last step), so one stop serves the batch
            kernel.run_batch(st, min(int(t[0]) + ds, nmax), *args)
        else:
            stops = np.where(run, np.minimum(k0 + ds, nmax), k0).astype(np.int64)
            kernel.run_batch_rows(st, stops, *args)

    # --- infos, batched as SyncVectorEnv batches them --------------------------------
    def _put(self, info: dict, key: str, rows, mask, values, dtype) -> None:
        values = np.asarray(values)
        arr = np.zeros((self.num_envs, *values.shape[1:]), dtype=dtype)
        arr[rows] = values
        info[key] = arr
        info["_" + key] = mask.copy()

    def _put_step_info(self, info, rows, mask, met, g, failed) -> None:
        self._put(info, "rmse_deg", rows, mask, met[:, 0:3], np.float64)
        self._put(info, "chattering_index", rows, mask, met[:, 3:6], np.float64)
        self._put(info, "control_energy", rows, mask, met[:, 6:9], np.float64)
        gains: dict = {}
        for name, row in self.env._gain_rows:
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
