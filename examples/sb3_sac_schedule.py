"""SAC (stable-baselines3) schedules the five SMC + IRC gains every 20 ms on the ``realistic`` scenario.

The off-policy counterpart of ``sb3_ppo_schedule.py``: the same task and the same fast path,
the project's native vector env adapter ``agents.vec.NativeVecEnv`` (all episodes in one
batched kernel call per step, what ``exo-gym train`` uses), under SB3's ``VecMonitor`` and
``VecNormalize``.  SAC takes one gradient step per vector step from a replay buffer,
so each step costs more compute than PPO's.  The model and its normalisation statistics are
saved, loaded back and played deterministically on one held-out scenario seed.

The default 20,000 steps show the workflow, not a tuned result: measured here, SAC's held-out J
after them (about 45) is still worse than the Table 3 gains' (about 14), while the PPO example
reaches about 13 in 100,000 steps.  Raise ``--timesteps`` and tune SAC before relying on it.

    pip install torch==2.13.0 && pip install -e ".[rl]"    # the CPU torch first (README)
    python examples/sb3_sac_schedule.py                   # 20,000 steps of 4 envs: 69 s
    python examples/sb3_sac_schedule.py --smoke           # 11 s
    python examples/sb3_sac_schedule.py --timesteps 200000 --out runs/example-sac

Progress (every 10% of the steps) goes to stderr, the result to stdout.

Times once compiled, on a 2-core machine shared with other work (load average 4-9), timed with
``time python examples/sb3_sac_schedule.py ...``. The first run on a fresh install compiles the kernels
first (then cached for every later run; ``$EXO_GYM_KERNEL_DIR`` and ``$NUMBA_CACHE_DIR`` empty):
the ``--smoke`` run then took 51 s.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

from agents.files import load_vecnormalize_stats, save_vecnormalize_atomic
from agents.vec import NativeVecEnv

# the env arguments of agents/configs/schedule.yaml: five gains shared by the joints, w_ci = 0.02
ENV_KWARGS = dict(mode="schedule", controller="smc_irc", scenario="realistic",
                  params="lam,K,phi,wn,zeta", w_ci=0.02)
# an evaluation seed: NativeVecEnv gives training episodes scenario seeds in [0, 2**31)
HELD_OUT_SEED = 2**32


class PrintProgress(BaseCallback):
    """A line to stderr every ``every`` steps: steps so far, mean return of the episodes that ended
    and the step rate.

    Parameters
    ----------
    every : int
        Environment steps (all sub-environments together) between lines.
    """

    def __init__(self, every: int) -> None:
        super().__init__()
        self.every = max(1, int(every))
        self._next = self.every
        self._start = time.perf_counter()

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self._next += self.every
            returns = [ep["r"] for ep in self.model.ep_info_buffer]
            mean = f"{np.mean(returns):.2f}" if returns else "-"
            rate = self.num_timesteps / (time.perf_counter() - self._start)
            print(f"  {self.num_timesteps} steps, mean episode return {mean}, {rate:.0f} steps/s",
                  file=sys.stderr)
        return True


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true",
                   help="0.2 s episodes, 2 envs, 200 steps (CI; default off)")
    p.add_argument("--timesteps", type=int, default=20_000,
                   help="environment steps, all envs together (default 20000; 200 with --smoke)")
    p.add_argument("--out", default=None,
                   help="folder for model.zip and vecnormalize.json (default: a temporary one)")
    args = p.parse_args()
    if args.timesteps < 1:
        p.error("--timesteps must be >= 1")
    torch.set_num_threads(1)        # small networks: threads cost more than they give
    if args.smoke:
        env_kwargs = {**ENV_KWARGS, "duration": 0.2}
        n_envs, timesteps, sac = 2, 200, dict(learning_starts=50, batch_size=32, buffer_size=1_000)
    else:
        env_kwargs = ENV_KWARGS
        n_envs, timesteps = 4, args.timesteps
        sac = dict(learning_starts=min(2_000, timesteps // 2), batch_size=256, buffer_size=100_000)

    venv = VecNormalize(VecMonitor(NativeVecEnv(env_kwargs, n_envs, seed=0)), gamma=0.98)
    model = SAC("MlpPolicy", venv, learning_rate=3e-4, gamma=0.98, train_freq=1, gradient_steps=1, seed=0,
                device="cpu", policy_kwargs=dict(net_arch=[64, 64]), **sac)
    print(f"training SAC for {timesteps} steps on {n_envs} envs", file=sys.stderr)
    start = time.perf_counter()
    model.learn(total_timesteps=timesteps, callback=PrintProgress(timesteps // 10))
    print(f"trained {model.num_timesteps} steps in {time.perf_counter() - start:.1f} s")

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out or tmp)
        out.mkdir(parents=True, exist_ok=True)
        model.save(out / "model.zip")
        # the statistics as plain JSON, not SB3's pickle (a pickle runs code when it is loaded)
        save_vecnormalize_atomic(venv, out / "vecnormalize.json")
        venv.close()

        # later, elsewhere: load both and play the policy deterministically
        model = SAC.load(out / "model.zip", device="cpu")
        norm = load_vecnormalize_stats(out / "vecnormalize.json")     # frozen: normalize_obs only
        env = gym.make("exo_gym:ExoLeg-v0", **env_kwargs)
        obs, info = env.reset(seed=0, options={"scenario_seed": HELD_OUT_SEED})
        done = False
        while not done:
            action, _ = model.predict(norm.normalize_obs(obs), deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        print(f"held-out seed {HELD_OUT_SEED}: J {info['J']:.3f}, "
              f"RMSE (deg) {np.round(info['rmse_deg'], 4)}, failed {info['failed']}")
        env.close()


if __name__ == "__main__":
    main()
