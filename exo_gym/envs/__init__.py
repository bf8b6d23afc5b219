"""Gymnasium environments: ``ExoLeg-v0`` (:class:`ExoLegEnv`) and its native vector form
(:class:`ExoLegVectorEnv`, what ``gymnasium.make_vec("ExoLeg-v0", num_envs=N)`` builds), both
wrappers of the batch core :class:`ExoLegCore` (B episodes of one configuration).

``import exo_gym`` calls :func:`register_envs`, so ``gymnasium.make("exo_gym:ExoLeg-v0")``
works from code that never imported the package (Gymnasium imports the module before the
``:``).  The env classes are imported on first use, so registering costs no simulator import.
"""

from __future__ import annotations

ENV_ID = "ExoLeg-v0"

__all__ = ["ENV_ID", "ExoLegCore", "ExoLegEnv", "ExoLegVectorEnv", "register_envs"]


def register_envs() -> None:
    """Register ``ExoLeg-v0`` with Gymnasium (a no-op if it is registered already)."""
    import gymnasium

    if ENV_ID in gymnasium.registry:
        return
    gymnasium.register(id=ENV_ID, entry_point="exo_gym.envs.exo_leg:ExoLegEnv",
                       vector_entry_point="exo_gym.envs.vector:ExoLegVectorEnv")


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
