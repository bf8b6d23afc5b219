"""File I/O shared by every command: atomic writes (a temporary name in the same folder, then a
rename), strict JSON, JSON reading with one-line errors, and a pickle reader that runs no code."""

from __future__ import annotations

import json
import math
import os
import pickle
import tempfile
from pathlib import Path, PurePath

import numpy as np


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (a temporary file beside it, then a rename).  A
    symbolic link is followed: its target is replaced and the link kept, as an editor saves a
    linked file (renaming onto the link itself would put a file where the link was)."""
    path = Path(path)
    target = Path(os.path.realpath(path)) if path.is_symlink() else path
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())   # mkstemp makes 0600; give the usual mode
        os.replace(tmp, target)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def atomic_write_text(path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def jsonable(obj):
    """``obj`` with numpy arrays and scalars as lists and numbers, paths as strings, and every
    non-finite float as ``None``: what :func:`dumps_strict` writes.  (JSON has no ``Infinity``
    or ``NaN``; a result that holds one says why beside it, e.g. ``failed`` and ``fail_reason``.)"""
    if isinstance(obj, dict):
        return {str(k) if not isinstance(k, str) else k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, (bool, int, str)) or obj is None:
        return obj
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return jsonable(float(obj))
    if isinstance(obj, PurePath):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def dumps_strict(obj, indent: int | None = 2) -> str:
    """Strict JSON text of ``obj`` (see :func:`jsonable`)."""
    return json.dumps(jsonable(obj), indent=indent, allow_nan=False)


def atomic_write_json(path, obj, indent: int = 2) -> Path:
    """Write ``obj`` as strict JSON, atomically."""
    return atomic_write_text(path, dumps_strict(obj, indent) + "\n")


def atomic_savefig(fig, path, **kwargs) -> Path:
    """Save a matplotlib figure as PNG atomically."""
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", **kwargs)
    return atomic_write_bytes(path, buf.getvalue())


def first_line(exc: BaseException) -> str:
    """The first line of an exception's message (its class name if it has none): what a one-line
    error shows of an error raised deeper down."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _no_constant(name: str):
    raise ValueError(f"{name} is not a JSON number")


def loads_strict(text: str):
    """``json.loads`` that refuses ``NaN``, ``Infinity`` and ``-Infinity`` (not JSON)."""
    return json.loads(text, parse_constant=_no_constant)


def read_json(path, what: str):
    """The parsed (strict) JSON of ``path``; a missing, unreadable or binary file or bad JSON is a
    ``ValueError`` naming ``what``."""
    path = Path(path)
    try:
        return loads_strict(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{what} {path} does not exist") from None
    except IsADirectoryError:
        raise ValueError(f"{what} {path} is a folder, not a file") from None
    except UnicodeDecodeError:
        raise ValueError(f"{what} {path} is not a UTF-8 text file") from None
    except OSError as exc:
        raise ValueError(f"{what} {path} cannot be read ({exc.strerror or type(exc).__name__})") from None
    except ValueError as exc:              # JSONDecodeError is a ValueError
        raise ValueError(f"{what} {path} is not valid JSON: {exc}") from None


def loads_yaml(text: str, src: str, what: str = "a config file"):
    """``text`` parsed as YAML with ``yaml.SafeLoader`` (no tags that build objects), refusing
    aliases (``*name``, ``<<: *name``): a few lines of them expand to more values than memory holds
    (the "billion laughs"), and no exo-gym config needs one.  A ``ValueError`` naming ``src`` and
    the line for an alias; YAML syntax errors are left to the caller (``yaml.YAMLError``)."""
    import yaml

    class NoAliasLoader(yaml.SafeLoader):
        def compose_node(self, parent, index):
            if self.check_event(yaml.events.AliasEvent):
                event = self.peek_event()
                raise ValueError(f"{src}: line {event.start_mark.line + 1}: YAML aliases (*{event.anchor}) "
                                 f"are not allowed in {what}; write the values out")
            return super().compose_node(parent, index)

    return yaml.load(text, Loader=NoAliasLoader)


class _Inert:
    """What a class named in a pickle becomes: its arguments and state, no behaviour."""

    def __init__(self, *args, **kwargs) -> None:
        self._args = args

    def __setstate__(self, state) -> None:
        if isinstance(state, tuple) and len(state) == 2 and isinstance(state[0], dict):
            state = state[0]                       # (dict state, slot state)
        if isinstance(state, dict):
            self.__dict__.update(state)
        else:
            self._state = state


class _ArraysOnly(pickle.Unpickler):
    _NUMPY = {("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
              ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
              ("numpy", "ndarray"), ("numpy", "dtype")}

    def find_class(self, module, name):
        if (module, name) in self._NUMPY:
            return super().find_class(module, name)
        return type(name, (_Inert,), {"__module__": f"inert.{module}"})


def load_arrays_pickle(path):
    """Read a pickle without running code from it: only numpy arrays, dtypes and scalars are
    rebuilt; every other class it names becomes an inert record of its arguments and state.

    For files users open that older runs wrote as pickles (SB3's ``vecnormalize.pkl``).
    """
    with open(path, "rb") as fh:
        return _ArraysOnly(fh).load()
