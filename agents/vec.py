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
from stable_baselines3.common.vec_env import VecEnv

from .evaluate import TRAIN_SEED_HIGH

__all__ = ["TrainScenarioSeeds", "dummy_vec_env", "NativeVecEnv", "PREFERRED_BACKEND"]

#: the faster backend, measured with ``python -m agents.vec`` (numbers in the README section)
PREFERRED_BACKEND = "native"


class TrainScenarioSeeds(gym.Wrapper):
    """Every reset passes a scenario seed in ``[0, 2**31)`` drawn from a generator seeded by
    the reset seed (the env's own draw covers ``[0, 2**63)``, which would include evaluation seeds)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._rng = np.random.default_rng()

    def reset(self, *, seed=None, options=None):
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
    """

    def __init__(self, env_kwargs: dict, n_envs: int, seed: int | None = None) -> None:
        self.venv = gym.make_vec("exo_gym:ExoLeg-v0", num_envs=n_envs,
                                 vectorization_mode="vector_entry_point", **env_kwargs)
        self._base = self.venv.unwrapped if hasattr(self.venv, "unwrapped") else self.venv
        super().__init__(n_envs, self.venv.single_observation_space, self.venv.single_action_space)
        self._rngs = [np.random.default_rng(None if seed is None else seed + i) for i in range(n_envs)]
        self._names = [name for name, _ in self._base.env._gain_rows]
        self._actions = None
        if seed is not None:
            self.seed(seed)

    def _scenario_seeds(self, rows) -> list:
        out = [0] * self.num_envs
        for i in rows:
            out[i] = int(self._rngs[i].integers(TRAIN_SEED_HIGH))
        return out

    def reset(self):
        seeds = self._seeds
        for i, s in enumerate(seeds):
            if s is not None:
                self._rngs[i] = np.random.default_rng(s)
        seed = None if all(s is None for s in seeds) else list(seeds)
        pinned = self._scenario_seeds(range(self.num_envs))
        obs, info = self.venv.reset(seed=seed, options={"scenario_seed": pinned})
        self.reset_infos = self._unbatch(info, np.ones(self.num_envs, bool))
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        obs, rew, term, trunc, info = self.venv.step(self._actions)
        done = term | trunc
        infos = self._unbatch(info, np.ones(self.num_envs, bool))
        if done.any():
            rows = np.flatnonzero(done)
            for i in rows:
                infos[i]["terminal_observation"] = obs[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
            pinned = self._scenario_seeds(rows)
            obs, _ = self.venv.reset(options={"reset_mask": done, "scenario_seed": pinned})
        return obs, rew.astype(np.float32), done, infos

    def _unbatch(self, info: dict, rows_mask) -> list[dict]:
        out = [{} for _ in range(self.num_envs)]
        for key, value in info.items():
            if key.startswith("_"):
                continue
            mask = info.get("_" + key, rows_mask)
            if key == "gains":
                for i in np.flatnonzero(mask):
                    out[i]["gains"] = {n: value[n][i] for n in self._names}
                continue
            for i in np.flatnonzero(mask):
                out[i][key] = value[i]
        return out

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list:
        return [getattr(self._base.env, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value, indices=None) -> None:
        raise AttributeError("the native vector env shares one env object; set_attr is not supported")

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list:
        f = getattr(self._base.env, method_name)
        return [f(*args, **kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._get_indices(indices))

    def _get_indices(self, indices) -> list:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)


def _bench(mode: str, n_envs: int, steps: int, numba_threads: int | None = None) -> dict:
    """Transitions per second of both backends with fixed random actions (no policy)."""
    import time

    import numba
    from stable_baselines3.common.vec_env import VecMonitor

    if numba_threads:
        numba.set_num_threads(numba_threads)
    kw = {"mode": mode, "controller": "smc_irc",
          "scenario": "realistic" if mode == "schedule" else "nominal"}
    out = {}
    for name, make in (("dummy", lambda: dummy_vec_env(kw, n_envs, seed=0)),
                       ("native", lambda: VecMonitor(NativeVecEnv(kw, n_envs, seed=0)))):
        v = make()
        v.reset()
        acts = np.random.default_rng(0).uniform(-0.3, 0.3, (steps + 1, n_envs, v.action_space.shape[0]))
        v.step(acts[0].astype(np.float32))            # compile / warm up
        t = time.perf_counter()
        for a in acts[1:]:
            v.step(a.astype(np.float32))
        out[name] = steps * n_envs / (time.perf_counter() - t)
        v.close()
    return out


def _bench_torch(threads=(1, 2, 1, 2)) -> list[tuple[int, float, float]]:
    """(threads, s per PPO update of 4096 samples x 5 epochs, s per policy forward of 16 obs)."""
    import time

    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    kw = {"mode": "schedule", "controller": "smc_irc", "scenario": "realistic"}
    venv = VecNormalize(VecMonitor(NativeVecEnv(kw, 16, seed=0)))
    model = PPO("MlpPolicy", venv, n_steps=256, batch_size=1024, n_epochs=5, seed=0, device="cpu")
    model.learn(4096)                                   # fills the rollout buffer once
    obs = torch.zeros((16, venv.observation_space.shape[0]))
    out = []
    for th in threads:
        torch.set_num_threads(th)
        t = time.perf_counter()
        model.train()
        upd = time.perf_counter() - t
        t = time.perf_counter()
        with torch.no_grad():
            for _ in range(200):
                model.policy(obs)
        out.append((th, upd, (time.perf_counter() - t) / 200))
    venv.close()
    return out


if __name__ == "__main__":
    import argparse

    p = argparse.ArgumentParser(prog="python -m agents.vec", description="time both VecEnv backends")
    p.add_argument("--mode", choices=["episodic", "schedule"], default="schedule")
    p.add_argument("--n-envs", type=int, default=16)
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--numba-threads", type=int, default=None)
    p.add_argument("--torch", action="store_true", help="time PPO updates with 1 and 2 torch threads instead")
    a = p.parse_args()
    if a.torch:
        for th, upd, fwd in _bench_torch():
            print(f"torch threads {th}: PPO update (4096 samples, 5 epochs, batch 1024) {upd:.3f} s, "
                  f"policy forward (16 obs) {1e3 * fwd:.3f} ms")
        raise SystemExit(0)
    r = _bench(a.mode, a.n_envs, a.steps, a.numba_threads)
    print(f"{a.mode}, {a.n_envs} envs, numba threads {a.numba_threads or 'default'}: "
          + ", ".join(f"{k} {v:.0f} transitions/s" for k, v in r.items()))
