"""``exo-gym tune`` / ``pareto`` hardening: output folders, reproducible files, budgets checked
before the work, bounds and feasibility, bad ``--tuned`` files, progress, help, summaries, Ctrl-C."""

from __future__ import annotations

import argparse
import fcntl
import json
import os
import pty
import signal
import struct
import subprocess
import sys
import termios
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from exo_gym.cli import _Parser, main
from exo_gym.control.registry import ControllerSpec
from exo_gym.sim.config import SimConfig
from tests.timing import (
    cpu_seconds,
    startup_fixture,  # noqa: F401 (the `startup` fixture)
    wait_for_cpu,
)
from tuning import cli as tcli
from tuning.problem import TuningProblem

FAST_TUNE = ["tune", "--params", "wn,zeta", "--duration", "1", "--budget", "100", "--quiet"]
FAST_PARETO = ["pareto", "--controller", "smc_irc", "--params", "wn,zeta", "--eps", "0.5", "--budget", "30",
               "--duration", "0.5", "--quiet"]


def _one_line_error(capsys, cmd: str) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"exo-gym {cmd}: error:"), err
    return err


def _boom(*_a, **_k):
    raise AssertionError("work started before the check")


@pytest.fixture
def no_sim(monkeypatch):
    """Any simulation is a test failure (raised as an internal error, exit 1)."""
    monkeypatch.setattr(SimConfig, "run_batch", _boom)
    monkeypatch.setattr(SimConfig, "run", _boom)


@pytest.fixture
def no_work(no_sim, monkeypatch):
    """Any simulation or scenario-seed draw is a test failure."""
    monkeypatch.setattr("tuning.problem.scenario_seeds", _boom)


# --- 1. output folder policy ------------------------------------------------------------------------


@pytest.mark.parametrize("argv", [FAST_TUNE, FAST_PARETO])
def test_existing_out_refused_before_work_unless_overwrite(tmp_path, capsys, no_sim, argv):
    (tmp_path / "old.txt").write_text("a result")
    assert main([*argv, "--scenario", "realistic", "--seeds", "2", "--out", str(tmp_path)]) == 2
    err = _one_line_error(capsys, argv[0])
    assert "already holds results" in err and "--overwrite" in err
    assert (tmp_path / "old.txt").read_text() == "a result"
    f = tmp_path / "file"
    f.write_text("x")
    for out, match in ((f, "is a file"), (f / "sub", "lies under")):
        assert main([*argv, "--out", str(out)]) == 2
        assert match in _one_line_error(capsys, argv[0])


def test_overwrite_replaces(tmp_path, capsys):
    (tmp_path / "old.txt").write_text("a result")
    assert main([*FAST_TUNE, "--json", "--out", str(tmp_path)]) == 2
    capsys.readouterr()
    assert main([*FAST_TUNE, "--json", "--out", str(tmp_path), "--overwrite"]) == 0
    assert (tmp_path / "result.json").exists() and (tmp_path / "timing.json").exists()


# --- 2. reproducible result files ------------------------------------------------------------------


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.name != "timing.json"}


@pytest.mark.parametrize("argv", [FAST_TUNE, [*FAST_TUNE[:-1], "--method", "grid", "--budget", "9"],
                                  FAST_PARETO])
def test_same_seed_byte_identical_files(tmp_path, capsys, argv):
    for name in ("a", "b"):
        assert main([*argv, "--json", "--out", str(tmp_path / name)]) == 0
    capsys.readouterr()
    a, b = _files(tmp_path / "a"), _files(tmp_path / "b")
    assert set(a) == set(b) and len(a) >= 2
    for name in a:
        assert a[name] == b[name], name
    main_file = "result.json" if argv[0] == "tune" else "pareto.json"
    d = json.loads(a[main_file])
    assert "wall_time_s" not in d and str(tmp_path) not in a[main_file].decode()
    assert "--out" not in d["command"]
    timing = json.loads((tmp_path / "a" / "timing.json").read_text())
    assert timing["wall_time_s"] > 0 and "machine" in timing


def test_rerun_command_carries_every_simulation_option(tmp_path, capsys):
    import shlex

    assert main([*FAST_TUNE, "--json", "--out", str(tmp_path), "--hf-cutoff", "10"]) == 0
    cmd = shlex.split(json.loads(capsys.readouterr().out)["command"])
    p = _Parser(prog="exo-gym tune")
    tcli.add_arguments("tune", p)
    sim = [a for g in p._action_groups if g.title == "simulation" for a in g._group_actions]
    assert sim
    for a in sim:
        assert a.option_strings[0] in cmd, a.option_strings
    assert cmd[cmd.index("--hf-cutoff") + 1] == "10.0"


def test_pareto_resume_continues_overwrite_starts_again_same_files(tmp_path, capsys):
    out = tmp_path / "o"
    assert main([*FAST_PARETO, "--json", "--out", str(out)]) == 0
    first = _files(out)
    assert json.loads((out / "timing.json").read_text())["resumed_points"] == 0
    assert main([*FAST_PARETO, "--json", "--out", str(out)]) == 2          # the folder holds results
    assert main([*FAST_PARETO, "--json", "--out", str(out), "--overwrite"]) == 0
    assert json.loads((out / "timing.json").read_text())["resumed_points"] == 0   # started again
    assert _files(out) == first
    (out / "pareto.json").unlink()          # as a sweep interrupted after its last checkpoint leaves it
    assert main([*FAST_PARETO, "--json", "--out", str(out)]) == 2          # refused, naming --resume
    assert main([*FAST_PARETO, "--json", "--out", str(out), "--resume"]) == 0
    capsys.readouterr()
    timing = json.loads((out / "timing.json").read_text())
    assert timing["resumed_points"] == 2 and timing["new_evaluations"] == 0
    assert _files(out) == first


# --- 3. budgets checked before the work they bound ---------------------------------------------------


@pytest.mark.parametrize("argv, match", [
    (["tune", "--scenario", "realistic", "--seeds", "100000000"], "limits.episodes"),
    (["pareto", "--controller", "smc_irc", "--scenario", "realistic", "--seeds", "100000000"],
     "limits.episodes"),
    (["tune", "--budget", "20000000"], "limits."),
    # pareto: eps levels x budget per point over the limit, though one point is not
    (["pareto", "--controller", "smc_irc", "--params", "wn,zeta", "--eps", "0.1,0.2,0.3",
      "--budget", "4000000", "--duration", "0.1"], "limits.episodes"),
    (["pareto", "--budget", "4000000"], "limits."),
    # every controller under the limit, the sweep of the three over it
    (["pareto", "--eps", "0.5", "--budget", "2000000", "--duration", "0.1"], "the sweep (3 controller(s)"),
    (["tune", "--scenario", "realistic", "--seeds", "4", "--budget", "20"],
     "--budget: 20 episodes is too small"),
    (["tune", "--method", "grid", "--budget", "5"], "too small"),
    (["pareto", "--controller", "smc_irc", "--budget", "3"], "too small"),
    (["tune", "--seed", "-1"], "--seed"),
    (["tune", "--seed", str(2**63)], "seed must be"),
    (["tune", "--budget", "0"], "--budget"),
    (["tune", "--held-out-seeds", "0"], "--held-out-seeds"),
    (["tune", "--scenario", "realistic", "--held-out-seeds", str(2**40)], "held-out seeds"),
])
def test_sizes_refused_before_any_seed_or_episode(tmp_path, capsys, no_work, argv, match):
    assert main([*argv, "--quiet", "--out", str(tmp_path / "o")]) == 2
    assert match in _one_line_error(capsys, argv[0])
    assert not (tmp_path / "o").exists()                 # refused before the folder is made


def test_problem_reserve_is_checked_with_its_own_episodes(no_work):
    p = TuningProblem("smc_irc", "wn,zeta", duration=0.5, reserve=lambda dim, n: 10 * dim * n)
    assert p.planned_episodes == 20 + p.own_episodes(1, 16)
    with pytest.raises(ValueError, match="limits.episodes"):
        TuningProblem("smc_irc", "wn,zeta", scenario="realistic", n_seeds=1000, duration=0.5,
                      reserve=lambda dim, n: 100_000 * n)


def test_solver_integers_range_checked():
    from tuning.solvers import grid_scan, solve_de

    p = TuningProblem("smc_irc", "wn,zeta", duration=0.2)
    for bad in (0, True, 2.5, 10**9):
        with pytest.raises(ValueError, match="popsize"):
            solve_de(p, budget=100, popsize=bad)
    for bad in (2, 3.5, True):
        with pytest.raises(ValueError, match="grid points"):
            grid_scan(p, n=bad)
    with pytest.raises(ValueError, match="budget"):
        solve_de(p, budget=2.5)


# --- 4. bounds up front, one feasibility for tune and simulate -------------------------------------


@pytest.mark.parametrize("bound, match", [
    ("wn=1:1e308", "bounds[wn]: the high end 1e+308 is not a valid design"),
    ("wn=1:inf", "bounds[wn] must be finite"),
    ("wn=nan:5", "bounds[wn] must be finite"),
    ("zeta=0.3:1e300", "bounds[zeta]: the high end"),
    ("wn=x:5", "bounds[wn] must be numbers"),
])
def test_bad_bounds_one_line_before_work(tmp_path, capsys, no_work, bound, match):
    assert main(["tune", "--bounds", bound, "--quiet", "--out", str(tmp_path / "o")]) == 2
    assert match in _one_line_error(capsys, "tune")
    assert not (tmp_path / "o").exists()


def test_repeated_bound_refused(tmp_path, capsys, no_work):
    assert main(["tune", "--bounds", "wn=20:400", "--bounds", "wn=30:300", "--out", str(tmp_path / "o")]) == 2
    assert "--bounds wn given twice" in _one_line_error(capsys, "tune")


@pytest.fixture
def wn_band_invalid(monkeypatch):
    """A controller check that refuses 100 < wn < 200 (inside the box, not at a corner)."""
    orig = ControllerSpec.validate

    def validate(self, gains, ts, method="zoh"):
        orig(self, gains, ts, method)
        wn = np.atleast_1d(getattr(gains, "wn", 60.0))
        if np.any((wn > 100) & (wn < 200)):
            raise ValueError(f"test check: wn={wn.tolist()} in the refused band")

    monkeypatch.setattr(ControllerSpec, "validate", validate)


def test_feasible_means_valid_design(wn_band_invalid):
    from tuning.solvers import grid_scan

    p = TuningProblem("smc_irc", "wn,zeta", duration=0.5, rmse_max=None)
    g = grid_scan(p, n=5)
    wn = g.values[0]
    band = (wn > 100) & (wn < 200)
    assert band.any() and not band.all()
    inv = g.evaluation.invalid.reshape(5, 5)
    assert np.all(inv[band] == 1) and np.all(inv[~band] == 0)
    assert not g.feasible[band].any()
    assert p.evaluations == int((~band).sum()) * 5      # refused designs run no episode
    # whatever the tuner answers as feasible, simulate's check accepts
    SimConfig("smc_irc", duration=0.5).gains_array(g.result.gains)


def test_box_corner_invalid_refused(monkeypatch):
    orig = ControllerSpec.validate

    def validate(self, gains, ts, method="zoh"):
        orig(self, gains, ts, method)
        if self.name == "smc_irc" and np.any(np.asarray(gains.wn) * np.asarray(gains.zeta) > 5000):
            raise ValueError("test check: wn zeta too large")

    monkeypatch.setattr(ControllerSpec, "validate", validate)
    # each end alone is valid; the corner (wn high, zeta high) is not
    with pytest.raises(ValueError, match=r"bounds\[wn\], bounds\[zeta\]: the corner \(wn high, zeta high\)"):
        TuningProblem("smc_irc", "wn,zeta", duration=0.2)


def test_feasible_tune_result_loads_in_simulate(tmp_path, capsys):
    assert main([*FAST_TUNE, "--method", "grid", "--budget", "25", "--json", "--out", str(tmp_path)]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["feasible"]
    assert main(["simulate", "--gains", str(tmp_path / "result.json"), "--duration", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["rmse_deg"] == d["metrics"]["rmse_deg"]


# --- 5. bad --tuned files ----------------------------------------------------------------------------


@pytest.mark.parametrize("content, match", [
    ({"controller": "smc_irc", "gains": {"wn": 50.0}, "settings": {}, "metrics": {"rmse_deg": [1, 1, 1]}},
     "no key 'metrics.chattering_index'"),
    ({"controller": "smc_irc", "gains": {"wn": 50.0}, "settings": {}}, "no key 'metrics'"),
    ({"controller": "smc_irc", "gains": {"wn": 50.0}, "metrics": {}}, "no key 'settings'"),
    ({"controller": "smc_irc", "gains": {"wn": 50.0}, "settings": [], "metrics": {}}, "'settings' must be"),
    ({"controller": "smc_irc", "gains": {"wn": 50.0}, "settings": {},
      "metrics": {"rmse_deg": [1, 1], "chattering_index": [1, 2, 3]}},
     "'metrics.rmse_deg' must be 3 numbers"),
    ({"controller": "smc_irc", "gains": {"wn": 50.0, "foo": 1.0}, "settings": {}, "metrics": {}},
     "unknown gain(s) ['foo']"),
    ([1, 2, 3], "must hold a JSON object"),
    (None, "must hold a JSON object"),
])
def test_bad_tuned_file_one_line(tmp_path, capsys, no_work, content, match):
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(content))
    assert main([*FAST_PARETO, "--tuned", str(f), "--out", str(tmp_path / "o")]) == 2
    err = _one_line_error(capsys, "pareto")
    assert match in err and str(f) in err
    assert not (tmp_path / "o").exists()


def test_missing_or_broken_tuned_file(tmp_path, capsys, no_work):
    assert main([*FAST_PARETO, "--tuned", str(tmp_path / "nope.json")]) == 2
    assert "does not exist" in _one_line_error(capsys, "pareto")
    (tmp_path / "broken.json").write_text("{")
    assert main([*FAST_PARETO, "--tuned", str(tmp_path / "broken.json")]) == 2
    assert "not valid JSON" in _one_line_error(capsys, "pareto")


def test_corrupt_checkpoint_is_discarded(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "checkpoint.json").write_text("[1, 2]")
    assert main([*FAST_PARETO, "--json", "--out", str(out), "--overwrite"]) == 0
    capsys.readouterr()
    assert json.loads((out / "checkpoint.json").read_text())["points"]


# --- 6. progress --------------------------------------------------------------------------------------


def _last_bar(err: str, desc: str) -> tuple[int, int]:
    import re

    states = re.findall(rf"{desc}:\s+\d+%\|[^|]*\|\s*(\d+)/(\d+)", err.replace("\r", "\n"))
    assert states, err
    return tuple(int(v) for v in states[-1])


@pytest.mark.parametrize("argv, desc", [
    ([a for a in FAST_PARETO if a != "--quiet"] + ["--eps", "0.3,1"], "pareto"),
    ([a for a in FAST_TUNE if a != "--quiet"], "tune smc_irc"),
])
def test_progress_bar_reaches_100_percent(tmp_path, capsys, monkeypatch, argv, desc):
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)     # the bar shows on a terminal only
    monkeypatch.delenv("EXO_GYM_NO_PROGRESS", raising=False)
    assert main([*argv, "--json", "--out", str(tmp_path)]) == 0
    n, total = _last_bar(capsys.readouterr().err, desc)
    assert n == total > 0


def test_no_progress_alias(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)     # hidden even on a terminal
    argv = [a for a in FAST_TUNE if a != "--quiet"] + ["--no-progress", "--json", "--out", str(tmp_path)]
    assert main(argv) == 0
    assert "tune smc_irc:" not in capsys.readouterr().err


# --- 7. help ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["tune", "pareto"])
def test_every_option_has_help_with_default(name):
    p = _Parser(prog=f"exo-gym {name}")
    tcli.add_arguments(name, p)
    checked = 0
    for a in p._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        assert a.help, f"{name} {a.option_strings} has no help"
        if isinstance(a, argparse._StoreTrueAction) or a.required:
            continue
        assert "default" in a.help.lower(), f"{name} {a.option_strings}: no default in {a.help!r}"
        checked += 1
    assert checked >= 10
    budget = next(a for a in p._actions if a.dest == "budget")
    assert ("per Pareto point" in budget.help) == (name == "pareto")


# --- 8. output text ---------------------------------------------------------------------------------


def test_summary_text(tmp_path, capsys):
    assert main([*FAST_TUNE, "--out", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out
    assert "**feasible**: every constraint met" in out and "feasible**: feasible" not in out
    assert "RMSE <= 1 deg per joint" in out
    assert main([*FAST_TUNE, "--rmse-max", "none", "--out", str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out
    assert "no RMSE limit" in out and "-/-/-" not in out and "RMSE <=" not in out


# --- 9. Ctrl-C ---------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("extra", [["--method", "grid", "--budget", "40000"],     # one long batch
                                   ["--params", "all", "--budget", "500000"]])      # DE generations
def test_sigint_exits_130_promptly(tmp_path, extra, startup):
    """A tune far too long to finish (10 s episodes, a huge budget: hours) stops on Ctrl-C with
    status 130, within max(4 x baseline, 2 s) of the signal (tests/timing.py)."""
    hang_s = startup.guard(300)  # hang guards only, never reached by a passing run (tests/timing.py)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.pop("EXO_GYM_NO_PROGRESS", None)
    argv = [sys.executable, "-m", "exo_gym.cli", "tune", *extra, "--out", str(tmp_path / "o")]
    # stderr on a pseudo-terminal (80 columns): the bar is drawn on a terminal only, and its first
    # draw is the sign that the grid's batch has started
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=slave, env=env)
    os.close(slave)
    err = bytearray()

    def read():
        while True:
            try:
                chunk = os.read(master, 4096)
            except OSError:              # the child closed the terminal
                break
            if not chunk:
                break
            err.extend(chunk)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        t0 = time.monotonic()
        while b"tune smc_irc" not in err and proc.poll() is None and time.monotonic() - t0 < hang_s:
            time.sleep(0.1)          # wait for the bar: the grid's batch has started
        assert proc.poll() is None, err.decode()
        # then 2 s of the child's own CPU (the 2 s it worked alone before this test sent the
        # signal), which a loaded machine does not shorten the way it shortens a sleep
        at_bar = cpu_seconds(proc.pid)
        assert at_bar is not None and wait_for_cpu(proc, at_bar + 2.0, hang_s), err.decode()
        t_sig = time.monotonic()
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=hang_s)   # hang guard; the chunked kernel stops within a fraction of a second
        took = time.monotonic() - t_sig
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(timeout=hang_s)      # the terminal's end: at once after the exit
    os.close(master)
    text = err.decode(errors="replace")
    assert rc == 130, text
    assert "exo-gym tune: interrupted" in text and "Traceback" not in text
    # Stopping is the kernel call under way (a fraction of a second), unwinding, exiting: measured
    # 0.3-0.65 s idle and 3.2-4.1 s under ten CPU hogs, 0.55-0.7 baselines both ways.  4 baselines
    # leave room for noise at any load; the 2 s floor covers a machine whose start-up is very fast.
    startup.assert_within(took, k=4, floor=2.0, what="exo-gym tune stopping after Ctrl-C")
