"""One compiled kernel per controller, generated from the template :mod:`exo_gym.sim.kernel`.

numba inlines a controller's law into the loop only if the loop names the law
as a global, and it caches compiled code only for functions defined at the top
level of a real source file.  So for each controller this module writes a copy
of ``kernel.py`` whose controller block imports that controller's ``law``,
``prepare`` and ``init``, imports it, and hands it out.  The copy's file name
carries a hash of every source the kernel inlines (the template, the field
table, the plant, the model, the reference, the shared control code and the
controller's own module): numba's cache is keyed by the file it compiles, so a
changed dependency gives a new file and a fresh compile instead of stale code.

Generated files live in ``$EXO_GYM_KERNEL_DIR`` (default
``~/.cache/exo-gym/kernels``); deleting the folder is always safe.  :func:`load_kernel` generates a
copy of another template with the same controller block the same way (the SIMD batch kernel of a
source checkout's ``benchmarks/simd/`` does: it is not part of the package).
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import os
import sys
import threading
from pathlib import Path
from types import ModuleType

from exo_gym.control.registry import ControllerSpec, get_controller

__all__ = ["kernel_for", "load_kernel", "kernel_dir"]

_TEMPLATE = Path(__file__).with_name("kernel.py")
_BEGIN = "# --- controller block: generated copies rebind these three names ---"
_END = "# --- end of controller block ---"
_LOCK = threading.Lock()
_KERNELS: dict[tuple, ModuleType] = {}


def kernel_dir() -> Path:
    return Path(os.environ.get("EXO_GYM_KERNEL_DIR", Path.home() / ".cache" / "exo-gym" / "kernels"))


def _dependency_sources() -> list[str]:
    import exo_gym._jit
    import exo_gym.control.common
    import exo_gym.fields
    import exo_gym.physics.model
    import exo_gym.physics.plant
    import exo_gym.physics.reference
    import exo_gym.physics.vecmath

    mods = (exo_gym._jit, exo_gym.control.common, exo_gym.physics.model, exo_gym.physics.plant,
            exo_gym.physics.reference, exo_gym.physics.vecmath, exo_gym.fields)
    return [Path(m.__file__).read_text() for m in mods]


def _function_ref(fn) -> tuple[str, str, str | None]:
    """(module name, attribute name, source of the module file or None) of a compiled function."""
    py = getattr(fn, "py_func", fn)
    module = sys.modules.get(py.__module__)
    name = py.__name__
    if module is None or getattr(module, name, None) is not fn:
        raise ValueError(f"controller function {py.__module__}.{name} must be a top-level, module-level "
                         f"numba function (decorate it with @njit at module level)")
    try:
        src = Path(inspect.getfile(module)).read_text()
    except (TypeError, OSError):
        src = None
    return py.__module__, name, src


def _source(spec: ControllerSpec, template: Path = _TEMPLATE, law=None,
            law_alias: str = "control_law") -> tuple[str, str]:
    """The generated copy of ``template`` for ``spec`` and its tag: the controller block imports
    ``law`` (default ``spec.law``) as ``law_alias``, and ``spec.prepare`` and ``spec.init``."""
    code = template.read_text()
    head, rest = code.split(_BEGIN, 1)
    _, tail = rest.split(_END, 1)
    law = spec.law if law is None else law
    refs = [_function_ref(f) for f in (law, spec.prepare, spec.init)]
    block = [_BEGIN]
    for (mod, name, _), alias in zip(refs, (law_alias, "control_prepare", "control_init"), strict=True):
        block.append(f"from {mod} import {name} as {alias}  # noqa: E402")
    if law is not spec.law:         # another form of the law: the controller's own module counts too
        refs.append(_function_ref(spec.law))
    head = head.replace('CONTROLLER = "smc"', f"CONTROLLER = {spec.name!r}")
    code = head + "\n".join(block) + "\n" + _END + tail
    digest = hashlib.sha256()
    for part in [code, *_dependency_sources()]:
        digest.update(part.encode())
    cacheable = True
    for _mod, _name, src in refs:
        if src is None:
            cacheable = False      # a law typed at a prompt: compile in memory every process
        else:
            digest.update(src.encode())
    tag = digest.hexdigest()[:16] if cacheable else f"nocache{os.getpid()}"
    if not cacheable:
        code = code.replace("cache=True", "cache=False")
    return code, tag


def load_kernel(spec: ControllerSpec, template: Path = _TEMPLATE, law=None, law_alias: str = "control_law",
                kind: str = "kernel", entries: tuple | None = None, what: str = "") -> ModuleType:
    """Write, import and return the copy of ``template`` for ``spec`` (uncached: see
    :func:`kernel_for`).  The per-episode kernel by default; a copy of another template with the
    same controller block (``law`` imported as ``law_alias``, e.g. a benchmark's variant kernel)
    goes to the same folder under the file-name prefix ``exo_gym_<kind>_``, and ``entries`` are
    its entry points (``what`` is added to the compile message)."""
    entries = _ENTRIES if entries is None else tuple(entries)
    code, tag = _source(spec, Path(template), law, law_alias)
    safe = "".join(ch if ch.isalnum() else "_" for ch in spec.name)
    modname = f"exo_gym_{kind}_{safe}_{tag}"
    if modname in sys.modules:
        return sys.modules[modname]
    folder = kernel_dir()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{modname}.py"
    if not path.exists() or path.read_text() != code:
        tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
        tmp.write_text(code)
        os.replace(tmp, path)        # atomic: parallel workers may write the same file
    module_spec = importlib.util.spec_from_file_location(modname, path)
    module = importlib.util.module_from_spec(module_spec)
    sys.modules[modname] = module
    module_spec.loader.exec_module(module)
    if _cold(module, entries):
        _announce_compile(spec.name + what, module, entries)
    return module


_ENTRIES = ("run_segment", "run_rows", "run_rows_parallel")


def _cold(module: ModuleType, entries=_ENTRIES) -> bool:
    """No entry point of ``module`` is in numba's on-disk cache yet: the first call compiles."""
    try:
        return not any(os.path.exists(getattr(module, f)._cache._cache_file._index_path) for f in entries)
    except AttributeError:           # numba's cache internals moved: say nothing rather than fail
        return False


#: What a first compile of one controller takes on a quiet 2-core machine (``exo-gym bench``'s
#: ``compile_s``), said before a compile whose time this machine has not measured yet.
_TYPICAL_COMPILE = "5-10 s"
_TIMES_FILE = "compile-seconds.json"


def _measured_compile_s() -> float | None:
    """The longest compile this kernel folder has recorded, or None."""
    import json

    try:
        times = json.loads((kernel_dir() / _TIMES_FILE).read_text())
        return max(float(v) for v in times.values()) if times else None
    except (OSError, ValueError, TypeError, AttributeError):     # no record yet, or a damaged one
        return None


def _record_compile_s(name: str, seconds: float) -> None:
    import json

    path = kernel_dir() / _TIMES_FILE
    try:
        times = json.loads(path.read_text()) if path.exists() else {}
        if not isinstance(times, dict):
            times = {}
    except (OSError, ValueError):
        times = {}
    times[name] = round(seconds, 2)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        tmp.write_text(json.dumps(times, indent=1, sort_keys=True))
        os.replace(tmp, path)
    except OSError:                  # a read-only kernel folder: the estimate is only advice
        pass


def _announce_compile(name: str, module: ModuleType, entries=_ENTRIES) -> None:
    """Say on stderr that the first call compiles and how long that is expected to take, and on
    a terminal count the seconds until an entry point has compiled.  ``EXO_GYM_QUIET_COMPILE=1``
    hushes it."""
    if os.environ.get("EXO_GYM_QUIET_COMPILE"):
        return
    import time

    seen = _measured_compile_s()
    expect = f"about {seen:.0f} s here last time" if seen is not None else f"usually {_TYPICAL_COMPILE}"
    msg = f"exo-gym: compiling the simulator for {name} (first run only, {expect}; cached in {kernel_dir()})"
    tty = sys.stderr.isatty()
    print(msg, file=sys.stderr, flush=True)
    t0 = time.perf_counter()

    def watch() -> None:
        while time.perf_counter() - t0 < 900:
            if any(getattr(module, f).signatures for f in entries):
                took = time.perf_counter() - t0
                _record_compile_s(name, took)
                if tty:
                    print(f"\rexo-gym: compiled {name} in {took:.0f} s" + " " * 8, file=sys.stderr,
                          flush=True)
                return
            if tty:
                print(f"\r  compiling... {time.perf_counter() - t0:.0f} s", end="", file=sys.stderr,
                      flush=True)
            time.sleep(0.25)

    threading.Thread(target=watch, name=f"exo-gym-compile-{name}", daemon=True).start()


def kernel_for(controller: str | ControllerSpec) -> ModuleType:
    """The compiled kernel module (``run_segment``, ``run_batch``, ``run_batch_rows``) of a controller."""
    spec = controller if isinstance(controller, ControllerSpec) else get_controller(controller)
    key = (spec.name, id(spec))
    with _LOCK:
        mod = _KERNELS.get(key)
        if mod is None:
            mod = _KERNELS[key] = load_kernel(spec)
    return mod
