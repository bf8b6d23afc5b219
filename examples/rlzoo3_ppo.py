"""rl-zoo3 trains PPO on ExoLeg-v0 (schedule mode, realistic) from the project's hyperparameter file.

rl-zoo3 needs nothing but the env's registration: ``--gym-packages exo_gym`` imports the package,
which registers ``ExoLeg-v0``, and ``agents/configs/rlzoo3/ppo.yml`` holds the PPO hyperparameters
and the env arguments (``env_kwargs``).  This script runs rl-zoo3's own two commands, as a user
types them (printed before each runs), in a log folder:

    python -m rl_zoo3.train --algo ppo --env ExoLeg-v0 --gym-packages exo_gym --conf-file ppo.yml
    python -m rl_zoo3.enjoy --algo ppo --env ExoLeg-v0 --gym-packages exo_gym --folder logs ...

``enjoy`` plays the trained policy (deterministic, no rendering) and prints its mean episode reward.

    pip install torch==2.13.0 && pip install -e ".[rl-libs]"    # the CPU torch first (README)
    python examples/rlzoo3_ppo.py                    # 100,000 steps (the file says 2,000,000)
    python examples/rlzoo3_ppo.py --smoke            # 256 steps of 0.2 s episodes (CI)
    python examples/rlzoo3_ppo.py --logs runs/example-rlzoo3
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import agents

#: the hyperparameter file the project ships (installed with the package)
CONF = Path(agents.__file__).parent / "configs" / "rlzoo3" / "ppo.yml"
#: rl-zoo3's commands after ``python``: the env comes from its public registration only
TRAIN = ["-m", "rl_zoo3.train", "--algo", "ppo", "--env", "ExoLeg-v0", "--gym-packages", "exo_gym",
         "--conf-file", "agents/configs/rlzoo3/ppo.yml"]
ENJOY = ["-m", "rl_zoo3.enjoy", "--algo", "ppo", "--env", "ExoLeg-v0", "--gym-packages", "exo_gym",
         "--folder", "logs", "--no-render", "--deterministic", "-n", "500"]
#: the smoke run: 4 envs of 0.2 s episodes (10 decisions each), two PPO updates, no evaluation.
#: rl-zoo3's --env-kwargs replaces the file's env_kwargs whole, so all of them are repeated
SMOKE_TRAIN = ["-n", "256", "--eval-freq", "-1",
               "--hyperparams", "n_envs:4", "n_steps:32", "batch_size:64", "n_epochs:2",
               "--env-kwargs", "mode:'schedule'", "controller:'smc_irc'", "scenario:'realistic'",
               "params:'lam,K,phi,wn,zeta'", "w_ci:0.02", "duration:0.2"]


def run(args: list[str], cwd: Path) -> str:
    """Run ``python ARGS`` in ``cwd``, print the command, return its stdout (exit on failure)."""
    print("$ python " + " ".join(args), flush=True)
    p = subprocess.run([sys.executable, *args], cwd=cwd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"rl-zoo3 failed (exit {p.returncode}):\n{p.stdout[-2000:]}\n{p.stderr[-4000:]}")
    return p.stdout


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true", help="256 steps of 0.2 s episodes, 4 envs (CI)")
    p.add_argument("--timesteps", type=int, default=100_000,
                   help="training steps without --smoke (default 100000; the file's n_timesteps is 2000000)")
    p.add_argument("--logs", default=None, help="rl-zoo3's log folder (default: a temporary one)")
    args = p.parse_args()
    if args.timesteps < 1:
        p.error(f"--timesteps must be >= 1, got {args.timesteps}")
    # the file's path as installed; the printed commands give it relative to a checkout
    train = [CONF.as_posix() if a == TRAIN[-1] else a for a in TRAIN]
    extra = SMOKE_TRAIN if args.smoke else ["-n", str(args.timesteps)]
    with tempfile.TemporaryDirectory() as tmp:
        logs = Path(args.logs or tmp).resolve()
        logs.mkdir(parents=True, exist_ok=True)
        # rl-zoo3 writes under the log folder, relative to where it runs
        cwd = logs.parent
        run([*train, "--seed", "0", "--log-folder", logs.name, *extra], cwd)
        enjoy = [logs.name if a == "logs" else a for a in ENJOY]
        result = run(enjoy, cwd)
        # enjoy's last lines: the number of episodes, their mean reward and length
        print("\n".join(line for line in result.splitlines()
                        if line.startswith(("Mean reward", "Mean episode length")) or "Episodes" in line))


if __name__ == "__main__":
    main()
