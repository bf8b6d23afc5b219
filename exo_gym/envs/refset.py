"""A set of references for ``ExoLeg-v0``: each episode tracks one, drawn from its scenario seed.

``ExoLeg-v0(reference=["schwartz:slow", "schwartz:fast"])`` (or ``"schwartz:*"``, or
``"winter,schwartz:free"``) trains a gain tuner across walking speeds; an env on the held-out
speed (``reference="schwartz:free"``) evaluates it.  The draw is
``numpy.random.default_rng([scenario_seed, DRAW_SALT]).integers(len(set))``: a seeded Generator of
the episode's own scenario seed, so a pinned ``scenario_seed`` pins the reference too, the env's
generator makes no extra draw, and a row of the vector env tracks the reference the single env
with the same seed tracks.

Each reference keeps everything the env derives from it: the kernel's reference arrays, the
episode's start on that reference, the episodic context (reference kind and period) and J's
scales and failure penalty (those of the Table 3 gains on that reference, so J is about 1 per
term on every reference).  The core's own ``sim`` and ``objective`` are those of the set's first
reference.  Episodic mode only: the schedule observation's scales and per-step reward weights are
one set for the whole batch (:mod:`exo_gym.envs._compiled`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from exo_gym.envs.observation import ContextObservation
from exo_gym.physics.gait import expand_reference_set
from exo_gym.sim.config import SimConfig
from exo_gym.sim.objective import Objective, Weights

__all__ = ["ReferenceSet", "DRAW_SALT", "is_reference_set", "reference_label"]

#: the second word of the draw's seed: keeps the reference draw apart from the scenario's draws
DRAW_SALT = 0x9A17


def is_reference_set(reference) -> bool:
    """Whether ``reference`` names several references (a list, ``a,b`` or a ``*`` pattern)."""
    if isinstance(reference, (list, tuple)):
        return True
    return isinstance(reference, str) and ("*" in reference or "," in reference)


def reference_label(ref, sim: SimConfig) -> str:
    """A reference's name in infos: the string it was given by, else its shipped name or kind."""
    return ref if isinstance(ref, str) else str(sim.ref.describe().get("name", sim.ref.name))


class ReferenceSet:
    """The per-reference parts of an episodic env whose episodes draw their reference.

    Parameters
    ----------
    spec : list or str
        The references (:func:`~exo_gym.physics.gait.expand_reference_set`).
    sim : SimConfig
        The first reference's settings; the others are copies with their reference.
    weights : Weights
    j_fail : float or None
    slices : dict
        The episodic observation's slices.
    low, high : numpy.ndarray
        The observation's bounds.
    """

    def __init__(self, spec, sim: SimConfig, weights: Weights, j_fail, slices, low, high) -> None:
        refs = expand_reference_set(spec)
        self.sims = [sim] + [dataclasses.replace(sim, reference=r) for r in refs[1:]]
        self.names = [reference_label(r, s) for r, s in zip(refs, self.sims, strict=True)]
        self.objectives = [Objective.for_config(s, weights, j_fail) for s in self.sims]
        self.jparams = [o.jparams() for o in self.objectives]
        self.cfgs = [s.cfg for s in self.sims]
        self.refs = [s.ref_args() for s in self.sims]
        self.contexts = [ContextObservation(s, slices, low, high) for s in self.sims]
        self._nominal = [s.episode_inputs(None) if s.scenario.is_nominal else None for s in self.sims]

    def __len__(self) -> int:
        return len(self.sims)

    def draw(self, scenario_seed: int) -> int:
        """The index of the reference of the episode with ``scenario_seed``."""
        return int(np.random.default_rng([int(scenario_seed), DRAW_SALT]).integers(len(self.sims)))

    def inputs(self, k: int, scenario_seed: int) -> tuple:
        """(state0, plant_vec, exo, noise, draw) of an episode on reference ``k``."""
        nominal = self._nominal[k]
        return nominal if nominal is not None else self.sims[k].episode_inputs(scenario_seed)
