"""The size of a training run, checked against :mod:`exo_gym.sim.limits` before any work.

:func:`check_run` builds the run's env (so bad env arguments are refused in one line) and
:func:`check_budget` refuses a run over the limits: the RK4 steps of training and of the held-out
evaluations, the memory of the parallel envs, of the rollout buffer and of the policy, and PPO's
sample passes.  Both run before a run folder exists.
"""

from __future__ import annotations

from exo_gym.io import first_line
from exo_gym.sim import limits

from .episodes import open_env
from .run_config import HYPERPARAM_DEFAULTS, eval_every
from .zoo_format import net_arch_widths, ppo_policy_kwargs

__all__ = ["SGD_SAMPLE_LIMIT", "trained_steps", "check_budget", "check_run", "probe_env"]

SGD_SAMPLE_LIMIT = limits.LIMITS["sgd_samples"]      # old name; the limit lives in exo_gym.sim.limits


def trained_steps(timesteps: int, n_steps: int, n_envs: int) -> int:
    """Steps PPO trains for a request of ``timesteps``: whole rollouts of ``n_steps x n_envs``."""
    rollout = int(n_steps) * int(n_envs)
    return -(-int(timesteps) // rollout) * rollout


def _policy_parameters(hp: dict, n_obs: int, dim: int) -> int:
    """Weights and biases of the actor and the critic (each an MLP of ``net_arch``)."""
    arch = (ppo_policy_kwargs(hp.get("policy_kwargs")) or {}).get("net_arch", [64, 64])
    widths = [n_obs, *net_arch_widths(arch, "policy_kwargs.net_arch"), dim]
    return 2 * sum(a * b + b for a, b in zip(widths[:-1], widths[1:], strict=True))


def check_budget(conf: dict, env) -> None:
    """Refuse, before any work, a run over the limits of :mod:`exo_gym.sim.limits`.

    Parameters
    ----------
    conf : dict
        The resolved run configuration (what ``config.json`` holds).
    env : gymnasium.Env
        The run's env (its simulator's size and spaces).

    Raises
    ------
    exo_gym.sim.limits.LimitError
        The RK4 steps of training and of the held-out evaluations, the parallel envs' and the
        rollout buffer's memory, the policy's parameters, or PPO's sample passes (``n_epochs`` x
        steps, :data:`SGD_SAMPLE_LIMIT`) over their limit.
    """
    hp, ex = conf["hyperparams"], conf["exo_gym"]
    n_envs, requested = conf["n_envs"], conf["timesteps"]
    n_steps = int(hp.get("n_steps", HYPERPARAM_DEFAULTS["n_steps"]))
    steps = trained_steps(requested, n_steps, n_envs)
    u = env.unwrapped
    sim = u.sim
    control_per_step = sim.n_steps if u.mode == "episodic" else u.decision_steps
    every = eval_every(ex["eval_freq"], requested, n_steps * n_envs)
    evals = steps // every + 2
    episodes = -(-steps * control_per_step // sim.n_steps) + n_envs + evals * ex["eval_episodes"]
    sim.check_size(n_envs, what=f"--n-envs {n_envs} (parallel episodes)")
    n_obs, dim = int(env.observation_space.shape[0]), int(env.action_space.shape[0])
    # SB3's RolloutBuffer (float32): observations, actions, 6 scalars per step; copied once for minibatches
    limits.check_memory(2 * 4.0 * n_steps * n_envs * (n_obs + dim + 6),
                        f"the rollout buffer (n_steps {n_steps} x n_envs {n_envs})")
    limits.check_memory(4 * 4.0 * _policy_parameters(hp, n_obs, dim),
                        "the policy (weights, gradients and Adam's two moments)")
    limits.check_work(episodes, sim.n_steps, sim.substeps,
                      f"train ({steps} steps of {n_envs} envs and {evals} held-out evaluations of "
                      f"{ex['eval_episodes']} episodes)")
    passes = float(hp.get("n_epochs", HYPERPARAM_DEFAULTS["n_epochs"])) * steps
    limits.check(passes, "sgd_samples",
                 "n_epochs x steps (PPO's sample passes)")


def probe_env(env_kwargs: dict):
    """The env of ``env_kwargs``, or a one-line ValueError naming env_kwargs."""
    try:
        return open_env(env_kwargs)
    except limits.LimitError:
        raise
    except (ValueError, TypeError, KeyError, AttributeError) as exc:
        msg = first_line(exc)
        raise ValueError(f"env_kwargs: {msg}") from None


def check_run(conf: dict) -> None:
    """The env arguments (by building the env) and the work's size, before anything is written."""
    env = probe_env(conf["env_kwargs"])
    try:
        check_budget(conf, env)
    finally:
        env.close()
