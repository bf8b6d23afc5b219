"""RLlib trains PPO on ExoLeg-v0 (schedule mode, realistic) on the new API stack, on the project's Ray.

Ray starts as exo-gym's ``--backend ray`` starts it (:class:`exo_gym.sim.ray_backend.RayBackend`): a
private Ray on this machine, or, with ``--address HOST:PORT``, the cluster there (refused in one
line if nothing answers), so RLlib's env runners are Ray actors on that cluster's nodes.  RLlib's
env runners are processes of their own that never imported exo_gym, so the one adapter is here: a
creator registered under the env's name with ``tune.register_env`` that imports ``exo_gym`` (which
registers ``ExoLeg-v0`` with Gymnasium) and calls ``gymnasium.make``.  Then
``PPOConfig().environment("ExoLeg-v0")`` is all RLlib needs.  The trained RLModule then plays one
held-out episode deterministically in a plain Gymnasium loop, outside RLlib.

    pip install torch==2.13.0 && pip install -e ".[rl-libs]"    # the CPU torch first (README)
    python examples/rllib_ppo.py                     # 20 iterations of 4000 decisions, 2 env runners
    python examples/rllib_ppo.py --smoke             # 2 iterations of 0.2 s episodes (CI)
    python examples/rllib_ppo.py --address 10.0.0.5:6379 --env-runners 16   # on a cluster

Progress: one line per iteration.
"""

from __future__ import annotations

import argparse
import sys

import gymnasium as gym
import numpy as np
import ray
import torch
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
from ray.tune import register_env

from exo_gym.sim.ray_backend import RayBackend

# the env arguments of agents/configs/schedule.yaml: five gains shared by the joints, w_ci = 0.02
ENV_KWARGS = dict(mode="schedule", controller="smc_irc", scenario="realistic",
                  params="lam,K,phi,wn,zeta", w_ci=0.02)
# an evaluation seed: the env runners' episodes draw scenario seeds in [0, 2**31)
HELD_OUT_SEED = 2**32


# --8<-- [start:adapter]
def make_exo_leg(env_config: dict) -> gym.Env:
    """ExoLeg-v0 in an env runner: import exo_gym there (it registers the env), then make it."""
    import exo_gym  # noqa: F401

    return gym.make("ExoLeg-v0", **env_config)


register_env("ExoLeg-v0", make_exo_leg)
# --8<-- [end:adapter]


def parse_args(argv=None) -> argparse.Namespace:
    """The command line, checked: a bad value exits 2 with one line naming the option."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true", help="0.2 s episodes, 2 iterations of 80 decisions (CI)")
    p.add_argument("--address", default=None,
                   help="a running Ray cluster's HOST:PORT (default: a private Ray on this machine)")
    p.add_argument("--env-runners", type=int, default=None,
                   help="RLlib env runners, one CPU each (default: 1 with --smoke, else 2)")
    p.add_argument("--iterations", type=int, default=None, help="training iterations (default 2 smoke, 20)")
    p.add_argument("--seed", type=int, default=0, help="seed of RLlib and its env runners (default 0)")
    args = p.parse_args(argv)
    args.env_runners = args.env_runners or (1 if args.smoke else 2)
    args.iterations = args.iterations or (2 if args.smoke else 20)
    for opt, v in (("--env-runners", args.env_runners), ("--iterations", args.iterations)):
        if v < 1:
            p.error(f"{opt} must be >= 1, got {v}")
    return args


# --8<-- [start:config]
def ppo_config(env_kwargs: dict, env_runners: int, batch: int, minibatch: int, epochs: int,
               seed: int) -> PPOConfig:
    """PPO on the new API stack (RLModule, Learner, EnvRunner), the hyperparameters of schedule.yaml."""
    return (PPOConfig()
            .environment("ExoLeg-v0", env_config=env_kwargs)
            .env_runners(num_env_runners=env_runners, num_envs_per_env_runner=2)
            .training(train_batch_size_per_learner=batch, minibatch_size=minibatch, num_epochs=epochs,
                      lr=3e-4, gamma=0.98, lambda_=0.95, clip_param=0.2, vf_loss_coeff=0.5,
                      grad_clip=0.5)
            .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=[64, 64], fcnet_activation="tanh"))
            .debugging(seed=seed))
# --8<-- [end:config]


def play(module, env_kwargs: dict) -> dict:
    """One held-out episode with the RLModule's mean action (clipped to the action box); its info."""
    env = gym.make("ExoLeg-v0", **env_kwargs)
    obs, info = env.reset(seed=0, options={"scenario_seed": HELD_OUT_SEED})
    n_act = env.action_space.shape[0]
    done = False
    while not done:
        with torch.no_grad():
            out = module.forward_inference({"obs": torch.as_tensor(obs[None], dtype=torch.float32)})
        # the action distribution's inputs: means, then log standard deviations
        mean = out["action_dist_inputs"][0, :n_act].numpy()
        obs, reward, terminated, truncated, info = env.step(np.clip(mean, -1.0, 1.0))
        done = terminated or truncated
    env.close()
    return info


def refuse(message: str) -> None:
    """A bad option: one line on stderr, exit status 2 (as exo-gym's commands refuse)."""
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(2)


def main(argv=None) -> None:
    args = parse_args(argv)
    if args.smoke:
        env_kwargs, batch, minibatch, epochs = {**ENV_KWARGS, "duration": 0.2}, 80, 40, 2
    else:
        env_kwargs, batch, minibatch, epochs = ENV_KWARGS, 4000, 500, 5
    try:
        ray_backend = RayBackend(address=args.address)      # starts or joins Ray as exo-gym does
    except ValueError as exc:
        refuse(str(exc))
    try:
        if args.env_runners > ray_backend.cluster_cpus:
            refuse(f"--env-runners must be <= {ray_backend.cluster_cpus} (the Ray cluster's CPUs), "
                   f"got {args.env_runners}")
        algo = ppo_config(env_kwargs, args.env_runners, batch, minibatch, epochs, args.seed).build_algo()
        nodes = set(algo.env_runner_group.foreach_env_runner(
            lambda runner: ray.get_runtime_context().get_node_id(), local_env_runner=False))
        print(f"training PPO for {args.iterations} iterations: {args.env_runners} env runner(s) on "
              f"{len(nodes)} node(s) of a Ray cluster of {ray_backend.cluster_cpus} CPUs", flush=True)
        for i in range(args.iterations):
            r = algo.train()["env_runners"]
            print(f"  iteration {i + 1}/{args.iterations}: {int(r['num_env_steps_sampled_lifetime'])} "
                  f"decisions, mean episode return {r.get('episode_return_mean', float('nan')):.2f}",
                  flush=True)
        info = play(algo.get_module(), env_kwargs)
        print(f"held-out seed {HELD_OUT_SEED}: J {info['J']:.3f}, RMSE (deg) "
              f"{np.round(info['rmse_deg'], 4)}, failed {info['failed']}")
        algo.stop()
    finally:
        ray_backend.close()


if __name__ == "__main__":
    main()
