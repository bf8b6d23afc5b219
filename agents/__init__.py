"""PPO gain tuners for ``ExoLeg-v0`` (stable-baselines3): training, callbacks, evaluation.

``exo-gym train`` and ``exo-gym evaluate`` are the command-line front ends
(:mod:`agents.cli`); :func:`agents.train.train` and
:func:`agents.evaluate.evaluate` the Python ones.  Importing this package
does not import torch; its modules do.
"""

__all__ = ["train", "evaluate", "callbacks", "files", "vec", "tbexport", "cli", "run_config", "run_folder",
           "episodes", "trained_policy"]
