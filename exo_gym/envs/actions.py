"""Actions of ``ExoLeg-v0``: their parsing and the gain map they go through.

:func:`action_array` takes an action as the compiled step reads it; :class:`ActionMap` maps
action coordinates to gain arrays with the compiled
:func:`~exo_gym.envs._compiled.before_segment` the step uses (the
:func:`exo_gym.control.gainspace.map_row` of ``GainSpace.to_array``), both ways through the
:class:`~exo_gym.control.gainspace.GainSpace`, and checks ``reset`` options.
"""

from __future__ import annotations

from numbers import Integral

import numpy as np

from exo_gym import fields as fl
from exo_gym.control.gainspace import GainSpace
from exo_gym.envs._compiled import SNAP, before_segment

__all__ = ["is_int", "check_reset_seed", "action_array", "ActionMap", "gain_table"]


def is_int(x) -> bool:
    """True for an integer that is not a bool (numpy integers included)."""
    return isinstance(x, Integral) and not isinstance(x, bool)


def check_reset_seed(seed, name: str = "seed"):
    """A ``reset`` seed: None or an integer (not a bool) in [0, 2**63), as ``int``; a one-line
    ValueError naming ``name`` otherwise (numpy would take 2**80 and Gymnasium pass it on)."""
    if seed is None:
        return None
    if not is_int(seed) or not 0 <= seed < 2**63:
        raise ValueError(f"{name} must be None or an integer in [0, 2**63), got {seed!r}")
    return int(seed)


#: Action dtypes the compiled step takes as they are (it reads every entry as a float64).
_STEP_DTYPES = (np.dtype(np.float64), np.dtype(np.float32))


def action_array(action, what: str = "action") -> np.ndarray:
    """``action`` as an array the compiled step takes.

    float64 and float32 arrays pass unchanged; other real dtypes (float16, long double,
    signed and unsigned integers, non-native byte order) are cast to float64, which
    represents them exactly, so every real dtype gives the step of the same values.

    Parameters
    ----------
    action : array_like
        An action (or a batch of actions).
    what : str
        Its name in the error message.

    Returns
    -------
    numpy.ndarray
        Of dtype float64 or float32.

    Raises
    ------
    TypeError
        For an action that is not real numbers (dtype bool, complex, object, strings,
        datetimes, ...): the dtype is named, instead of a compiler error from the kernel.
    """
    a = np.asarray(action)
    dt = a.dtype
    if dt == _STEP_DTYPES[0] or dt == _STEP_DTYPES[1]:
        return a
    if dt.kind in "fiu":
        return a.astype(np.float64)
    raise TypeError(f"{what} must hold real numbers (a float or integer array), got dtype {dt}")


class ActionMap:
    """The gain map of one configuration: :class:`GainSpace` ``space`` and its compiled form.

    Parameters
    ----------
    space : GainSpace
    index : numpy.ndarray
        The compiled step's ``index`` (:func:`~exo_gym.envs._compiled.step_index`).
    num_rows : int
        Rows of the batch (for the error message of a non-finite action).

    Attributes
    ----------
    table, base : numpy.ndarray
        The (6, dim) map table and (NGAIN, 3) base gains of ``space``.
    """

    def __init__(self, space: GainSpace, index: np.ndarray, num_rows: int) -> None:
        self.space = space
        self.dim = space.dim
        self.table, self.base = space.table, space.base_array
        self.index = index
        self.num_rows = num_rows

    def to_gains(self, action):
        """Action coordinates -> the controller's gains object (clipped to [-1, 1])."""
        return self.space.to_gains(np.clip(np.asarray(action, dtype=float), -1.0, 1.0))

    def from_gains(self, gains) -> np.ndarray:
        """Gains (object, dict, file or (NGAIN, 3) array) -> action coordinates (float32, clipped)."""
        return self.space.from_gains(gains).astype(np.float32)

    def map(self, actions: np.ndarray, states: np.ndarray) -> tuple:
        """Actions (n, dim) -> gain arrays (n, NGAIN, 3), coordinates (n, dim), snapshot (n, SNAP)
        of ``states`` (n, NSTATE), as the step maps them.

        Raises
        ------
        ValueError
            If an action is not finite.
        """
        n = actions.shape[0]
        g = np.empty((n, fl.NGAIN, 3))
        u = np.empty((n, self.dim))
        snap = np.empty((n, SNAP))
        if not before_segment(actions, self.table, self.base, states, self.index, g, u, snap):
            self.not_finite(actions)
        return g, u, snap

    def not_finite(self, actions: np.ndarray) -> None:
        """Refuse actions with a NaN or an infinity (nothing has been run)."""
        bad = int(np.flatnonzero(~np.isfinite(actions).all(axis=1))[0])
        where = f" (sub-environment {bad})" if self.num_rows > 1 else ""
        raise ValueError(f"action must be finite, got {actions[bad]!r}{where}")

    def parse_options(self, options, mode: str) -> tuple[int | None, np.ndarray]:
        """Validate ``reset(options=...)`` of one row: (scenario seed or None, initial coordinates (dim,)).

        Raises
        ------
        ValueError
            For an unknown key, a bad ``scenario_seed`` or ``gains`` outside schedule mode.
        """
        options = {} if options is None else options
        if not isinstance(options, dict):
            raise ValueError(f"options must be a dict, got {type(options).__name__}")
        unknown = set(options) - {"scenario_seed", "gains"}
        if unknown:
            raise ValueError(f"options: unknown key(s) {sorted(unknown)} (valid: scenario_seed, gains)")
        seed = check_reset_seed(options.get("scenario_seed"), "options['scenario_seed']")
        u0 = np.zeros(self.dim)
        if options.get("gains") is not None:
            if mode != "schedule":
                raise ValueError("options['gains'] sets the initial gains of mode='schedule' only")
            try:
                u0 = self.space.from_gains(options["gains"])
            except ValueError as exc:
                raise ValueError(f"options['gains']: {exc}") from None
        return (None if seed is None else int(seed)), u0


def gain_table(controllers=None) -> str:
    """The markdown table of each controller's gains and the ones its action frees by default
    (``params=None``), as in ``docs/env.md`` (checked by the tests against the registry).

    Parameters
    ----------
    controllers : sequence of str, optional
        Default: every registered controller (:func:`exo_gym.control.registry.controller_names`).
    """
    from exo_gym.control.registry import controller_names, get_controller, label

    lines = ["| `controller=` | Controller | Gains | Action coordinates by default |",
             "|---------------|------------|-------|-------------------------------|"]
    for name in controller_names() if controllers is None else controllers:
        free = ", ".join(GainSpace(name).labels)
        gains = ", ".join(get_controller(name).gain_names)
        lines.append(f"| `{name}` | {label(name)} | {gains} | {free} |")
    return "\n".join(lines)
