"""The measured gaits shipped with the package, by name.

``exo_gym/data/gait/`` holds one CSV per gait (made by ``scripts/gait_data.py`` of a source
checkout from the published files) and ``sources.json``, the source, licence, citation, units,
sign convention, stride time and speed of each (the docs page "Measured gait").
Every angle is in the model's convention: hip flexion, knee flexion and ankle plantarflexion
positive, degrees.

* ``winter``: Winter's adult ensemble mean, a phase table of 50 samples, one stride of 1.1396 s;
* ``schwartz:very-slow``, ``schwartz:slow``, ``schwartz:free``, ``schwartz:fast``,
  ``schwartz:very-fast``: Schwartz et al. (2008), children and adolescents at five speeds,
  mean per 2 % of the stride; the source gives no stride time, so these take ``gait_period``;
* ``opensim-subject01``: one adult's measured right leg, 60 Hz, 2.5 s, not periodic.

Phase tables become periodic cubic splines (:class:`~exo_gym.physics.reference.TabulatedReference`):
they pass through every published sample and have continuous q_d, dq_d, ddq_d, which the
equivalent term needs; a Fourier fit of few harmonics would round off the knee's swing peak and
the heel strike, one of many would ring between samples.  The time series is a not-a-knot cubic
spline through its samples (:class:`~exo_gym.physics.reference.TimeSeriesReference`).
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

from exo_gym.physics.reference import TabulatedReference, read_csv_reference

__all__ = ["DATA_DIR", "SCHWARTZ_SPEEDS", "reference_names", "named_reference", "sources",
           "expand_reference_set"]

#: where the shipped gait files are
DATA_DIR = Path(__file__).resolve().parent.parent / "data" / "gait"
#: Schwartz et al.'s speed classes, slowest first
SCHWARTZ_SPEEDS = ("very-slow", "slow", "free", "fast", "very-fast")


@functools.lru_cache(maxsize=1)
def sources() -> dict:
    """``sources.json``: per name, the file, source, licence, citation, units, convention, stride time."""
    return json.loads((DATA_DIR / "sources.json").read_text())


def reference_names() -> tuple[str, ...]:
    """The names of the shipped gaits, in ``sources.json``'s order."""
    return tuple(sources())


@functools.lru_cache(maxsize=64)
def _load(name: str, gait_period: float) -> TabulatedReference:
    entry = sources()[name]
    stride = entry.get("stride_time_s")
    return read_csv_reference(DATA_DIR / entry["file"], gait_period=stride or gait_period, label=name)


def named_reference(name: str, gait_period: float = 2.0) -> TabulatedReference:
    """The shipped gait ``name`` as a reference.

    Parameters
    ----------
    name : str
        One of :func:`reference_names`.
    gait_period : float
        Seconds per stride of a gait whose source gives none (Schwartz's); the others keep
        their own (Winter's 1.1396 s, the time series' own time).

    Raises
    ------
    ValueError
        For an unknown name, listing the known ones.
    """
    if name not in sources():
        raise ValueError(f"reference must be one of {', '.join(reference_names())}, got {name!r}")
    return _load(name, float(gait_period))


def expand_reference_set(spec) -> list:
    """The references a set names: a list of references, or a string whose ``*`` matches any
    shipped name (``"schwartz:*"``: the five speeds), or ``a,b,c``.  A single name is a set of one.

    Raises
    ------
    ValueError
        If a pattern matches no shipped gait, or the set is empty.
    """
    import fnmatch

    items = [s.strip() for s in spec.split(",")] if isinstance(spec, str) else list(spec)
    out = []
    for item in items:
        if isinstance(item, str) and "*" in item:
            hit = [n for n in reference_names() if fnmatch.fnmatchcase(n, item)]
            if not hit:
                raise ValueError(f"reference {item!r} matches none of {', '.join(reference_names())}")
            out += hit
        else:
            out.append(item)
    if not out or any(isinstance(x, str) and not x for x in out):
        raise ValueError(f"reference set must name at least one reference, got {spec!r}")
    return out
