"""Gymnasium environments: ``ExoLeg-v0`` (:class:`ExoLegEnv`) and its native vector form
(:class:`ExoLegVectorEnv`, what ``gymnasium.make_vec("ExoLeg-v0", num_envs=N)`` builds), both
wrappers of the batch core :class:`ExoLegCore` (B episodes of one configuration).

``import exo_gym`` calls :func:`register_envs`, so ``gymnasium.make("exo_gym:ExoLeg-v0")``
works from code that never imported the package (Gymnasium imports the module before the
``:``).  The env classes are imported on first use, so registering costs no simulator import.
"""

from __future__ import annotations

import math

ENV_ID = "ExoLeg-v0"
#: The env's default episode length (s), control step (s) and control steps per schedule decision.
DEFAULT_DURATION, DEFAULT_DT, DEFAULT_DECISION_STEPS = 10.0, 0.002, 10

__all__ = ["ENV_ID", "DEFAULT_DURATION", "DEFAULT_DT", "DEFAULT_DECISION_STEPS", "MAX_EPISODE_STEPS",
           "episode_steps", "ExoLegCore", "ExoLegEnv", "ExoLegVectorEnv", "register_envs"]


def episode_steps(mode: str, n_steps: int, decision_steps: int) -> int:
    """Steps (``env.step`` calls) of a full episode: 1 in episodic mode, else one per decision interval.

    Parameters
    ----------
    mode : {"episodic", "schedule"}
    n_steps : int
        Control steps of an episode (duration / dt).
    decision_steps : int
        Control steps per schedule decision (the last interval may be shorter).
    """
    return 1 if mode == "episodic" else math.ceil(n_steps / decision_steps)


#: The registered ``max_episode_steps``: the default schedule episode's length (500), which no
#: episodic episode (1 step) reaches.  Gymnasium registers one limit per id and ``gym.make``
#: wraps every mode in a ``TimeLimit`` of it, so the registered limit must never end an episode
#: before the env does: registering episodic's 1 would cut schedule episodes after one step (and
#: mark every episodic step truncated as well as terminated).  A schedule configuration with more
#: decisions passes its own ``max_episode_steps`` to ``gym.make`` (``env.unwrapped.max_episode_steps``).
MAX_EPISODE_STEPS = episode_steps("schedule", round(DEFAULT_DURATION / DEFAULT_DT), DEFAULT_DECISION_STEPS)


def register_envs() -> None:
    """Register ``ExoLeg-v0`` with Gymnasium (a no-op if it is registered already)."""
    import gymnasium

    if ENV_ID in gymnasium.registry:
        return
    gymnasium.register(id=ENV_ID, entry_point="exo_gym.envs.exo_leg:ExoLegEnv",
                       vector_entry_point="exo_gym.envs.vector:ExoLegVectorEnv",
                       max_episode_steps=MAX_EPISODE_STEPS)


def __getattr__(name: str):
    if name == "ExoLegCore":
        from exo_gym.envs.core import ExoLegCore
        return ExoLegCore
    if name == "ExoLegEnv":
        from exo_gym.envs.exo_leg import ExoLegEnv
        return ExoLegEnv
    if name == "ExoLegVectorEnv":
        from exo_gym.envs.vector import ExoLegVectorEnv
        return ExoLegVectorEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
