"""TorchRL trains PPO on ExoLeg-v0 (schedule mode, realistic): GymEnv in a ParallelEnv, ClipPPOLoss + GAE.

TorchRL needs nothing but the env's registration: ``import exo_gym`` registers ``ExoLeg-v0`` and
``GymEnv("ExoLeg-v0", **env_kwargs)`` wraps it.  Both the single env and its parallel form (one
worker process per env, ``ParallelEnv``) pass TorchRL's own ``check_env_specs`` first.  The
training loop is TorchRL's PPO recipe: a ``Collector`` over the parallel env, GAE
advantages, ``ClipPPOLoss`` on minibatches drawn without replacement, Adam, gradient clipping.
The trained policy then plays one episode deterministically on a fresh single env.

    pip install torch==2.13.0 && pip install -e ".[rl-libs]"    # the CPU torch first (README)
    python examples/torchrl_ppo.py                   # 50,000 decisions (100 episodes of 10 s) on 2 workers
    python examples/torchrl_ppo.py --smoke           # 2 updates of 0.2 s episodes (CI)

Progress: one line per update.
"""

from __future__ import annotations

import argparse
from functools import partial

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
from torchrl.envs import ExplorationType, GymEnv, ParallelEnv, set_exploration_type
from torchrl.envs.utils import check_env_specs
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

import exo_gym  # noqa: F401  (registers ExoLeg-v0 with Gymnasium: all TorchRL needs)

# the env arguments of agents/configs/schedule.yaml: five gains shared by the joints, w_ci = 0.02
ENV_KWARGS = dict(mode="schedule", controller="smc_irc", scenario="realistic",
                  params="lam,K,phi,wn,zeta", w_ci=0.02)


def make_env(env_kwargs: dict) -> GymEnv:
    """One ExoLeg-v0 as a TorchRL env (a module-level function: ParallelEnv's workers call it)."""
    return GymEnv("ExoLeg-v0", **env_kwargs)


# --8<-- [start:envs]
def make_envs(env_kwargs: dict, workers: int, seed: int):
    """The single env and its parallel form, both through TorchRL's own checks."""
    env = GymEnv("ExoLeg-v0", **env_kwargs)
    check_env_specs(env, seed=seed)
    penv = ParallelEnv(workers, partial(make_env, env_kwargs))
    check_env_specs(penv, seed=seed)
    print(f"check_env_specs: GymEnv and ParallelEnv({workers}) pass", flush=True)
    return env, penv
# --8<-- [end:envs]


# --8<-- [start:ppo]
def make_ppo(env: GymEnv, width: int, gamma: float, lr: float):
    """Actor (tanh-squashed Gaussian on the action box), critic, GAE, ClipPPOLoss and Adam."""
    n_obs = env.observation_spec["observation"].shape[-1]
    n_act = env.action_spec.shape[-1]

    def mlp(n_out: int) -> nn.Sequential:
        return nn.Sequential(nn.Linear(n_obs, width), nn.Tanh(), nn.Linear(width, width), nn.Tanh(),
                             nn.Linear(width, n_out))

    actor = ProbabilisticActor(
        TensorDictModule(nn.Sequential(mlp(2 * n_act), NormalParamExtractor()),
                         in_keys=["observation"], out_keys=["loc", "scale"]),
        spec=env.action_spec, in_keys=["loc", "scale"], distribution_class=TanhNormal,
        distribution_kwargs={"low": env.action_spec.space.low, "high": env.action_spec.space.high},
        return_log_prob=True)
    critic = ValueOperator(mlp(1), in_keys=["observation"])
    gae = GAE(gamma=gamma, lmbda=0.95, value_network=critic, average_gae=True)
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_bonus=False, critic_coeff=0.5,
                       loss_critic_type="smooth_l1")
    return actor, gae, loss, torch.optim.Adam(loss.parameters(), lr=lr)
# --8<-- [end:ppo]


def train(penv: ParallelEnv, actor, gae, loss, optim, frames_per_batch: int, total_frames: int,
          epochs: int, minibatch: int) -> None:
    """TorchRL's PPO loop: collect, advantages, epochs of minibatches; one progress line per update."""
    # an MLP policy needs no extra transforms (InitTracker is for recurrent ones)
    collector = Collector(penv, actor, frames_per_batch=frames_per_batch, total_frames=total_frames,
                          auto_register_policy_transforms=False)
    buffer = ReplayBuffer(storage=LazyTensorStorage(frames_per_batch), sampler=SamplerWithoutReplacement(),
                          batch_size=minibatch)
    n_updates, done = -(-total_frames // frames_per_batch), 0
    for i, batch in enumerate(collector):
        done += batch.numel()
        with torch.no_grad():
            gae(batch)
        buffer.extend(batch.reshape(-1))
        for _ in range(epochs):
            for _ in range(frames_per_batch // minibatch):
                out = loss(buffer.sample())
                total = out["loss_objective"] + out["loss_critic"]
                optim.zero_grad()
                total.backward()
                nn.utils.clip_grad_norm_(loss.parameters(), 0.5)
                optim.step()
        print(f"  update {i + 1}/{n_updates}: {done} decisions, mean reward per decision "
              f"{batch['next', 'reward'].mean().item():.3f}", flush=True)
    collector.shutdown()          # and the env it collected from


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true", help="0.2 s episodes, 2 updates of 64 decisions (CI)")
    p.add_argument("--workers", type=int, default=2, help="ParallelEnv worker processes (default 2)")
    p.add_argument("--seed", type=int, default=0, help="seed of the envs and the networks (default 0)")
    args = p.parse_args()
    if args.workers < 1:
        p.error(f"--workers must be >= 1, got {args.workers}")
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    if args.smoke:
        env_kwargs = {**ENV_KWARGS, "duration": 0.2}
        frames, total, epochs, minibatch = 64, 128, 2, 32
    else:
        env_kwargs, frames, total, epochs, minibatch = ENV_KWARGS, 5000, 50_000, 5, 500

    env, penv = make_envs(env_kwargs, args.workers, args.seed)
    actor, gae, loss, optim = make_ppo(env, width=64, gamma=0.98, lr=3e-4)
    print(f"training PPO for {total} decisions on {args.workers} ParallelEnv workers", flush=True)
    train(penv, actor, gae, loss, optim, frames, total, epochs, minibatch)     # closes penv

    # one whole episode, the policy's mean action (TanhNormal's deterministic sample)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        env.set_seed(args.seed + 1)
        episode = env.rollout(10**6, actor)      # stops at the episode's end
    print(f"deterministic episode: {episode.shape[0]} decisions, "
          f"return {episode['next', 'reward'].sum().item():.3f}")
    env.close()


if __name__ == "__main__":
    main()
