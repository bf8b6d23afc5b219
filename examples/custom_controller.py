"""Write your own controller: an adaptive-gain SMC registered from outside the package.

The switching gain K of this SMC is not fixed but a state of the controller, adapted
online as in Plestan, Shtessel, Brégeault and Poznyak, "New methodologies for adaptive
sliding mode control", Int. J. Control 83(9), 2010 (their first law)::

    tau  = tau_eq + K sat(s / phi)
    dK/dt = gamma |s| sign(|s| - phi)      while K > K_min,   K >= K_min = 0.1 K0

K grows while the sliding variable is outside the boundary layer (|s| > phi) and decays
inside it, so the gain settles near the smallest value that keeps the loop sliding. Its
Euler update once per control period, K[k+1] = max(K_min, K[k] + Ts dK/dt), happens
after the command is computed with K[k]. The gains are lam, K0 (the initial K), phi and
gamma. K is carried in the kernel's controller state, so it stays continuous when an RL
policy changes the gains mid-episode: a new K0 resets nothing, a new gamma changes the rate.

Nothing in the package is edited: this file defines the gains, the compiled law and a
:class:`exo_gym.ControllerSpec`, registers it, and then uses it everywhere a built-in
controller goes: ``exo_gym.simulate``, ``gymnasium.make("exo_gym:ExoLeg-v0", ...)`` and
the ``exo-gym tune`` command, called from Python as ``exo-gym --plugin THIS_FILE tune ...``
so that the re-run command it prints works in a shell too; at the end it prints the
shell commands that use the controller the same way (every command takes ``--plugin``).

    python examples/custom_controller.py          # 10 s episodes, a DE budget of 300: 6.7 s
    python examples/custom_controller.py --smoke  # 1 s episodes, a budget of 40: 4.9 s
    python examples/custom_controller.py --out DIR   # where tune writes (default runs/custom-controller)

Times once compiled, on a 2-core machine shared with other work (load average 4-9), timed with
``time python examples/custom_controller.py ...``. The first run on a fresh install compiles the kernels
first (then cached for every later run; ``$EXO_GYM_KERNEL_DIR`` and ``$NUMBA_CACHE_DIR`` empty):
the ``--smoke`` run then took 49 s.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
from numba import njit

import exo_gym
from exo_gym._jit import FASTMATH
from exo_gym.cli import main as exo_gym_cli
from exo_gym.control import ControllerSpec, Gains, register_controller, sat, smc_equivalent

NAME = "adaptive_smc"
LAM, K0, PHI, GAMMA = 0, 1, 2, 3   # rows of the gain array, in the order of the fields below
K_MIN_RATIO = 0.1                  # K never drops below K_MIN_RATIO * K0


@dataclass(frozen=True)
class AdaptiveSMCGains(Gains):
    """Gains of the adaptive SMC: Table 3's lam, a small initial K and a wide boundary layer.

    In discrete time (Ts = 2 ms) the sliding variable chatters in a band that widens with K;
    when that band is wider than phi, |s| > phi never ends and K runs away. Table 3's
    K = 5 already chatters at full amplitude, so the defaults start lower (K0 = 1) with a
    wider layer (phi = 0.05 rad/s) and a slow rate; with gamma >= 20 and phi = 0.02 the
    nominal loop diverges, as ``exo-gym tune`` finds out and penalises.
    """

    lam: float | tuple = (60.0, 65.0, 50.0)
    K0: float | tuple = 1.0
    phi: float | tuple = 0.05
    gamma: float | tuple = 20.0       # Nm per (rad/s) per s
    controller = NAME


@njit(cache=True, fastmath=FASTMATH, forceinline=True)
def adaptive_init(gains, cs):
    """At step 0 the adapted gain K (cs[0:3]) starts at K0."""
    for j in range(3):
        cs[j] = gains[K0, j]


@njit(cache=True, fastmath=FASTMATH, forceinline=True)
def adaptive_law(gains, nom, qm, dqm, ref, cs, pre, ts, tau, s, e, de):
    """One control step: tau = tau_eq + K sat(s / phi), then adapt K (cs[0:3])."""
    smc_equivalent(gains[LAM], nom, qm, dqm, ref, tau, s, e, de)
    for j in range(3):
        k = cs[j]
        phi = gains[PHI, j]
        tau[j] += k * sat(s[j] / phi)
        a = abs(s[j])
        rate = gains[GAMMA, j] * a if a > phi else -gains[GAMMA, j] * a
        cs[j] = max(K_MIN_RATIO * gains[K0, j], k + ts * rate)


def adaptive_python(g, tau_eq, s, ts, state):
    """The same law in numpy, for the plain-Python reference loop (exo_gym.sim.pyref)."""
    k = state.setdefault("K", g["K0"].copy())
    tau = tau_eq + k * np.clip(s / g["phi"], -1.0, 1.0)
    a = np.abs(s)
    rate = np.where(a > g["phi"], g["gamma"] * a, -g["gamma"] * a)
    state["K"] = np.maximum(K_MIN_RATIO * g["K0"], k + ts * rate)
    return tau


SPEC = ControllerSpec(
    name=NAME, label="Adaptive SMC", colour="tab:purple", gains=AdaptiveSMCGains,
    bounds={"lam": (10.0, 300.0), "K0": (0.5, 50.0), "phi": (0.002, 0.2), "gamma": (0.1, 1000.0)},
    law=adaptive_law, init=adaptive_init, state_width=3, python_law=adaptive_python,
    description="SMC whose switching gain adapts to |s| (Plestan et al. 2010)",
    reference="Plestan, Shtessel, Bregeault, Poznyak, Int. J. Control 83(9), 2010")
register_controller(SPEC, replace=True)


def run_simulate(duration: float) -> dict:
    res = exo_gym.simulate(NAME, duration=duration, record=False)
    m = res.metrics
    print(f"simulate: RMSE (deg) {np.round(m.rmse_deg, 4)}, CI (Nm) {np.round(m.chattering_index, 1)}, "
          f"failed {m.failed}")
    # a narrow layer and a fast rate: the discrete-time chattering band exceeds phi and K runs away
    runaway = exo_gym.simulate(NAME, duration=max(duration, 2.0), phi=0.02, gamma=100.0, record=False).metrics
    print(f"simulate, phi=0.02 gamma=100: failed {runaway.failed} ({runaway.fail_reason or 'no failure'})")
    return res.to_dict()


def run_env(duration: float) -> float:
    env = gym.make("exo_gym:ExoLeg-v0", controller=NAME, mode="schedule", duration=duration)
    obs, info = env.reset(seed=0)
    total, steps = 0.0, 0
    while True:
        obs, reward, terminated, truncated, info = env.step(np.zeros(env.action_space.shape, np.float32))
        total += reward
        steps += 1
        if terminated or truncated:
            break
    print(f"env: {steps} decision steps, return {total:.3f}, RMSE (deg) {np.round(info['rmse_deg'], 4)}")
    env.close()
    return total


def plugin_path() -> str:
    """This file as a shell would name it: relative to the working folder if it is below it."""
    here = Path(__file__).resolve()
    rel = os.path.relpath(here)
    return str(here) if rel.startswith("..") else rel


def run_tune(duration: float, budget: int, out: Path) -> dict:
    # "--plugin this file": the command then knows the controller as a shell's exo-gym would,
    # and the re-run command it prints (and records in result.json) carries the --plugin
    code = exo_gym_cli(["--plugin", plugin_path(), "tune", "--controller", NAME, "--params", "K0,gamma",
                        "--duration", str(duration), "--budget", str(budget), "--seed", "0",
                        "--out", str(out), "--overwrite", "--quiet"])
    if code != 0:
        raise SystemExit(f"exo-gym tune exited {code}")
    result = json.loads((out / "result.json").read_text())
    print(f"tune: gains {result['gains']}, objective {result['objective']['name']} "
          f"{result['objective']['value']:.6g} (default gains {result['objective']['table3_value']:.6g}); "
          f"result in {out}/")
    return result


def shell_commands(duration: float) -> list[str]:
    """The same controller from a shell: every exo-gym command accepts it after --plugin."""
    head = ["exo-gym", "--plugin", plugin_path()]
    return [shlex.join(head + ["simulate", "--controller", NAME, "--duration", f"{duration:g}"]),
            shlex.join(head + ["robustness", "--controller", NAME, "--scenario", "realistic",
                               "--episodes", "8", "--duration", f"{duration:g}"])]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="1 s episodes and a tiny tuning budget")
    parser.add_argument("--out", default="runs/custom-controller", type=Path,
                        help="folder exo-gym tune writes, replaced if it exists "
                             "(default runs/custom-controller)")
    args = parser.parse_args(argv)
    duration, budget = (1.0, 40) if args.smoke else (10.0, 300)
    run_simulate(duration)
    run_env(duration)
    run_tune(duration, budget, args.out)
    print("from a shell:")
    for line in shell_commands(duration):
        print(f"  {line}")


if __name__ == "__main__":
    main()
