"""PPO in one file, CleanRL style, written for Gymnasium 1.x, on ExoLeg-v0's native vector env.

A self-contained continuous-action PPO (after CleanRL's ``ppo_continuous_action.py``: clipped
surrogate, GAE, value clipping, advantage normalisation, linear learning-rate decay) in PyTorch.
CleanRL's own script targets Gymnasium 0.29: its ``TransformObservation`` call and its
``infos["final_info"]`` episode logging break on 1.x.  Here:

* the environments are ``gymnasium.make_vec("exo_gym:ExoLeg-v0", num_envs=N)``, the native
  vector env (the fast path: all N episodes in one batched kernel call per step);
* autoreset is ``SAME_STEP`` (the episodic mode's default, asked for explicitly so that schedule
  mode uses it too): an ended episode is reset within the step, so every stored transition is a
  real one (no reset steps with reward 0); a truncated episode is bootstrapped from the value of
  its last observation, ``infos["final_obs"]``;
* episode returns and lengths come from Gymnasium 1.x's vector ``RecordEpisodeStatistics``
  (``infos["episode"]`` with its mask ``infos["_episode"]``), which reads the autoreset mode the
  env declares;
* observations are not normalised: the env scales them to order one itself.

Episodic mode (default): one step is one whole episode, the reward is -J and the observation the
scenario's drawn plant, so PPO learns gains for the plant it sees.  Schedule mode: the gains
every 20 ms.

    pip install torch==2.13.0 && pip install -e ".[rl]"    # the CPU torch first (README)
    python examples/cleanrl_ppo.py                  # episodic: 4096 episodes of 10 s: 134 s
    python examples/cleanrl_ppo.py --mode schedule  # 80,000 decisions (160 episodes): 27 s
    python examples/cleanrl_ppo.py --smoke          # 7.7 s

Progress (one line per update) goes to stderr, the result to stdout.

Times once compiled, on a 2-core machine shared with other work (load average 4-9), timed with
``time python examples/cleanrl_ppo.py ...``. The first run on a fresh install compiles the kernels
first (then cached for every later run; ``$EXO_GYM_KERNEL_DIR`` and ``$NUMBA_CACHE_DIR`` empty):
the ``--smoke`` run then took 60 s.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import deque

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers.vector import RecordEpisodeStatistics
from torch import nn
from torch.distributions.normal import Normal

# training draws scenario seeds from the env's generator; evaluate on one pinned seed
EVAL_SCENARIO_SEED = 2**32


def parse_args(argv=None) -> argparse.Namespace:
    """The command line: every option with its default."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mode", choices=["episodic", "schedule"], default="episodic",
                   help="ExoLeg-v0 mode (default episodic)")
    p.add_argument("--scenario", default="realistic", help="scenario preset (default realistic)")
    p.add_argument("--w-ci", type=float, default=0.02,
                   help="weight of the chattering term of J (default 0.02, as agents/configs/schedule.yaml: "
                        "encoder noise makes CI large on realistic)")
    p.add_argument("--num-envs", type=int, default=8, help="sub-environments (default 8)")
    p.add_argument("--num-steps", type=int, default=None,
                   help="steps per sub-environment per update (default 32 episodic, 250 schedule)")
    p.add_argument("--total-timesteps", type=int, default=None,
                   help="environment steps in all (default 4096 episodic, 80000 schedule)")
    p.add_argument("--learning-rate", type=float, default=3e-4, help="Adam step size (default 3e-4)")
    p.add_argument("--gamma", type=float, default=0.98, help="discount (default 0.98)")
    p.add_argument("--gae-lambda", type=float, default=0.95, help="GAE lambda (default 0.95)")
    p.add_argument("--num-minibatches", type=int, default=4, help="minibatches per epoch (default 4)")
    p.add_argument("--update-epochs", type=int, default=5, help="epochs per update (default 5)")
    p.add_argument("--clip-coef", type=float, default=0.2, help="surrogate clip (default 0.2)")
    p.add_argument("--ent-coef", type=float, default=0.0, help="entropy coefficient (default 0)")
    p.add_argument("--vf-coef", type=float, default=0.5, help="value loss coefficient (default 0.5)")
    p.add_argument("--max-grad-norm", type=float, default=0.5, help="gradient clip (default 0.5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the envs and the networks (default 0)")
    p.add_argument("--smoke", action="store_true",
                   help="0.2 s episodes, 4 envs, 2 updates of 8 steps (CI; default off)")
    args = p.parse_args(argv)
    episodic = args.mode == "episodic"
    if args.smoke:
        args.num_envs, args.num_steps, args.total_timesteps, args.duration = 4, 8, 64, 0.2
    else:
        args.duration = 10.0
        args.num_steps = args.num_steps or (32 if episodic else 250)
        args.total_timesteps = args.total_timesteps or (4096 if episodic else 80_000)
    for name in ("num_envs", "num_steps", "total_timesteps", "num_minibatches", "update_epochs"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    args.batch_size = args.num_envs * args.num_steps
    args.minibatch_size = max(1, args.batch_size // args.num_minibatches)
    args.num_iterations = max(1, args.total_timesteps // args.batch_size)
    return args


def layer_init(layer: nn.Linear, std: float = np.sqrt(2), bias_const: float = 0.0) -> nn.Linear:
    """Orthogonal weights and constant biases (CleanRL's initialisation)."""
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class Agent(nn.Module):
    """A Gaussian policy (state-independent log std) and a value function, two 64-unit tanh MLPs.

    Parameters
    ----------
    n_obs, n_act : int
        Sizes of one sub-environment's observation and action.
    """

    def __init__(self, n_obs: int, n_act: int) -> None:
        super().__init__()
        self.critic = nn.Sequential(layer_init(nn.Linear(n_obs, 64)), nn.Tanh(),
                                    layer_init(nn.Linear(64, 64)), nn.Tanh(),
                                    layer_init(nn.Linear(64, 1), std=1.0))
        self.actor_mean = nn.Sequential(layer_init(nn.Linear(n_obs, 64)), nn.Tanh(),
                                        layer_init(nn.Linear(64, 64)), nn.Tanh(),
                                        layer_init(nn.Linear(64, n_act), std=0.01))
        # start near the base gains (action 0, Table 3) with a modest spread
        self.actor_logstd = nn.Parameter(torch.full((1, n_act), -1.0))

    def get_value(self, x: torch.Tensor) -> torch.Tensor:
        """V(x), shape (B, 1)."""
        return self.critic(x)

    def get_action_and_value(self, x: torch.Tensor, action: torch.Tensor | None = None):
        """(action, log-probability, entropy, value) of observations ``x`` (B, n_obs); the
        action is sampled unless given."""
        mean = self.actor_mean(x)
        dist = Normal(mean, self.actor_logstd.expand_as(mean).exp())
        if action is None:
            action = dist.sample()
        return action, dist.log_prob(action).sum(1), dist.entropy().sum(1), self.critic(x)


def evaluate(agent: Agent, env_kwargs: dict) -> dict:
    """One episode with the policy's mean action on a pinned scenario seed: its last info."""
    env = gym.make("exo_gym:ExoLeg-v0", **env_kwargs)
    obs, info = env.reset(seed=0, options={"scenario_seed": EVAL_SCENARIO_SEED})
    done, ret = False, 0.0
    while not done:
        with torch.no_grad():
            action = agent.actor_mean(torch.as_tensor(obs, dtype=torch.float32)[None])[0].numpy()
        obs, reward, terminated, truncated, info = env.step(action)
        ret += reward
        done = terminated or truncated
    env.close()
    return {**info, "return": ret}


def main(argv=None) -> None:
    args = parse_args(argv)
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)        # tiny networks: threads cost more than they give
    env_kwargs = dict(mode=args.mode, scenario=args.scenario, duration=args.duration, w_ci=args.w_ci)

    # the fast path: Gymnasium's make_vec builds the native vector env (one kernel call a step)
    envs = gym.make_vec("exo_gym:ExoLeg-v0", num_envs=args.num_envs, vectorization_mode="vector_entry_point",
                        autoreset_mode=AutoresetMode.SAME_STEP, **env_kwargs)
    envs = RecordEpisodeStatistics(envs)
    n_obs = envs.single_observation_space.shape[0]
    n_act = envs.single_action_space.shape[0]
    agent = Agent(n_obs, n_act)
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)

    shape = (args.num_steps, args.num_envs)
    obs = torch.zeros((*shape, n_obs))
    actions = torch.zeros((*shape, n_act))
    logprobs, rewards, ends, values = (torch.zeros(shape) for _ in range(4))

    print(f"PPO on ExoLeg-v0 ({args.mode}, {args.scenario}): {args.num_iterations} updates of "
          f"{args.num_envs} envs x {args.num_steps} steps", file=sys.stderr)
    start = time.perf_counter()
    global_step = 0
    recent: deque = deque(maxlen=20)        # returns of the last episodes
    next_obs, _ = envs.reset(seed=args.seed)
    next_obs = torch.as_tensor(next_obs)
    for iteration in range(1, args.num_iterations + 1):
        optimizer.param_groups[0]["lr"] = (1.0 - (iteration - 1.0) / args.num_iterations) * args.learning_rate

        for step in range(args.num_steps):
            global_step += args.num_envs
            obs[step] = next_obs
            with torch.no_grad():
                action, logprob, _, value = agent.get_action_and_value(next_obs)
            values[step] = value.flatten()
            actions[step], logprobs[step] = action, logprob

            # the env clips actions to its Box(-1, 1)
            next_obs, reward, terminations, truncations, infos = envs.step(action.numpy())
            reward = reward.astype(np.float32)
            # SAME_STEP: `next_obs` of an ended episode is already the next episode's first
            # observation. A truncated episode (schedule mode, end of duration) did not end in
            # a terminal state: bootstrap its last reward from the value of its final observation.
            cut = np.flatnonzero(truncations & ~terminations)
            if cut.size:
                final = torch.as_tensor(np.stack(infos["final_obs"][cut]))
                with torch.no_grad():
                    reward[cut] += args.gamma * agent.get_value(final).flatten().numpy()
            rewards[step] = torch.as_tensor(reward)
            ends[step] = torch.as_tensor(terminations | truncations, dtype=torch.float32)
            next_obs = torch.as_tensor(next_obs)
            if "episode" in infos:          # Gymnasium 1.x: batched arrays and a mask
                recent.extend(infos["episode"]["r"][infos["_episode"]].tolist())

        # generalised advantage estimation; no bootstrap across the end of an episode
        with torch.no_grad():
            next_value = agent.get_value(next_obs).reshape(1, -1)
            advantages = torch.zeros_like(rewards)
            lastgaelam = 0
            for t in reversed(range(args.num_steps)):
                nextvalues = next_value if t == args.num_steps - 1 else values[t + 1]
                nextnonterminal = 1.0 - ends[t]
                delta = rewards[t] + args.gamma * nextvalues * nextnonterminal - values[t]
                lastgaelam = delta + args.gamma * args.gae_lambda * nextnonterminal * lastgaelam
                advantages[t] = lastgaelam
            returns = advantages + values

        b_obs, b_actions = obs.reshape(-1, n_obs), actions.reshape(-1, n_act)
        b_logprobs, b_advantages = logprobs.reshape(-1), advantages.reshape(-1)
        b_returns, b_values = returns.reshape(-1), values.reshape(-1)
        rng = np.random.default_rng(args.seed + iteration)
        for _ in range(args.update_epochs):
            order = rng.permutation(args.batch_size)
            for lo in range(0, args.batch_size, args.minibatch_size):
                mb = order[lo:lo + args.minibatch_size]
                _, newlogprob, entropy, newvalue = agent.get_action_and_value(b_obs[mb], b_actions[mb])
                ratio = (newlogprob - b_logprobs[mb]).exp()
                mb_adv = b_advantages[mb]
                if mb.size > 1:
                    mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
                clip = args.clip_coef
                pg_loss = torch.max(-mb_adv * ratio, -mb_adv * torch.clamp(ratio, 1 - clip, 1 + clip)).mean()
                newvalue = newvalue.view(-1)
                v_clipped = b_values[mb] + torch.clamp(newvalue - b_values[mb], -clip, clip)
                target = b_returns[mb]
                v_loss = 0.5 * torch.max((newvalue - target) ** 2, (v_clipped - target) ** 2).mean()
                loss = pg_loss - args.ent_coef * entropy.mean() + v_loss * args.vf_coef
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                optimizer.step()

        mean = f"{np.mean(recent):.3f}" if recent else "-"
        rate = global_step / (time.perf_counter() - start)
        print(f"  update {iteration}/{args.num_iterations}: {global_step} steps, {envs.episode_count} "
              f"episodes, mean return of the last {len(recent)} {mean}, {rate:.0f} steps/s", file=sys.stderr)
    envs.close()

    info = evaluate(agent, env_kwargs)
    gains = {k: np.round(v, 4).tolist() for k, v in info["gains"].items()}
    print(f"trained {global_step} steps in {time.perf_counter() - start:.1f} s; mean action on scenario seed "
          f"{EVAL_SCENARIO_SEED}: J {info['J']:.3f}, return {info['return']:.3f}, failed {info['failed']}, "
          f"gains {gains}")


if __name__ == "__main__":
    main()
