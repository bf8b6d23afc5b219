"""The measured gaits on the command line: compare, simulate, robustness, tune and benchmark take
them by name; a too-short time series or an unknown name is refused in one line, nothing written."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from exo_gym import simulate
from exo_gym.cli import main
from exo_gym.physics.gait import SCHWARTZ_SPEEDS


def test_compare_on_winter(tmp_path, capsys):
    out = tmp_path / "cmp"
    argv = ["compare", "--reference", "winter", "--duration", "1.5", "--no-figures", "--out", str(out)]
    assert main(argv) == 0
    md = (out / "comparison.md").read_text()
    assert "| winter measured (deg) |" in md and "## Table 6 on the winter reference" in md
    assert "Fourier paper" not in md                     # the paper's references were not run
    data = json.loads((out / "comparison.json").read_text())
    assert list(data) == ["winter"] and data["winter"]["smc"]["settings"]["reference"]["name"] == "winter"
    rows = list(csv.DictReader((out / "comparison.csv").read_text().splitlines()))
    assert len(rows) == 9 and {r["reference"] for r in rows} == {"winter"}
    assert all(r["paper_rmse_deg"] == "" for r in rows)
    # the tables hold the simulator's numbers on Winter's gait
    for ctrl in ("smc", "smc_irc"):
        m = simulate(ctrl, reference="winter", duration=1.5, record=False).metrics
        np.testing.assert_array_equal(data["winter"][ctrl]["rmse_deg"], m.rmse_deg)
        assert f"{m.rmse_deg[1]:.4f}" in md
    sim_fourier = simulate("smc", reference="fourier", duration=1.5, record=False).metrics
    assert not np.allclose(sim_fourier.rmse_deg, data["winter"]["smc"]["rmse_deg"])


def test_compare_on_every_schwartz_speed(tmp_path, capsys):
    out = tmp_path / "cmp"
    assert main(["compare", "--reference", "schwartz:*", "--duration", "0.5", "--gait-period", "1.1",
                 "--no-figures", "--out", str(out)]) == 0
    data = json.loads((out / "comparison.json").read_text())
    assert list(data) == [f"schwartz:{s}" for s in SCHWARTZ_SPEEDS]
    assert data["schwartz:free"]["smc"]["settings"]["reference"]["gait_period"] == 1.1


def test_compare_figure_names_have_no_colon(tmp_path, capsys):
    out = tmp_path / "cmp"
    assert main(["compare", "--reference", "schwartz:slow", "--duration", "0.3", "--out", str(out)]) == 0
    names = sorted(p.name for p in out.glob("*.png"))
    assert len(names) == 5 and all(n.startswith("schwartz-slow-") for n in names)


@pytest.mark.parametrize("argv, needle", [
    (["compare", "--reference", "opensim-subject01"],
     "--reference: reference opensim-subject01: covers 2.5 s"),
    (["compare", "--reference", "schwartz:brisk"],
     "--reference: reference must be 'fourier', 'sine', one of"),
    (["compare", "--reference", "walk:*"], "--reference: reference 'walk:*' matches none"),
    (["simulate", "--reference", "opensim-subject01", "--duration", "3"], "covers 2.5 s"),
    (["robustness", "--episodes", "2", "--reference", "opensim-subject01"], "covers 2.5 s"),
    (["tune", "--controller", "smc", "--budget", "20", "--reference", "winterr"],
     "winter, schwartz:very-slow"),
])
def test_refused_in_one_line_nothing_written(argv, needle, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main([*argv, "--out", str(tmp_path / "o")] if argv[0] != "simulate" else argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and "Traceback" not in err
    assert not (tmp_path / "o").exists() and not list(tmp_path.iterdir())


def test_time_series_fits_a_short_episode(capsys):
    assert main(["simulate", "--controller", "smc", "--reference", "opensim-subject01", "--duration", "2.5",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["settings"]["reference"]["name"] == "opensim-subject01" and not out["failed"]


@pytest.mark.parametrize("argv", [
    ["robustness", "--controller", "smc", "--episodes", "2", "--duration", "0.5", "--scenario", "realistic",
     "--no-figures", "--quiet"],
    ["tune", "--controller", "smc", "--budget", "20", "--duration", "0.3"],
    ["benchmark", "--controllers", "smc", "--budget", "20", "--duration", "0.3", "--no-figures"],
])
def test_commands_accept_measured_references(argv, tmp_path, capsys):
    out = tmp_path / "o"
    assert main([*argv, "--reference", "winter", "--out", str(out)]) == 0
    text = " ".join(p.read_text() for p in out.rglob("*.json"))
    assert '"name": "winter"' in text


def test_export_takes_the_measured_gait_a_gains_file_was_tuned_on(tmp_path, capsys):
    """A tuning result on ``--reference winter`` exports without ``--reference`` again: the file
    records the shipped gait's name, and the export's record names it."""
    tuned = tmp_path / "t"
    assert main(["tune", "--controller", "smc", "--budget", "10", "--duration", "0.5",
                 "--reference", "winter", "--out", str(tuned), "--quiet"]) == 0
    assert main(["export", "--target", "c", "--gains", str(tuned / "result.json"),
                 "--out", str(tmp_path / "c")]) == 0
    capsys.readouterr()
    record = json.loads((tmp_path / "c" / "export.json").read_text())
    assert record["reference"].get("name") == "winter"
