"""Training VecEnvs for stable-baselines3.

* :func:`dummy_vec_env`: SB3's ``make_vec_env`` (a ``DummyVecEnv`` of
  ``Monitor``-wrapped ``gymnasium.make`` envs).
* :class:`NativeVecEnv`: an SB3 ``VecEnv`` around the env's native Gymnasium
  vector env (``gymnasium.make_vec``), which steps all episodes in one batched
  kernel call.

Both give every training episode a scenario seed in ``[0, 2**31)`` drawn from
the env's seeded generator (:class:`TrainScenarioSeeds`), so training never
sees the evaluation seeds (``>= 2**31``, see :mod:`agents.evaluate`).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env import VecEnv

from exo_gym.sim.stats import TRAIN_SEED_HIGH

__all__ = ["TrainScenarioSeeds", "dummy_vec_env", "NativeVecEnv", "PREFERRED_BACKEND"]

#: the faster backend, measured with ``python -m benchmarks.agents_speed`` (a source checkout's
#: ``benchmarks/agents_speed.py``)
PREFERRED_BACKEND = "native"


class TrainScenarioSeeds(gym.Wrapper):
    """Every reset passes a scenario seed in ``[0, 2**31)`` drawn from a generator seeded by
    the reset seed (the env's own draw covers ``[0, 2**63)``, which would include evaluation seeds)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._rng = np.random.default_rng()

    def reset(self, *, seed=None, options=None):
        """Reset with a training scenario seed unless ``options`` pins one."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        options = dict(options or {})
        options.setdefault("scenario_seed", int(self._rng.integers(TRAIN_SEED_HIGH)))
        return self.env.reset(seed=seed, options=options)


def _make(env_kwargs: dict):
    def thunk():
        return TrainScenarioSeeds(gym.make("exo_gym:ExoLeg-v0", **env_kwargs))

    return thunk


def dummy_vec_env(env_kwargs: dict, n_envs: int, seed: int):
    """``make_vec_env`` with ``DummyVecEnv``: env ``i`` is first reset with seed ``seed + i``."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    return make_vec_env(_make(env_kwargs), n_envs=n_envs, seed=seed, vec_env_cls=DummyVecEnv)


class NativeVecEnv(VecEnv):
    """SB3 ``VecEnv`` over ``gymnasium.make_vec("exo_gym:ExoLeg-v0", num_envs=n)``.

    SB3 resets a finished episode within the same ``step`` and hands its last
    observation over in ``info["terminal_observation"]``; the Gymnasium vector
    env resets it on the *next* step instead (``AutoresetMode.NEXT_STEP``).
    The adapter bridges the two by resetting the finished rows at once through
    ``reset(options={"reset_mask": done, "scenario_seed": ...})``, so the next
    step uses every action.  Infos are unbatched into one dict per env.

    Parameters
    ----------
    env_kwargs : dict
        Arguments of ``ExoLeg-v0``.
    n_envs : int
        Sub-environments.
    seed : int, optional
        Env ``i`` is first reset with seed ``seed + i``.
    infos : {"all", "ended"}
        ``"all"``: every env's dict holds every key of its row, every step.  ``"ended"`` (what
        ``exo-gym train`` uses): only the envs whose episode ended in this step get their row's
        keys (metrics, ``terminal_observation``, ``TimeLimit.truncated``; VecMonitor adds
        ``episode``), the others an empty dict, which is all SB3 and the training callbacks
        read.  It saves unbatching some 20 entries per env and step (about a tenth of the
        adapter's step); observations, rewards and dones are the same.
    """

    def __init__(self, env_kwargs: dict, n_envs: int, seed: int | None = None, infos: str = "all") -> None:
        if infos not in ("all", "ended"):
            raise ValueError(f"infos must be 'all' or 'ended', got {infos!r}")
        self._all_infos = infos == "all"
        # next-step autoreset, whatever the env's default for the mode: the adapter resets finished
        # rows itself, at once, with a training scenario seed (see the class docstring)
        self.venv = gym.make_vec("exo_gym:ExoLeg-v0", num_envs=n_envs,
                                 vectorization_mode="vector_entry_point",
                                 autoreset_mode=AutoresetMode.NEXT_STEP, **env_kwargs)
        self._base = self.venv.unwrapped if hasattr(self.venv, "unwrapped") else self.venv
        self._core = self._base.core      # the batch core: the sub-environments' shared settings
        super().__init__(n_envs, self.venv.single_observation_space, self.venv.single_action_space)
        self._rngs = [np.random.default_rng(None if seed is None else seed + i) for i in range(n_envs)]
        self._names = [name for name, _ in self._core.gain_rows]
        self._actions = None
        if seed is not None:
            self.seed(seed)

    def _scenario_seeds(self, rows) -> list:
        out = [0] * self.num_envs
        for i in rows:
            out[i] = int(self._rngs[i].integers(TRAIN_SEED_HIGH))
        return out

    def reset(self):
        """Reset every env (SB3 API: observations only; infos in ``reset_infos``)."""
        seeds = self._seeds
        for i, s in enumerate(seeds):
            if s is not None:
                self._rngs[i] = np.random.default_rng(s)
        seed = None if all(s is None for s in seeds) else list(seeds)
        pinned = self._scenario_seeds(range(self.num_envs))
        obs, info = self.venv.reset(seed=seed, options={"scenario_seed": pinned})
        self.reset_infos = self._unbatch(info, np.full(self.num_envs, self._all_infos))
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        """Store the actions for :meth:`step_wait`."""
        self._actions = actions

    def step_wait(self):
        """Step the vector env; finished envs are reset at once (SB3 semantics)."""
        obs, rew, term, trunc, info = self.venv.step(self._actions)
        done = term | trunc
        infos = self._unbatch(info, np.ones(self.num_envs, bool) if self._all_infos else done)
        if done.any():
            rows = np.flatnonzero(done)
            for i in rows:
                infos[i]["terminal_observation"] = obs[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
            pinned = self._scenario_seeds(rows)
            obs, _ = self.venv.reset(options={"reset_mask": done, "scenario_seed": pinned})
        return obs, rew.astype(np.float32), done, infos

    def _unbatch(self, info: dict, rows_mask) -> list[dict]:
        """One dict per env of the batched ``info``, with the entries of the rows in ``rows_mask``."""
        out = [{} for _ in range(self.num_envs)]
        if not rows_mask.any():
            return out
        for key, value in info.items():
            if key.startswith("_") or key in ("final_obs", "final_info"):   # same-step autoreset only
                continue
            mask = info.get("_" + key, rows_mask) & rows_mask
            if key == "gains":
                for i in np.flatnonzero(mask):
                    out[i]["gains"] = {n: value[n][i] for n in self._names}
                continue
            if isinstance(value, dict):    # a nested batched dict: one dict per env
                inner = self._unbatch(value, mask)
                for i in np.flatnonzero(mask):
                    out[i][key] = inner[i]
                continue
            for i in np.flatnonzero(mask):
                out[i][key] = value[i]
        return out

    def close(self) -> None:
        """Close the vector env."""
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list:
        """A sub-environment attribute: the batch core's (``sim``, ``space``, ``objective``, ...),
        else the vector env's (``render_mode``); the same object for every index."""
        owner = self._core if hasattr(self._core, attr_name) else self._base
        return [getattr(owner, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value, indices=None) -> None:
        """Not supported: the sub-environments share one batch core."""
        raise AttributeError("the native vector env shares one env object; set_attr is not supported")

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list:
        """Call a method of the batch core (e.g. ``gains_to_action``) once per index."""
        f = getattr(self._core, method_name)
        return [f(*args, **kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        """False for every index: the native vector env has no per-env wrappers."""
        return [False] * len(self._get_indices(indices))

    def _get_indices(self, indices) -> list:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)
