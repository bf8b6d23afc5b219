"""Gains tuned across walking speeds, evaluated on a held-out one.

The episodic ``ExoLeg-v0`` draws each episode's reference from four of Schwartz et al.'s speed
classes; a seeded random search over the IRC filter gains keeps the candidate with the best mean
J over the same training episodes, and both it and Table 3 are then scored on the held-out free
speed.  Schwartz's data give no stride time: every speed runs at ``--gait-period`` (Winter's
1.1396 s by default).

    python examples/walking_speeds.py            # 24 candidates x 8 episodes of 4 s: seconds
    python examples/walking_speeds.py --smoke    # 4 candidates x 4 episodes of 0.5 s (CI)
"""

from __future__ import annotations

import argparse

import numpy as np

from exo_gym.envs import ExoLegEnv

TRAIN = ["schwartz:very-slow", "schwartz:slow", "schwartz:fast", "schwartz:very-fast"]
HELD_OUT = "schwartz:free"


def mean_j(env: ExoLegEnv, action: np.ndarray, seeds) -> float:
    """Mean J of ``action`` over the episodes of ``seeds`` (each draws its speed from its seed)."""
    out = []
    for s in seeds:
        env.reset(seed=int(s))
        out.append(-env.step(action)[1])
    return float(np.mean(out))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true", help="a few short episodes (CI)")
    p.add_argument("--gait-period", type=float, default=1.1396, help="seconds per stride (default 1.1396)")
    args = p.parse_args()
    n_cand, n_ep, duration = (4, 4, 0.5) if args.smoke else (24, 8, 4.0)
    kw = {"controller": "smc_irc", "duration": duration, "gait_period": args.gait_period}
    train = ExoLegEnv(reference=TRAIN, **kw)
    held = ExoLegEnv(reference=HELD_OUT, **kw)
    rng = np.random.default_rng(0)
    seeds = rng.integers(2**31, size=n_ep)
    table3 = np.zeros(train.action_space.shape, np.float32)
    best, best_j = table3, mean_j(train, table3, seeds)
    for a in rng.uniform(-1.0, 1.0, (n_cand, train.action_space.shape[0])).astype(np.float32):
        j = mean_j(train, a, seeds)
        if j < best_j:
            best, best_j = a, j
    print(f"training speeds {', '.join(TRAIN)}: Table 3 J {mean_j(train, table3, seeds):.3f}, "
          f"best of {n_cand} J {best_j:.3f} with {train.action_to_gains(best).to_dict()}")
    test = rng.integers(2**31, size=n_ep)
    print(f"held-out {HELD_OUT}: Table 3 J {mean_j(held, table3, test):.3f}, "
          f"tuned J {mean_j(held, best, test):.3f}")


if __name__ == "__main__":
    main()
