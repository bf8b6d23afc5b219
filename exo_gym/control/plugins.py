"""Controller plug-ins: the two ways a controller from outside the package is registered.

* A plug-in file, ``exo-gym --plugin FILE.py COMMAND ...`` or :func:`load_file`: the file's
  code runs once per process, imported under a module name derived from its resolved path
  (:func:`module_name`), so the same file is the same module in every process and on every
  Ray worker (the generated kernels import the law from it by that name).
* An installed distribution that declares the entry-point group :data:`GROUP`
  (``exo_gym.controllers``) in its ``pyproject.toml``: each entry point names a module that
  registers on import, a :class:`~exo_gym.control.registry.ControllerSpec`, or a callable that
  registers.  :func:`discover` loads them, once per process, when the registry is first asked
  about a controller (:mod:`exo_gym.control.registry`).

A Ray worker knows a plug-in file because the driver sends :func:`loaded_files` with every
task (:mod:`exo_gym.sim.ray_backend`; a sweep records them in its config,
``agents/sweep_trial.py``) and the worker runs :func:`load_files` before it looks a controller
up; installed entry points it discovers itself.  Nothing goes through the environment, so a
process this one starts for something else loads nothing it did not ask for.

Every failure is one ``ValueError`` line naming the file or the entry point and its distribution.
"""

from __future__ import annotations

import hashlib
import importlib.util
import sys
from pathlib import Path
from types import ModuleType

__all__ = ["GROUP", "load_file", "load_files", "module_name", "loaded_files", "discover"]

#: The entry-point group an installed plug-in declares.
GROUP = "exo_gym.controllers"

_FILES: dict[str, str] = {}          # resolved path -> module name, in load order
_DISCOVERED = False


def module_name(path: str | Path) -> str:
    """The module name a plug-in file is imported under: its stem and a hash of its resolved path.

    Stable across processes (Ray workers import the same name) and never the name the file has
    when run as a script (``__main__``): numba's on-disk cache records the module of each compiled
    function, so a cache entry written under one name cannot be loaded under another
    (:func:`_own_cache` keeps the two apart).
    """
    p = Path(path).resolve()
    safe = "".join(ch if ch.isalnum() else "_" for ch in p.stem)
    return f"exo_gym_plugin_{safe}_{hashlib.sha256(str(p).encode()).hexdigest()[:12]}"


def load_file(path: str | Path, option: str = "--plugin") -> ModuleType:
    """Run the plug-in file ``path`` (once per process; later calls return the same module).

    Raises ``ValueError`` (one line, starting with ``option`` and the path) for a missing file,
    a file that is not ``.py``, or any exception the file raises, including ``SystemExit``.
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{option} {path}: no such file")
    if p.suffix != ".py":
        raise ValueError(f"{option} {path}: expected a Python file (.py)")
    key = str(p.resolve())
    name = module_name(p)
    if key in _FILES and name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, key)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module      # numba's cache and the kernel generator find it by name
    try:
        spec.loader.exec_module(module)
    except SystemExit:
        sys.modules.pop(name, None)
        raise ValueError(f"{option} {path}: the file exited when imported") from None
    except Exception as exc:        # a plug-in's own error: one line naming it
        sys.modules.pop(name, None)
        raise ValueError(f"{option} {path}: {type(exc).__name__}: {_line(exc)}") from None
    _own_cache(module)
    _FILES[key] = name
    return module


def load_files(paths, option: str = "--plugin") -> None:
    """:func:`load_file` for each of ``paths`` (those loaded already are skipped)."""
    for p in paths:
        load_file(p, option)


def loaded_files() -> tuple[str, ...]:
    """The resolved paths of the plug-in files this process loaded, in load order."""
    return tuple(_FILES)


def discover() -> None:
    """Load the installed entry points of :data:`GROUP`, once.

    Called by the registry the first time it is asked about a controller; a broken entry point
    raises ``ValueError`` naming it and its distribution (and is tried again on the next call).
    """
    global _DISCOVERED
    if _DISCOVERED:
        return
    _DISCOVERED = True              # first: a plug-in that asks the registry while loading
    try:
        _load_entry_points()
    except BaseException:
        _DISCOVERED = False
        raise


def _load_entry_points() -> None:
    from importlib.metadata import entry_points

    from exo_gym.control.registry import ControllerSpec, register_controller

    for ep in sorted(entry_points(group=GROUP), key=lambda e: e.name):
        dist = getattr(getattr(ep, "dist", None), "name", None) or "an unknown distribution"
        where = f"entry point {ep.name} = {ep.value} ({GROUP}) of {dist}"
        try:
            obj = ep.load()
            if isinstance(obj, ControllerSpec):
                register_controller(obj)     # no conflict if its module registered it already
            elif not isinstance(obj, ModuleType):
                if not callable(obj):
                    raise ValueError(f"expected a module, a ControllerSpec or a callable, got "
                                     f"{type(obj).__name__}")
                obj()
        except SystemExit:
            raise ValueError(f"{where}: it exited when loaded") from None
        except Exception as exc:
            raise ValueError(f"{where}: {type(exc).__name__}: {_line(exc)}") from None


def _line(exc: BaseException) -> str:
    from exo_gym.io import first_line

    return first_line(exc)


def _own_cache(module: ModuleType) -> None:
    """Give the module's cached numba functions cache files of their own.

    numba names a function's cache file after its source file's stem and its qualified name, but
    the entry records the module the function was compiled in, so ``python FILE.py`` (module
    ``__main__``) would load an entry that ``--plugin FILE.py`` wrote (module
    :func:`module_name`) and fail to import that module, or the other way round mis-load
    ``__main__``'s globals.  Prefixing the file name with the module name keeps them apart.
    """
    try:
        from numba.core.caching import CompileResultCacheImpl, FunctionCache
        from numba.core.dispatcher import Dispatcher
    except ImportError:             # numba's cache internals moved: keep numba's own names
        return

    class _Impl(CompileResultCacheImpl):
        def __init__(self, py_func):
            super().__init__(py_func)
            self._filename_base = f"{module.__name__}.{self._filename_base}"

    class _Cache(FunctionCache):
        _impl_class = _Impl

    for obj in list(vars(module).values()):
        if (isinstance(obj, Dispatcher) and getattr(obj.py_func, "__module__", None) == module.__name__
                and isinstance(getattr(obj, "_cache", None), FunctionCache)):
            obj._cache = _Cache(obj.py_func)
