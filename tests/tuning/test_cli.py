"""``exo-gym tune`` / ``pareto``: JSON contract, round trip into ``simulate``, errors, reproducibility."""

from __future__ import annotations

import json

import pytest

from exo_gym.cli import main
from exo_gym.control import load_gains_file

TUNE = ["tune", "--controller", "smc_irc", "--params", "wn,zeta", "--duration", "2", "--budget", "150",
        "--quiet", "--json"]


def _tune(capsys, tmp_path, *extra):
    assert main([*TUNE, "--out", str(tmp_path), *extra]) == 0
    out = capsys.readouterr().out
    return json.loads(out), out


def test_tune_json_and_round_trip_into_simulate(tmp_path, capsys):
    d, out = _tune(capsys, tmp_path)
    assert json.loads((tmp_path / "result.json").read_text()) == d      # stdout is that object only
    for key in ("controller", "gains", "metrics", "held_out", "constraints", "feasible", "history",
                "evaluations", "settings", "command", "files"):
        assert key in d
    assert "wall_time_s" in json.loads((tmp_path / "timing.json").read_text())     # not in the result
    assert set(d["gains"]) == {"lam", "K", "phi", "wn", "zeta"}
    assert d["feasible"] and d["evaluations"] <= 150
    assert (tmp_path / "convergence.png").exists()
    g = load_gains_file(tmp_path / "result.json")
    assert g.controller == "smc_irc" and g.to_dict() == d["gains"]
    # simulate reads the result file and reproduces the tuning metrics (same scenario, duration)
    assert main(["simulate", "--gains", str(tmp_path / "result.json"), "--duration", "2", "--json"]) == 0
    sim = json.loads(capsys.readouterr().out)
    for key in ("rmse_deg", "chattering_index", "control_energy"):
        assert sim[key] == d["metrics"][key]
    # nominal: held out are two other conditions, each with the tuned and the Table 3 gains
    cases = d["held_out"]["cases"]
    assert len(cases) == 2 and all({"tuned", "table3", "change_vs_table3"} <= set(c) for c in cases.values())
    assert d["command"].startswith("exo-gym tune --controller smc_irc --params wn,zeta")


def test_tune_rerun_command_reproduces(tmp_path, capsys):
    import shlex

    d, _ = _tune(capsys, tmp_path / "a")
    argv = shlex.split(d["command"])[1:] + ["--json", "--quiet", "--out", str(tmp_path / "b")]
    assert main(argv) == 0
    e = json.loads(capsys.readouterr().out)
    for key in ("gains", "metrics", "history", "evaluations", "constraints", "held_out"):
        assert e[key] == d[key]


def test_tune_infeasible_bound_reported(tmp_path, capsys):
    assert main([*TUNE, "--out", str(tmp_path), "--rmse-max", "1e-6"]) == 0
    cap = capsys.readouterr()
    d = json.loads(cap.out)
    assert d["feasible"] is False and d["constraints"]["rmse_deg"]["ok"] is False
    assert "infeasible" in cap.err


def test_tune_realistic_held_out_seeds(tmp_path, capsys):
    d, _ = _tune(capsys, tmp_path, "--scenario", "realistic", "--seeds", "2", "--duration", "1",
                 "--budget", "60")
    s = d["settings"]
    case = d["held_out"]["cases"]["held_out_seeds"]
    assert len(s["seeds"]) == 2 and case["seeds"] == s["held_out_seeds"]
    assert not set(s["seeds"]) & set(case["seeds"])
    rm_ok = all(v <= 1.0 for v in case["tuned"]["rmse_deg"]) and case["tuned"]["failure_rate"] == 0
    assert case["tuned"]["meets_constraints"] == rm_ok          # mean aggregate, default bound 1 deg


@pytest.mark.parametrize("extra, match", [
    (["--bounds", "wn=600:10"], "bounds[wn]: low must be < high"),
    (["--bounds", "zeta=0:5"], "bounds[zeta]: low must be > 0"),
    (["--bounds", "foo=1:2"], "bounds: unknown gain 'foo'"),
    (["--bounds", "wn=1"], "--bounds takes NAME=LOW:HIGH"),
    (["--params", "wn,foo"], "params: unknown gain 'foo'"),
    (["--seeds", "3"], "nominal scenario is deterministic"),
    (["--method", "grid", "--params", "wn"], "exactly two"),
])
def test_tune_bad_input_exits_2_one_line(tmp_path, capsys, extra, match):
    argv = [a for a in TUNE if a not in ("--params", "wn,zeta")] + ["--out", str(tmp_path), *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and match in err and err.startswith("exo-gym tune: error:")


def test_pareto_cli(tmp_path, capsys):
    argv = ["pareto", "--controller", "smc_irc", "--params", "wn,zeta", "--eps", "0.3,1", "--budget", "40",
            "--duration", "1", "--quiet", "--json", "--out", str(tmp_path)]
    assert main(argv) == 0
    d = json.loads(capsys.readouterr().out)
    assert (tmp_path / "front.png").exists() and (tmp_path / "pareto.json").exists()
    rows = (tmp_path / "front.csv").read_text().splitlines()
    assert len(rows) == 1 + 1 + len(d["controllers"]["smc_irc"]["points"])
    assert "held_out" in d["controllers"]["smc_irc"]["iso_table3"]
    assert main(["pareto", "--controller", "pid", "--out", str(tmp_path)]) == 2
    assert "unknown controller 'pid'" in capsys.readouterr().err
