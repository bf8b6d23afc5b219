"""Documented limits on the size of a simulation, checked before any work starts.

A command that would run for days or allocate more memory than the machine has is
refused up front with one line naming the setting, instead of running until it is
killed.  Every limit can be lifted: ``--no-limits`` on any ``exo-gym`` command,
``EXO_GYM_NO_LIMITS=1`` in the environment, or :func:`unlimited` in Python.  The
values are on the docs page "Safety and limits".

Some bounds are not limits but validity: integers that the kernel stores in float64
must stay below 2**53, and seeds must be non-negative integers below 2**63.  Those
are refused even with the limits lifted.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Iterator

import numpy as np

__all__ = ["LIMITS", "LimitError", "limits_enabled", "unlimited", "set_enabled", "check",
           "check_steps", "check_work", "check_memory", "check_count", "check_seed", "MAX_EXACT_INT",
           "KERNEL_CHUNK_RK4", "check_zip_members", "check_file_size"]

# --8<-- [start:limits]
LIMITS = {
    "steps": 10_000_000,        # control steps in one episode (5.5 h simulated at 2 ms)
    "substeps": 1_000,          # RK4 steps per control period
    "work": 20_000_000_000,     # RK4 steps of one command: episodes x steps x substeps
    "memory_gib": 8.0,          # arrays one command allocates for its episodes
    "episodes": 10_000_000,     # episodes (seeds) of one command
    "sgd_samples": 1_000_000_000,   # PPO's sample passes of one train run: n_epochs x steps
    "spasm_events": 1_000_000,  # spasms of one episode: spasm_rate_hz x duration x 3 joints
    "spasm_samples": 1_000_000_000,  # torque samples they add: events x pulse width (steps)
    "trials": 10_000,           # trials of one sweep: num_samples x the sizes of its grids
    "model_mib": 512,           # a model.zip's members, uncompressed, before any is read
    "reference_mib": 64,        # a reference CSV file, before it is read
}
# --8<-- [end:limits]
"""The default limits.  ``work`` is counted in RK4 plant steps, the unit the kernel's speed is
measured in (``exo-gym bench``)."""

MAX_EXACT_INT = 2**53
"""Integers the kernel holds in float64 (step counts, substeps) must be below this."""

KERNEL_CHUNK_RK4 = 500_000
"""RK4 steps per kernel call of a long episode: the kernel runs in compiled code that does not
see Ctrl-C, so long runs are cut into calls of a fraction of a second each."""

_enabled = os.environ.get("EXO_GYM_NO_LIMITS", "") in ("", "0")


class LimitError(ValueError):
    """A setting exceeds a documented limit (a ``ValueError``: one line, exit status 2 on the CLI)."""


def limits_enabled() -> bool:
    return _enabled


def set_enabled(flag: bool) -> None:
    """Turn the limits on or off for this process (``--no-limits`` calls this)."""
    global _enabled
    _enabled = bool(flag)


@contextlib.contextmanager
def unlimited() -> Iterator[None]:
    """``with unlimited(): ...`` runs a block with the limits lifted."""
    global _enabled
    old, _enabled = _enabled, False
    try:
        yield
    finally:
        _enabled = old


def _refuse(what: str, value, limit_name: str, unit: str = "") -> None:
    raise LimitError(f"{what} is {value:.4g}{unit}, over the limit of {LIMITS[limit_name]:.4g}{unit} "
                     f"(limits.{limit_name}; pass --no-limits or set EXO_GYM_NO_LIMITS=1 to allow it)")


def check(value: float, limit_name: str, what: str) -> None:
    """Refuse ``value`` above ``LIMITS[limit_name]`` (while the limits are on)."""
    if _enabled and value > LIMITS[limit_name]:
        _refuse(what, value, limit_name)


def check_steps(n_steps: int, substeps: int) -> None:
    """One episode's size: ``duration / dt`` control steps of ``substeps`` RK4 steps each."""
    if n_steps >= MAX_EXACT_INT:
        raise ValueError(f"duration / dt = {n_steps:.4g} steps is beyond what the kernel can count "
                         "(2**53); raise dt or shorten the duration")
    if substeps >= MAX_EXACT_INT:
        raise ValueError(f"substeps must be below 2**53, got {substeps}")
    check(n_steps, "steps", "duration / dt (control steps of one episode)")
    check(substeps, "substeps", "substeps")


def check_work(episodes: int, n_steps: int, substeps: int, what: str = "the run") -> None:
    """A command's total RK4 steps, before it draws a seed or allocates an array."""
    check(episodes, "episodes", f"the number of episodes of {what}")
    work = float(episodes) * float(n_steps) * float(substeps)
    if _enabled and work > LIMITS["work"]:
        raise LimitError(f"{what} needs {work:.3g} RK4 steps (episodes x duration/dt x substeps), over the "
                         f"limit of {LIMITS['work']:.3g} (limits.work; pass --no-limits or set "
                         "EXO_GYM_NO_LIMITS=1 to allow it)")


def check_memory(nbytes: float, what: str) -> None:
    """Arrays about to be allocated, in bytes."""
    gib = nbytes / 2**30
    if _enabled and gib > LIMITS["memory_gib"]:
        raise LimitError(f"{what} needs {gib:.3g} GiB of arrays, over the limit of "
                         f"{LIMITS['memory_gib']:g} GiB "
                         "(limits.memory_gib; record less, shorten the run, or pass --no-limits)")


def check_count(value, name: str, low: int = 0, high: int | None = None) -> int:
    """An integer setting as ``int``, refused if it is not an integer in ``[low, high]``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if isinstance(value, float) and value.is_integer() and math.isfinite(value):
            value = int(value)
        else:
            raise ValueError(f"{name} must be an integer, got {value!r}")
    value = int(value)
    if value < low or (high is not None and value > high):
        hi = "" if high is None else f" and <= {high}"
        raise ValueError(f"{name} must be >= {low}{hi}, got {value}")
    return value


def check_seed(seed, name: str = "seed") -> int:
    """A seed: an integer in [0, 2**63)."""
    return check_count(seed, name, 0, 2**63 - 1)



def check_zip_members(z, path) -> None:
    """A zip's members (``zipfile.ZipFile`` ``z``), by the sizes its directory declares, within
    ``model_mib`` before any is read: a model's members are kilobytes to megabytes, and zipfile
    reads no more of a member than its declared size."""
    total = 0
    for info in z.infolist():
        total += info.file_size
        if _enabled and total > LIMITS["model_mib"] * 2**20:
            raise LimitError(f"model {path}: its members hold {total / 2**20:.4g} MiB uncompressed by "
                             f"{info.filename!r}, over the limit of {LIMITS['model_mib']:g} MiB "
                             "(limits.model_mib; pass --no-limits or set EXO_GYM_NO_LIMITS=1 to allow it)")


def check_file_size(path, limit_name: str, what: str) -> None:
    """A file of ``path`` within ``LIMITS[limit_name]`` MiB, before it is read (a file of many GB
    would be read whole into memory first)."""
    import os

    size = os.stat(path).st_size
    if _enabled and size > LIMITS[limit_name] * 2**20:
        raise LimitError(f"{what} {path} is {size / 2**20:.4g} MiB, over the limit of "
                         f"{LIMITS[limit_name]:g} MiB (limits.{limit_name}; pass --no-limits or set "
                         "EXO_GYM_NO_LIMITS=1 to allow it)")
