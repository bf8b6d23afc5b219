"""ExoLeg-v0 from a plain Gymnasium loop: no RL library, only ``gymnasium.make``.

Part 1 plays one schedule-mode episode on the ``realistic`` scenario, with random gains every
decision interval (20 ms). Part 2 is a random search over the paper's two IRC gains (wn, zeta) in
episodic mode, where one ``step`` is one whole episode and the reward is ``-J``. Part 3 is the
fast path for the same search: ``gymnasium.make_vec`` builds the native vector env, which runs
all candidates' episodes in one batched kernel call, one candidate per sub-environment; its
episodic default, same-step autoreset, makes every step a batch of real episodes.

    python examples/plain_gym_loop.py            # 10 s episodes, 50 candidates: 6.7 s
    python examples/plain_gym_loop.py --smoke    # 1 s episodes, 5 candidates: 4.5 s

Progress (one line per candidate) goes to stdout with the results.

Times once compiled, on a 2-core machine shared with other work (load average 4-9), timed with
``time python examples/plain_gym_loop.py ...``. The first run on a fresh install compiles the kernels
first (then cached for every later run; ``$EXO_GYM_KERNEL_DIR`` and ``$NUMBA_CACHE_DIR`` empty):
the ``--smoke`` run then took 73 s.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np


def schedule_episode(duration: float) -> None:
    """One episode with a random action (the gains of the next 20 ms) at every step."""
    env = gym.make("exo_gym:ExoLeg-v0", mode="schedule", scenario="realistic", duration=duration)
    obs, info = env.reset(seed=0)
    env.action_space.seed(0)
    total, steps = 0.0, 0
    while True:
        action = env.action_space.sample()  # your policy here
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
        steps += 1
        if terminated or truncated:
            break
    print(f"schedule: {steps} steps, return {total:.2f}, failed {info['failed']}, "
          f"RMSE (deg) {np.round(info['rmse_deg'], 4)}")
    env.close()


def random_search(duration: float, candidates: int) -> None:
    """Random search over (wn, zeta) of SMC + IRC on the nominal scenario."""
    env = gym.make("exo_gym:ExoLeg-v0", mode="episodic", controller="smc_irc", duration=duration)
    env.reset(seed=0)
    _, reward, *_ = env.step(np.zeros(2, np.float32))  # action 0 is Table 3 exactly
    print(f"episodic: Table 3 reward {reward:.4f} (-J; Table 3 scores J = 6 on nominal)")
    rng = np.random.default_rng(0)
    best = (reward, np.zeros(2, np.float32))
    for i in range(candidates):
        a = rng.uniform(-1, 1, 2).astype(np.float32)
        env.reset()
        _, r, *_ = env.step(a)
        if r > best[0]:
            best = (r, a)
        print(f"  candidate {i + 1}/{candidates}: reward {r:.4f}, best {best[0]:.4f}")
    gains = env.unwrapped.action_to_gains(best[1])
    print(f"best of {candidates}: reward {best[0]:.4f}, gains {gains}")
    env.close()


def batched_search(duration: float, candidates: int) -> None:
    """Part 2's search as one step of the native vector env: the same candidates, all at once."""
    envs = gym.make_vec("exo_gym:ExoLeg-v0", num_envs=candidates, mode="episodic", controller="smc_irc",
                        duration=duration)
    envs.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (candidates, 2)).astype(np.float32)  # part 2's
    _, rewards, terminated, _, infos = envs.step(actions)
    assert terminated.all() and infos["_final_info"].all()   # one real episode per sub-environment
    best = int(np.argmax(rewards))
    print(f"batched: {candidates} episodes in one step ({envs.metadata['autoreset_mode'].name} autoreset), "
          f"best reward {rewards[best]:.4f}, J {infos['final_info']['J'][best]:.4f}")
    envs.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true", help="short episodes and few candidates (CI)")
    args = p.parse_args()
    duration, candidates = (1.0, 5) if args.smoke else (10.0, 50)
    schedule_episode(duration)
    random_search(duration, candidates)
    batched_search(duration, candidates)


if __name__ == "__main__":
    main()
