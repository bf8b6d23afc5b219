"""Checks of configuration values, driven by the type hints of a dataclass schema.

A schema is a dataclass whose fields are the keys of a configuration section; a field's type
hint says what its value may be, and :func:`check_fields` checks every given value by its
field's hint (no per-field code).  What a hint can say:

* ``bool``, ``int``, ``float``: a flag, an integer, a finite number; ``Annotated[..., Range(...)]``
  bounds the number;
* ``Literal["a", "b"]``: one of these values;
* ``X | None``: also ``None``; ``X | LinearSchedule``: also rl-zoo3's ``"lin_<number>"``;
* ``dict``: a mapping;
* another schema: a mapping (or rl-zoo3's ``"dict(key=value, ...)"``) of that schema's keys;
* ``Annotated[..., Check(function)]``: ``function(value, where)`` checks it (a structured value
  with a parser of its own, such as a list of layer widths);
* ``Annotated[..., Named(" (minutes)")]``: how a refusal names the field, after its key.

Every refusal is a one-line ``ValueError`` that names the key (as the ``name`` function given
to :func:`check_fields` spells it: ``--set KEY`` or ``FILE: KEY``).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Annotated, Literal

from exo_gym.sim import limits

__all__ = ["Range", "Check", "Named", "LinearSchedule", "check_fields", "check_value", "schema_defaults",
           "number", "rate", "flag", "count", "literal_call"]


@dataclass(frozen=True)
class Range:
    """Bounds of a number field (metadata of ``Annotated``): ``[low, high]``, or ``(low, high]``
    if ``low_open``."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False


@dataclass(frozen=True)
class Check:
    """A field's own parser (metadata of ``Annotated``): ``function(value, where)`` raises a
    one-line ValueError for a value it does not accept."""

    function: Callable[[object, str], object]


@dataclass(frozen=True)
class Named:
    """What a refusal adds to the field's name (metadata of ``Annotated``), e.g. ``" (minutes)"``."""

    suffix: str


class LinearSchedule(str):
    """rl-zoo3's ``"lin_<number>"`` (a linear decay from ``<number>`` to 0), in a union of a hint."""


# --- single values -----------------------------------------------------------------

def number(v, where: str, low: float | None = None, high: float | None = None,
           low_open: bool = False) -> float:
    """A finite number in ``[low, high]`` (``(low, high]`` if ``low_open``) as ``float``."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{where}: not a number: {v!r}")
    if not math.isfinite(v):
        raise ValueError(f"{where} must be finite, got {v!r}")
    if low is not None and (v < low or (low_open and v == low)):
        raise ValueError(f"{where} must be {'>' if low_open else '>='} {low:g}, got {v!r}")
    if high is not None and v > high:
        raise ValueError(f"{where} must be <= {high:g}, got {v!r}")
    return float(v)


def rate(v, where: str, high: float) -> None:
    """A number in ``(0, high]`` or rl-zoo3's linear schedule ``lin_<number>``."""
    if isinstance(v, str) and v.startswith("lin_"):
        try:
            v0 = float(v[4:])
        except ValueError:
            raise ValueError(f"{where}: not a number or lin_<number>: {v!r}") from None
        number(v0, where, 0.0, high, low_open=True)
        return
    number(v, where, 0.0, high, low_open=True)


def flag(v, where: str) -> None:
    """``True`` or ``False`` (not 0 or 1)."""
    if not isinstance(v, bool):
        raise ValueError(f"{where} must be true or false, got {v!r}")


def count(v, where: str, low: int = 1, high: int | None = None) -> int:
    """An integer in ``[low, high]`` (:func:`exo_gym.sim.limits.check_count`; no strings)."""
    if isinstance(v, str):
        raise ValueError(f"{where} must be an integer, got {v!r}")
    return limits.check_count(v, where, low, high)


def _choice(v, where: str, choices: tuple) -> None:
    if v not in choices:
        names = [str(c) for c in choices]
        listed = names[0] if len(names) == 1 else ", ".join(names[:-1]) + " or " + names[-1]
        raise ValueError(f"{where} must be {listed}, got {v!r}")


def literal_call(text: str, what: str) -> dict:
    """``"dict(a=1, b=nn.ReLU)"`` -> ``{"a": 1, "b": "nn.ReLU"}`` without eval (rl-zoo3 writes these)."""
    import ast

    try:
        node = ast.parse(text.strip(), mode="eval").body
    except SyntaxError:
        raise ValueError(f"{what}: cannot parse {text!r}") from None
    if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict"
            and not node.args and all(kw.arg for kw in node.keywords)):
        raise ValueError(f"{what}: expected dict(key=value, ...), got {text!r}")
    out = {}
    for kw in node.keywords:
        if isinstance(kw.value, ast.Attribute):
            out[kw.arg] = ast.unparse(kw.value)
        else:
            try:
                out[kw.arg] = ast.literal_eval(kw.value)
            except ValueError:
                raise ValueError(f"{what}: {kw.arg} must be a literal, got {ast.unparse(kw.value)}") from None
    return out


# --- schemas -------------------------------------------------------------------------

def _hints(schema: type) -> dict:
    """``{field: type hint}`` of a dataclass schema (its class variables left out)."""
    hints = typing.get_type_hints(schema, include_extras=True)
    return {f.name: hints[f.name] for f in dataclasses.fields(schema)}


def schema_defaults(schema: type) -> dict:
    """``{field: default}`` of a dataclass schema, in the order of its fields."""
    out = {}
    for f in dataclasses.fields(schema):
        out[f.name] = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
    return out


def check_fields(schema: type, values: Mapping, name: Callable[[str], str], prefix: str = "") -> None:
    """Check every value of ``values`` by the type hint of its field in ``schema``.

    Parameters
    ----------
    schema : dataclass type
        The section's schema.  A key that is no field is refused with the schema's ``UNKNOWN``
        message (a format string of ``where``, ``key`` and ``valid``, the fields in order) if it
        has one, else left to the caller.
    values : mapping
        The section as given.
    name : callable
        ``name(dotted key) -> how a refusal names it``.
    prefix : str
        The section's dotted key and a dot, for a nested schema (``"policy_kwargs."``).
    """
    hints = _hints(schema)
    unknown = getattr(schema, "UNKNOWN", None)
    for key, v in values.items():
        if key in hints:
            check_value(v, hints[key], prefix + str(key), name)
        elif unknown is not None:
            raise ValueError(unknown.format(where=name(prefix + str(key)), key=key,
                                            valid=", ".join(f.name for f in dataclasses.fields(schema))))


def _unpack(hint) -> tuple[tuple, tuple]:
    """(the members of the hint's union, or the hint alone; the ``Annotated`` metadata)."""
    meta = ()
    if typing.get_origin(hint) is Annotated:
        hint, *extra = typing.get_args(hint)
        meta = tuple(extra)
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return typing.get_args(hint), meta
    return (hint,), meta


def check_value(v, hint, key: str, name: Callable[[str], str]) -> None:
    """Check one value ``v`` of dotted key ``key`` by its type hint (see the module docstring)."""
    members, meta = _unpack(hint)
    where = name(key) + "".join(m.suffix for m in meta if isinstance(m, Named))
    if v is None and type(None) in members:
        return
    own = [m for m in meta if isinstance(m, Check)]
    if own:
        own[0].function(v, where)
        return
    rng = next((m for m in meta if isinstance(m, Range)), Range())
    if LinearSchedule in members:
        rate(v, where, rng.high)
        return
    kind = next(m for m in members if m is not type(None))
    if kind is bool:
        flag(v, where)
    elif kind is int:
        count(v, where, int(rng.low) if rng.low is not None else 0,
              int(rng.high) if rng.high is not None else None)
    elif kind is float:
        number(v, where, rng.low, rng.high, rng.low_open)
    elif typing.get_origin(kind) is Literal:
        _choice(v, where, typing.get_args(kind))
    elif dataclasses.is_dataclass(kind):
        _check_section(v, kind, key, where, name)
    elif kind is dict and not isinstance(v, dict):
        raise ValueError(f"{where} must be a mapping")


def _check_section(v, schema: type, key: str, where: str, name: Callable[[str], str]) -> None:
    """A nested schema's value: a mapping, or rl-zoo3's ``"dict(...)"`` literal, of its keys."""
    if isinstance(v, str):
        try:
            v = literal_call(v, key)
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
    if not isinstance(v, dict):
        raise ValueError(f"{where} must be a mapping, got {v!r}")
    check_fields(schema, v, name, key + ".")
