"""Golden-output regression test: every case of ``tests/golden/make_golden.py``, recomputed with
the code under test, must equal its stored golden file exactly (same types, same float bits,
same key order).  The goldens were computed by the code before the package-layout refactor;
regenerate them only from a reference version of the code (see make_golden.py's docstring).
"""

from __future__ import annotations

import importlib.util
import json
import math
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


def _environment_note() -> str:
    """Versions the goldens were made with, where they differ from now (floats depend on them)."""
    try:
        then = json.loads((GOLDEN_DIR / mg.META_FILE).read_text(encoding="utf-8"))
        now = mg._meta()
    except Exception as exc:   # informational only
        return f"(environment not compared: {exc})"
    diff = [f"{k}: {then.get(k)!r} -> {now.get(k)!r}" for k in now
            if k not in ("cases", "note", "numba_threads") and then.get(k) != now.get(k)]
    return "environment changed since the goldens: " + "; ".join(diff) if diff else \
        "environment (versions, CPU) same as when the goldens were made"


@pytest.mark.parametrize("case", list(mg.CASES))
def test_golden(case):
    path = GOLDEN_DIR / f"{case}.json"
    assert path.exists(), f"no golden file {path.name}: run tests/golden/make_golden.py on the reference code"
    expected = mg.load_golden(case, GOLDEN_DIR)
    actual = mg.compute(case)
    diff = mg.first_difference(expected, actual)
    assert diff is None, f"{case}: output differs from the golden at {diff}\n{_environment_note()}"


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
