"""PPO (stable-baselines3) schedules the five SMC + IRC gains every 20 ms on the ``realistic`` scenario.

Training steps all episodes in one batched kernel call through the project's native vector env
adapter, ``agents.vec.NativeVecEnv`` (what ``exo-gym train`` uses), under SB3's ``VecMonitor`` and
``VecNormalize``. The model and its normalisation statistics are saved, loaded back and played
deterministically on one held-out scenario seed. Progress: one line per rollout.

    pip install torch==2.13.0 && pip install -e ".[rl]"    # the CPU torch first (README)
    python examples/sb3_ppo_schedule.py              # 100,000 steps of 16 envs: 21 s
    python examples/sb3_ppo_schedule.py --smoke      # 9.8 s
    python examples/sb3_ppo_schedule.py --out runs/example-sb3

Times once compiled, on a 2-core machine shared with other work (load average 4-9), timed with
``time python examples/sb3_ppo_schedule.py ...``. The first run on a fresh install compiles the kernels
first (then cached for every later run; ``$EXO_GYM_KERNEL_DIR`` and ``$NUMBA_CACHE_DIR`` empty):
the ``--smoke`` run then took 38 s.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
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
    """One line per rollout: steps so far and the mean return of the episodes that ended."""

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        returns = [ep["r"] for ep in self.model.ep_info_buffer]
        mean = f"{np.mean(returns):.2f}" if returns else "-"
        print(f"  {self.num_timesteps} steps, mean episode return {mean}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true", help="0.2 s episodes, 4 envs, 128 steps (CI)")
    p.add_argument("--out", default=None,
                   help="folder for model.zip and vecnormalize.json (default: a temporary one)")
    args = p.parse_args()
    torch.set_num_threads(1)
    if args.smoke:
        env_kwargs = {**ENV_KWARGS, "duration": 0.2}
        n_envs, timesteps, ppo = 4, 128, dict(n_steps=16, batch_size=64, n_epochs=2)
    else:
        env_kwargs = ENV_KWARGS
        n_envs, timesteps, ppo = 16, 100_000, dict(n_steps=256, batch_size=1024, n_epochs=5)

    venv = VecNormalize(VecMonitor(NativeVecEnv(env_kwargs, n_envs, seed=0)), gamma=0.98)
    model = PPO("MlpPolicy", venv, learning_rate=3e-4, gamma=0.98, seed=0, device="cpu",
                policy_kwargs=dict(net_arch=[64, 64], log_std_init=-2.0), **ppo)
    print(f"training PPO for {timesteps} steps on {n_envs} envs")
    model.learn(total_timesteps=timesteps, callback=PrintProgress())

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out or tmp)
        out.mkdir(parents=True, exist_ok=True)
        model.save(out / "model.zip")
        # the statistics as plain JSON, not SB3's pickle (a pickle runs code when it is loaded)
        save_vecnormalize_atomic(venv, out / "vecnormalize.json")
        venv.close()

        # later, elsewhere: load both and play the policy deterministically
        model = PPO.load(out / "model.zip", device="cpu")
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
