"""docs/benchmark.md against what produced it: its leaderboards are what the runs' JSON gives, the
runs are the documented default-size commands, and its coordinate counts are the gain spaces'."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from exo_gym.analysis.benchmark import leaderboard_markdown
from exo_gym.control import ctc, irc, smc, smc_irc, smc_lpf, stsmc
from exo_gym.control.gainspace import GainSpace
from tuning import benchmark as bm

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "benchmark.md"
RESULTS = sorted((ROOT / "docs" / "results" / "benchmark").glob("*.json"))
#: the built-in six, as exo_gym/control/builtin.py registers them (other tests add plug-ins)
BUILTIN = [m.SPEC.name for m in (smc, stsmc, smc_irc, smc_lpf, irc, ctc)]


def test_there_are_published_runs():
    assert {p.stem for p in RESULTS} >= {"nominal", "realistic"}


@pytest.mark.parametrize("path", RESULTS, ids=[p.stem for p in RESULTS])
def test_published_leaderboard_is_what_its_json_gives(path):
    res = json.loads(path.read_text())
    doc = DOC.read_text()
    body = [ln for ln in leaderboard_markdown(res).splitlines()[1:] if ln.strip()]
    missing = [ln for ln in body if ln not in doc]
    assert not missing, f"{path.name}: lines of its leaderboard not in docs/benchmark.md: {missing[:3]}"
    # the documented command at the default size, not a custom one
    s = res["settings"]
    assert res["command"] == f"exo-gym benchmark --scenario {path.stem} --seed 0"
    assert f"`{res['command'].replace(' --seed 0', '')}`" in doc
    sizes = bm.resolve_sizes(path.stem)
    assert {k: s[k] for k in sizes} == sizes
    assert s["controllers"] == BUILTIN


def test_coordinate_counts_are_the_gain_spaces():
    doc = DOC.read_text()
    counts = dict(re.findall(r"`(\w+)`\s+(\d+)[,.:]", doc.split("GainSpace(name, \"all\").dim")[1][:200]))
    assert counts == {c: str(GainSpace(c, "all").dim) for c in BUILTIN}
