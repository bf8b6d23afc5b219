"""Golden-output regression test: every case of ``tests/golden/make_golden.py``, recomputed with
the code under test, must equal its stored golden file exactly (same types, same float bits,
same key order).  The goldens were computed by the code before the package-layout refactor;
regenerate them only from a reference version of the code (see make_golden.py's docstring).

The cases are computed once per session by make_golden.py itself, in a child process whose
numba cache starts empty (the goldens were made the same way): the last bits of some results
depend on the history of numba's on-disk cache, so a run on a warm cache could differ from
the goldens without any change to the code.  This costs about a minute of compilation.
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


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    """Every case computed now (make_golden.py --out TMP, empty numba cache): (folder, process)."""
    import exo_gym

    out = tmp_path_factory.mktemp("golden-now")
    root = str(Path(exo_gym.__file__).resolve().parent.parent)   # the code this session imports
    env = dict(os.environ)
    env.pop(mg.COLD_ENV, None)
    path = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    env["PYTHONPATH"] = os.pathsep.join([root, *path])
    cmd = [sys.executable, str(GOLDEN_DIR / "make_golden.py"), "--out", str(out), "--keep-going",
           "--first-compile", _golden_meta().get("first_compile") or "smc_irc"]   # as the goldens were made
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=3600)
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
    skip = ("cases", "note", "numba_threads", "exo_gym_path")
    diff = [f"{k}: {then.get(k)!r} -> {now.get(k)!r}"
            for k in now if k not in skip and then.get(k) != now.get(k)]
    return ("environment changed since the goldens were made: " + "; ".join(diff) if diff else
            "environment (versions, CPU) as when the goldens were made")


def test_fresh_run_used_this_code(fresh):
    import exo_gym

    out, proc = fresh
    assert (out / mg.META_FILE).exists(), f"make_golden.py did not finish:\n{_tail(proc.stderr)}"
    meta = json.loads((out / mg.META_FILE).read_text(encoding="utf-8"))
    assert meta["exo_gym_path"] == str(Path(exo_gym.__file__).resolve().parent)
    assert meta["numba_cache"] == "empty at start"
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
