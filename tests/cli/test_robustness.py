"""``exo-gym robustness``: CLI runs, JSON output, byte-for-byte reproducibility, bad options."""

from __future__ import annotations

import json

import numpy as np
import pytest

from exo_gym.analysis.robustness import STAT_METRICS, episode_seeds
from exo_gym.cli import main
from exo_gym.sim.scenario import PRESETS

FAST = ["--duration", "1", "--no-progress", "--no-figures"]


def _run_json(capsys, args):
    assert main(["robustness", *args, "--json"]) == 0
    out = capsys.readouterr().out
    return out, json.loads(out)


def test_json_output_has_the_documented_keys(capsys, tmp_path):
    out, d = _run_json(capsys, ["--controller", "all", "--scenario", "realistic", "--episodes", "4",
                                "--seed", "3", "--out", str(tmp_path / "r"), *FAST])
    assert out.count("\n") == out.rstrip("\n").count("\n") + 1  # one object, then one newline
    for k in ("scenario", "episodes", "seed", "seed_rule", "cvar_alpha", "settings", "episode_seeds",
              "controllers"):
        assert k in d
    assert d["episodes"] == 4 and d["seed"] == 3 and d["settings"]["duration"] == 1.0
    assert d["episode_seeds"] == episode_seeds(3, 4)
    assert set(d["controllers"]) == {"smc", "stsmc", "smc_irc"}
    for c in d["controllers"].values():
        assert c["episodes"] == 4 and c["completed"] + c["failed"] == 4
        assert 0 <= c["failure_rate"] <= 1 and sum(c["fail_reasons"].values()) == c["failed"]
        for key in STAT_METRICS:
            assert len(c["nominal"][key]) == 3
            s = c["stats"][key]
            assert set(s) == {"mean", "std", "worst", "cvar90"}
            assert all(len(v) == 3 for v in s.values())
            assert np.all(np.array(s["worst"]) >= np.array(s["cvar90"]))
            assert np.all(np.array(s["cvar90"]) >= np.array(s["mean"]))
        assert len(c["mean_over_nominal"]["rmse_deg"]) == 3
    written = json.loads((tmp_path / "r" / "results.json").read_text())
    assert written == d
    for f in ("report.md", "summary.csv", "episodes.csv", "timing.json"):
        assert (tmp_path / "r" / f).is_file()
    md = (tmp_path / "r" / "report.md").read_text()
    assert "RMSE nominal" in md and "CI nominal" in md and "| smc_irc | ankle |" in md


def test_same_seed_gives_byte_identical_outputs(capsys, tmp_path):
    args = ["--controller", "smc", "--scenario", "stress", "--episodes", "3", "--duration", "1",
            "--no-progress"]
    out1, _ = _run_json(capsys, [*args, "--seed", "7", "--out", str(tmp_path / "a")])
    out2, _ = _run_json(capsys, [*args, "--seed", "7", "--out", str(tmp_path / "b")])
    assert out1 == out2
    for f in ("results.json", "report.md", "summary.csv", "episodes.csv", "box_rmse_deg.png"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes()
    out3, _ = _run_json(capsys, [*args, "--seed", "8", "--out", str(tmp_path / "c")])
    assert out3 != out1


def test_failures_are_counted_with_reasons(capsys, tmp_path):
    path = tmp_path / "heavy.json"
    PRESETS["nominal"].replace(name="heavy", payload_max=100.0).to_json(path)
    _, d = _run_json(capsys, ["--controller", "smc", "--scenario", str(path), "--episodes", "3",
                              "--out", str(tmp_path / "h"), *FAST])
    c = d["controllers"]["smc"]
    assert c["failed"] == 3 and c["failure_rate"] == 1.0
    assert c["fail_reasons"] == {"tracking error bound exceeded": 3}
    assert all(v is None for v in c["stats"].values())
    assert d["scenario"]["name"] == "heavy"


def test_markdown_goes_to_stdout_without_json(capsys, tmp_path):
    assert main(["robustness", "--controller", "smc_irc", "--scenario", "nominal", "--episodes", "2",
                 "--out", str(tmp_path / "m"), *FAST]) == 0
    cap = capsys.readouterr()
    assert cap.out == (tmp_path / "m" / "report.md").read_text()
    assert "wrote" in cap.err


def test_default_output_folder(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["robustness", "--controller", "smc", "--scenario", "realistic", "--episodes", "1",
                 "--seed", "4", *FAST]) == 0
    assert (tmp_path / "runs" / "robustness-realistic-4" / "results.json").is_file()


@pytest.mark.parametrize("args", [
    ["--controller", "pid"],
    ["--scenario", "windy"],
    ["--scenario", "missing.json"],
    ["--episodes", "0"],
    ["--episodes", "-3"],
    ["--seed", "-1"],
    ["--controller", "all", "--lam", "50"],
    ["--controller", "smc", "--wn", "50"],
])
def test_bad_options_exit_2_with_one_line(args, capsys, tmp_path):
    assert main(["robustness", *args, "--out", str(tmp_path / "x"), *FAST]) == 2
    cap = capsys.readouterr()
    assert cap.out == ""
    assert cap.err.count("\n") == 1 and cap.err.startswith("exo-gym robustness: error:")
