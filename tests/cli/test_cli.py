"""The core commands: simulate, compare, convergence, and the CLI's error contract."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from exo_gym import simulate
from exo_gym.cli import main


def test_simulate_json_matches_api(capsys):
    assert main(["simulate", "--controller", "smc", "--duration", "0.5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("rmse_deg", "chattering_index", "control_energy"):
        assert len(out[key]) == 3
    r = simulate("smc", duration=0.5, record=False)
    np.testing.assert_array_equal(out["rmse_deg"], r.metrics.rmse_deg)
    np.testing.assert_array_equal(out["chattering_index"], r.metrics.chattering_index)
    assert out["settings"]["controller"] == "smc" and out["settings"]["duration"] == 0.5


def test_simulate_gain_options_change_result(capsys):
    main(["simulate", "--controller", "smc_irc", "--duration", "0.5", "--json"])
    base = json.loads(capsys.readouterr().out)
    main(["simulate", "--controller", "smc_irc", "--duration", "0.5", "--wn", "120",
          "--lam", "50,60,40", "--json"])
    changed = json.loads(capsys.readouterr().out)
    assert changed["gains"]["wn"] == 120.0 and changed["gains"]["lam"] == [50.0, 60.0, 40.0]
    assert changed["chattering_index"] != base["chattering_index"]


def test_simulate_gains_file_round_trip(tmp_path, capsys):
    f = tmp_path / "g.json"
    f.write_text(json.dumps({"controller": "smc_irc", "gains": {"wn": 90.0, "zeta": 2.0}}))
    argv = ["simulate", "--controller", "smc_irc", "--duration", "0.5", "--gains", str(f), "--json"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    r = simulate("smc_irc", duration=0.5, gains={"wn": 90.0, "zeta": 2.0}, record=False)
    np.testing.assert_array_equal(out["chattering_index"], r.metrics.chattering_index)


@pytest.mark.parametrize("argv, needle", [
    (["simulate", "--controller", "pid"], "invalid choice"),
    (["simulate", "--K", "-1"], "gain K"),
    (["simulate", "--controller", "stsmc", "--wn", "10"], "--wn is not a gain of stsmc"),
    (["simulate", "--wn", "400", "--zeta", "3", "--irc-method", "euler"], "unstable"),
    (["simulate", "--duration", "0"], "must be finite and > 0"),
    (["simulate", "--gains", "/nonexistent/file.json"], "does not exist"),
    (["simulate", "--scenario", "windy"], "scenario"),
    (["nonsense"], "unknown command"),
])
def test_bad_options_one_line_exit_2(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert needle in err
    assert "Traceback" not in err


def test_console_script_error_has_no_traceback():
    p = subprocess.run([sys.executable, "-m", "exo_gym.cli", "simulate", "--lam", "abc"],
                       capture_output=True, text=True)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_compare_writes_tables_and_figures(tmp_path, capsys):
    out = tmp_path / "cmp"
    assert main(["compare", "--reference", "sine", "--duration", "1.5", "--out", str(out)]) == 0
    md = (out / "comparison.md").read_text()
    assert "Table 5" in md and "Findings" in md
    csv_rows = (out / "comparison.csv").read_text().strip().splitlines()
    assert len(csv_rows) == 1 + 3 * 3  # header + controllers x joints
    data = json.loads((out / "comparison.json").read_text())
    assert set(data["sine"]) == {"smc", "stsmc", "smc_irc"}
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert len(pngs) == 5 and all((out / p).stat().st_size > 10_000 for p in pngs)
    # the table reports the simulator's numbers, not typed ones
    r = simulate("smc", reference="sine", duration=1.5, record=False)
    assert f"{r.metrics.rmse_deg[0]:.4f}" in md


def test_convergence_json(capsys):
    assert main(["convergence", "--controller", "stsmc", "--substeps", "2,4", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    rel = out["stsmc"]["max_rel_change_vs_finest"]
    assert rel["4"]["control_energy"] == 0.0  # the finest against itself
    # ST-SMC is not chaotic: halving the substeps moves EN measurably but by far less than 1e-6
    assert 0.0 < rel["2"]["control_energy"] < 1e-6
    assert 0.0 < rel["2"]["rmse_deg"] < 1e-4


@pytest.mark.parametrize("terminal, flags, tables", [(False, [], False), (False, ["--print"], True),
                                                     (True, [], True), (True, ["--quiet"], False)])
def test_compare_prints_its_tables_on_a_terminal(tmp_path, capsys, monkeypatch, terminal, flags, tables):
    """A person at a terminal sees the result; a pipe (and --quiet) gets the paths written alone."""
    monkeypatch.setattr(sys.stdout, "isatty", lambda: terminal)
    out = tmp_path / "cmp"
    assert main(["compare", "--reference", "sine", "--duration", "0.5", "--no-figures", "--out", str(out),
                 *flags]) == 0
    printed = capsys.readouterr().out
    assert printed.endswith("wrote:\n" + "".join(f"  {out / f}\n" for f in
                                                 ("comparison.md", "comparison.csv", "comparison.json")))
    md = (out / "comparison.md").read_text()
    assert ("## Table 5" in printed) == tables
    assert printed.startswith(md + "\n") == tables      # the tables printed are the ones written
