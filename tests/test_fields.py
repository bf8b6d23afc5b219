"""The field table of the kernel's flat vectors: layout, generated constants, readers and the docs table."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from exo_gym import fields as fl

TABLES = {"cfg": (fl.CFG_FIELDS, fl.NCFG), "state": (fl.STATE_FIELDS, fl.NSTATE)}


def _constant(vector: str, name: str) -> str:
    if vector == "cfg":
        return f"C_{name.upper()}"
    names = [f.name for f in fl.STATE_FIELDS]
    first_acc = names.index("e2")       # the accumulators, from e2 on, are A_*
    return f"{'A' if names.index(name) >= first_acc else 'S'}_{name.upper()}"


@pytest.mark.parametrize("vector", list(TABLES))
def test_constants_tile_the_vector_without_gaps_or_overlaps(vector):
    table, size = TABLES[vector]
    cover = np.zeros(size, dtype=int)
    for f in table:
        at = getattr(fl, _constant(vector, f.name))
        assert 0 <= at and at + f.width <= size, f.name
        cover[at:at + f.width] += 1
    assert np.all(cover == 1)            # every slot belongs to exactly one field
    assert size == sum(f.width for f in table)
    # in the declared order, each field starts where the previous one ends
    starts = [getattr(fl, _constant(vector, f.name)) for f in table]
    ends = [s + f.width for s, f in zip(starts, table, strict=True)]
    assert starts[0] == 0 and starts[1:] == ends[:-1]


def test_constant_names_and_widths():
    assert len(fl.CONSTANTS) == len(fl.CFG_FIELDS) + len(fl.STATE_FIELDS)
    assert all(k in fl.__all__ for k in fl.CONSTANTS)
    assert all(f.width >= 1 for table, _ in TABLES.values() for f in table)
    widths = {f.name: f.width for f in fl.STATE_FIELDS}
    assert widths["x"] == 15 and widths["ctrl"] == fl.NCTRL_STATE
    assert fl.S_CTRL == fl.S_X + 15
    for gone in ("C_CTRL", "C_NSTEPS", "C_IRC_METHOD", "S_XF", "S_V"):
        assert not hasattr(fl, gone), gone
    with pytest.raises(ValueError, match="declared twice"):
        fl._offsets((fl.Field("a", 1, ""), fl.Field("a", 2, "")))


def _template_imports() -> list[str]:
    tree = ast.parse((Path(fl.__file__).parent / "sim" / "kernel.py").read_text())
    return [a.name for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.module == "exo_gym.fields" for a in node.names]


def test_every_field_the_kernel_template_imports_exists():
    names = _template_imports()
    assert len(names) > 40 and {"C_METHOD", "S_CTRL", "A_E2", "NCTRL_STATE", "NPRE"} <= set(names)
    missing = [n for n in names if not hasattr(fl, n)]
    assert not missing


def test_describe_lists_every_field():
    rows = [line.strip("|").split("|") for line in fl.describe().splitlines()[2:]]
    listed = [(r[0].strip(), int(r[1]), r[2].strip(), int(r[3])) for r in rows]
    expected = [(vec, getattr(fl, _constant(vec, f.name)), f.name, f.width)
                for vec, (table, _) in TABLES.items() for f in table]
    assert listed == expected


def test_readers_by_name():
    st = np.arange(2 * fl.NSTATE, dtype=float).reshape(2, fl.NSTATE)
    assert fl.state_slice("x") == slice(fl.S_X, fl.S_X + 15)
    assert fl.cfg_slice("sos") == slice(fl.C_SOS, fl.C_SOS + 12)
    np.testing.assert_array_equal(fl.state_get(st, "ctrl"), st[:, fl.S_CTRL:fl.S_CTRL + fl.NCTRL_STATE])
    np.testing.assert_array_equal(fl.state_get(st, "k"), st[:, fl.S_K])       # width 1: one value per row
    assert fl.state_get(st[0], "fail") == fl.S_FAIL
    fl.state_get(st, "e")[1, 0] = -1.0                                        # a view: writes go through
    assert st[1, fl.S_E] == -1.0
    assert fl.offset("cfg", "ts") == fl.C_TS
    with pytest.raises(KeyError, match="no field 'xf' in state"):
        fl.offset("state", "xf")
