"""Golden-output regression test: every case of ``tests/golden/make_golden.py``, recomputed with
the code under test, must equal its stored golden file exactly (same types, same float bits,
same key order).  Regenerate the goldens only for a deliberate change (see make_golden.py's
docstring).

The cases are computed once per session by make_golden.py itself, in a child process on the
session's warm caches (``--use-current-cache``): the bits depend neither on what compiled first
nor on the CPU (:mod:`exo_gym._jit`), so no cold cache is needed.  The slow tier checks both
claims: an empty numba cache compiling the other controller first, and numpy's CPU dispatch off.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

GOLDEN_DIR = Path(__file__).resolve().parent / "golden"


def _load_make_golden():
    name = "exo_gym_golden_make_golden"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, GOLDEN_DIR / "make_golden.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


mg = _load_make_golden()


def _golden_meta() -> dict:
    path = GOLDEN_DIR / mg.META_FILE
    return json.loads(path.read_text(encoding="utf-8")) if path.exists() else {}


def _child_env(**extra) -> dict:
    import exo_gym

    root = str(Path(exo_gym.__file__).resolve().parent.parent)   # the code this session imports
    env = dict(os.environ, EXO_GYM_QUIET_COMPILE="1", **extra)
    env.pop(mg.COLD_ENV, None)
    path = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    env["PYTHONPATH"] = os.pathsep.join([root, *path])
    return env


def _make_golden(args: list[str], env: dict) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(GOLDEN_DIR / "make_golden.py"), *args], env=env,
                          capture_output=True, text=True, timeout=1800)


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    """Every case computed now (make_golden.py --out TMP on the warm caches): (folder, process)."""
    out = tmp_path_factory.mktemp("golden-now")
    proc = _make_golden(["--out", str(out), "--keep-going", "--use-current-cache",
                         "--first-compile", _golden_meta().get("first_compile") or "smc_irc"], _child_env())
    return out, proc


def _tail(text: str, n: int = 30) -> str:
    return "\n".join(text.strip().splitlines()[-n:])


def _environment_note(out: Path) -> str:
    """Versions the goldens were made with, where they differ from now (floats depend on them)."""
    try:
        then = _golden_meta()
        now = json.loads((out / mg.META_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:   # informational only
        return f"(environment not compared: {exc})"
    skip = ("cases", "note", "numba_threads", "exo_gym_path", "numba_cache", "llvm_host_cpu")
    diff = [f"{k}: {then.get(k)!r} -> {now.get(k)!r}"
            for k in now if k not in skip and then.get(k) != now.get(k)]
    return ("environment changed since the goldens were made: " + "; ".join(diff) if diff else
            "environment (versions, compile target) as when the goldens were made")


def test_fresh_run_used_this_code(fresh):
    import exo_gym

    out, proc = fresh
    assert (out / mg.META_FILE).exists(), f"make_golden.py did not finish:\n{_tail(proc.stderr)}"
    meta = json.loads((out / mg.META_FILE).read_text(encoding="utf-8"))
    assert meta["exo_gym_path"] == str(Path(exo_gym.__file__).resolve().parent)
    assert meta["first_compile"] == _golden_meta().get("first_compile")


@pytest.mark.parametrize("case", list(mg.CASES))
def test_golden(case, fresh):
    out, proc = fresh
    golden = GOLDEN_DIR / f"{case}.json"
    assert golden.exists(), f"no golden file {golden.name}: run make_golden.py on the reference code"
    error = out / f"{case}{mg.ERROR_SUFFIX}"
    assert not error.exists(), f"{case} raised:\n{_tail(error.read_text(encoding='utf-8'))}"
    now = out / f"{case}.json"
    assert now.exists(), (f"{case} was not computed; make_golden.py exited {proc.returncode}:\n"
                          f"{_tail(proc.stderr)}")
    diff = mg.first_difference(mg.load_golden(case, GOLDEN_DIR), mg.load_golden(case, out))
    assert diff is None, f"{case}: output differs from the golden at {diff}\n{_environment_note(out)}"


def _check_all(proc: subprocess.CompletedProcess) -> None:
    assert proc.returncode == 0, f"make_golden.py --check exited {proc.returncode}:\n{_tail(proc.stderr)}"
    assert f"{len(mg.CASES)} case(s) checked" in proc.stderr, _tail(proc.stderr)
    assert "DIFFERS" not in proc.stderr and "ERROR" not in proc.stderr, _tail(proc.stderr)


@pytest.mark.slow
def test_goldens_do_not_depend_on_what_compiles_first(tmp_path):
    """With an empty numba cache and SMC compiled first (the goldens were made with SMC + IRC
    first), every case gives the golden bytes: every function the kernel reaches declares its
    flags, so none takes them from whichever caller compiled it first (numba#7168)."""
    first = _golden_meta().get("first_compile") or "smc_irc"
    other = next(c for c in mg.FIRST_COMPILE if c != first)
    env = _child_env(EXO_GYM_KERNEL_DIR=str(tmp_path / "kernels"))
    proc = _make_golden(["--check", "--first-compile", other], env)   # the script empties numba's cache
    assert "numba cache empty at start" in proc.stderr, _tail(proc.stderr)
    _check_all(proc)


@pytest.mark.slow
def test_goldens_do_not_depend_on_numpys_cpu_dispatch():
    """numpy with its SIMD dispatch off (the baseline kernels a CPU without AVX2 would run) gives the
    golden bytes: nothing that feeds a simulation uses numpy's CPU-dispatched transcendental
    functions (exo_gym._libm), and the kernels are built for a fixed instruction set."""
    env = _child_env(NPY_DISABLE_CPU_FEATURES="X86_V3 X86_V4 AVX512_ICL AVX512_SPR")
    _check_all(_make_golden(["--check", "--use-current-cache"], env))


def test_the_kernels_are_built_for_the_portable_instruction_set():
    """On an x86-64-v3 machine numba compiles for x86-64-v3 with none of the host's own features
    (what makes the goldens hold on Intel with AVX-512 and AMD Zen alike), unless asked otherwise."""
    import platform

    import numba
    from numba.core.registry import cpu_target

    import exo_gym  # noqa: F401  (sets the target before anything compiles)
    from exo_gym._jit import _V3_FEATURES, CPU_ENV, PORTABLE_CPU, _host_features
    from exo_gym._jit import cpu_target as target

    if platform.machine().lower() not in ("x86_64", "amd64") or not all(f in _host_features()
                                                                           for f in _V3_FEATURES):
        pytest.skip("not an x86-64-v3 machine: the host build is used")
    if os.environ.get(CPU_ENV, "portable") != "portable" or "NUMBA_CPU_NAME" in os.environ:
        pytest.skip(f"{CPU_ENV} or NUMBA_CPU_NAME asks for another target")
    assert target() == PORTABLE_CPU
    codegen = cpu_target.target_context.codegen()
    assert codegen._get_host_cpu_name() == PORTABLE_CPU and codegen._tm_features == ""
    assert numba.config.CPU_FEATURES == ""


def test_golden_files_are_the_cases():
    files = {p.stem for p in GOLDEN_DIR.glob("*.json") if p.name != mg.META_FILE}
    assert files == set(mg.CASES), (f"golden files without a case: {sorted(files - set(mg.CASES))}; "
                                    f"cases without a golden file: {sorted(set(mg.CASES) - files)}")


def test_comparison_is_bitwise():
    import numpy as np

    same = mg.canonical({"a": [1.0, float("nan"), -math.inf], "b": np.arange(3, dtype=np.float32)})
    assert mg.first_difference(same, mg.canonical({"a": [1.0, float("nan"), -math.inf],
                                                   "b": np.arange(3, dtype=np.float32)})) is None
    assert same["a"][1].startswith("nonfinite:nan:0x") and same["a"][2] == "nonfinite:-inf"
    assert mg.first_difference(mg.canonical(0.0), mg.canonical(-0.0)) is not None
    assert mg.first_difference(mg.canonical(1), mg.canonical(1.0)) is not None
    assert mg.first_difference(mg.canonical(0.1 + 0.2), mg.canonical(0.3)) is not None
    assert mg.first_difference(mg.canonical({"x": 1, "y": 2}), mg.canonical({"y": 2, "x": 1})) is not None
    assert mg.first_difference(mg.canonical(np.zeros(2)), mg.canonical(np.zeros(2, np.float32))) is not None
    d = mg.first_difference(mg.canonical({"k": [0, [1.0, 2.0]]}), mg.canonical({"k": [0, [1.0, 2.5]]}))
    assert d.startswith("$['k'][1][1]:"), d
