"""Data safety (hardening issue, second round): an output is a regular file or a new one, two
outputs of one command are never the same path, a refused resume changes no file of the run,
``--overwrite`` leaves no old result beside the new run, and an interrupted run's folder is
recognised as resumable.  Every refusal is ONE line ``exo-gym CMD: error: ...`` naming the
option, exit status 2, before any work starts, with nothing written or changed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from exo_gym.cli import main
from tests.cli.faults import refused
from tests.timing import startup_fixture  # noqa: F401 (the `startup` fixture)

pytestmark = pytest.mark.filterwarnings("ignore")


def _snapshot(folder: Path) -> dict:
    return {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in folder.rglob("*") if p.is_file()}


# --- outputs must be regular files or new ----------------------------------------------------------

def test_trace_onto_a_fifo_is_refused_and_the_fifo_stays(tmp_path, capsys):
    fifo = tmp_path / "t.csv"
    os.mkfifo(fifo)
    refused(["simulate", "--duration", "0.1", "--trace", str(fifo)], ["--trace", "regular file"], capsys)
    assert fifo.is_fifo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.csv"]


def test_trace_settings_onto_a_fifo_isrefused(tmp_path, capsys):
    os.mkfifo(tmp_path / "t.json")
    refused(["simulate", "--duration", "0.1", "--trace", str(tmp_path / "t.csv")],
             ["--trace", "regular file"], capsys)
    assert (tmp_path / "t.json").is_fifo() and not (tmp_path / "t.csv").exists()


@pytest.mark.skipif(not Path("/dev/null").is_char_device(), reason="no /dev/null")
def test_trace_onto_a_device_isrefused(capsys):
    refused(["simulate", "--duration", "0.1", "--trace", "/dev/null"], ["--trace", "regular file"], capsys)
    assert Path("/dev/null").is_char_device()


@pytest.mark.parametrize("name", ["t.json", "t.JSON"])
def test_trace_and_its_settings_file_may_not_be_one_path(name, tmp_path, capsys):
    """``--trace t.json``: the settings go to ``t.json`` too; the CSV would be overwritten."""
    trace = tmp_path / name
    if name == "t.JSON":
        trace.write_text("precious")
        os.link(trace, tmp_path / "t.json")          # the settings path is a hard link to the trace
    before = _snapshot(tmp_path)
    refused(["simulate", "--duration", "0.1", "--trace", str(trace)], ["--trace", "same file"], capsys)
    assert _snapshot(tmp_path) == before


def test_trace_through_a_symlinked_folder_onto_its_own_settings(tmp_path, capsys):
    (tmp_path / "real").mkdir()
    (tmp_path / "real" / "t.json").write_text("precious")
    (tmp_path / "t.json").symlink_to(tmp_path / "real" / "t.json")
    before = _snapshot(tmp_path)
    refused(["simulate", "--duration", "0.1", "--trace", str(tmp_path / "t.json")], ["same file"], capsys)
    assert _snapshot(tmp_path) == before


# --- a refused resume changes no file of the run -----------------------------------------------------

@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A finished tiny ``train`` run (a few seconds), with best/model.json and a checkpoint."""
    pytest.importorskip("stable_baselines3")
    from agents.train import train

    out = tmp_path_factory.mktemp("runs") / "tiny"
    train("episodic", "smc_irc", "nominal", timesteps=128, n_envs=4, seed=3, out=out, progress=False,
          overrides=["env_kwargs.duration=0.3", "n_steps=16", "batch_size=32", "n_epochs=2",
                     "eval_episodes=2"])
    for name in ("best/model.json", "checkpoint/model.zip", "checkpoint/state.json", "eval_history.json"):
        assert (out / name).is_file(), name
    return out


@pytest.mark.parametrize(("which", "content"), [
    ("best/model.json", None),                 # truncated
    ("best/model.json", "[1, 2]"),
    ("best/model.json", '{"timesteps": 64}'),  # no J to beat
    ("best/model.json", '{"eval_J_mean": NaN}'),
    ("checkpoint/model.zip", None),            # truncated
    ("checkpoint/state.json", None),           # truncated
    ("checkpoint/state.json", '{"wall_time_s": "long"}'),
    ("eval_history.json", None),               # truncated
    ("eval_history.json", '[{"timesteps": 0}]'),
])
def test_refused_resume_touches_no_file_of_the_run(which, content, tiny_run, tmp_path, capsys):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    f = run / which
    f.write_bytes(f.read_bytes()[: len(f.read_bytes()) // 2] if content is None else content.encode())
    before = _snapshot(run)
    names = sorted(p.relative_to(run) for p in run.rglob("*"))
    line = refused(["train", "--resume", str(run), "--timesteps", "256"], [which.split("/")[-1]], capsys)
    assert str(f) in line or which in line, line
    assert sorted(p.relative_to(run) for p in run.rglob("*")) == names, "a file was added or removed"
    assert _snapshot(run) == before, "a file of the run was changed"


# --- --overwrite leaves no old result beside the new run --------------------------------------------

_ROB = ["robustness", "--controller", "smc", "--episodes", "4", "--chunk", "2", "--duration", "0.1",
        "--quiet", "--save-episodes"]


def test_robustness_overwrite_interrupted_leaves_no_old_result(tmp_path, monkeypatch, capsys):
    """The old run's results.json, report, summary, episodes, timing and figures are gone by the
    time the new run saves its first checkpoint: an interrupt there leaves only the checkpoint."""
    from exo_gym.analysis import robustness as rob

    out = tmp_path / "r"
    assert main([*_ROB, "--out", str(out)]) == 0
    old = {p.name for p in out.iterdir()}
    assert {"results.json", "report.md", "summary.csv", "episodes.csv", "timing.json"} <= old
    assert any(n.startswith("box_") for n in old)
    save = rob._Study.save

    def save_then_stop(self):             # Ctrl-C right after the first checkpoint is written
        save(self)
        raise KeyboardInterrupt

    monkeypatch.setattr(rob._Study, "save", save_then_stop)
    capsys.readouterr()
    assert main([*_ROB, "--seed", "1", "--checkpoint-every", "0", "--overwrite", "--out", str(out)]) == 130
    left = {p.name for p in out.iterdir()}
    assert "checkpoint.json" in left
    assert not left & (old - {"checkpoint.json", "checkpoint.npz", "episodes.csv.partial"}), left
    monkeypatch.undo()
    # and the interrupted run resumes to the result an uninterrupted one gives
    assert main([*_ROB, "--seed", "1", "--resume", "--no-figures", "--out", str(out)]) == 0
    assert main([*_ROB, "--seed", "1", "--no-figures", "--out", str(tmp_path / "ref")]) == 0
    for name in ("results.json", "episodes.csv"):
        assert (out / name).read_bytes() == (tmp_path / "ref" / name).read_bytes(), name


@pytest.mark.slow
def test_robustness_overwrite_sigint_leaves_only_the_new_checkpoint(tmp_path, startup):
    """The issue's case for real: a child ``robustness --overwrite`` over a finished run, stopped
    by Ctrl-C once its first checkpoint is on disk (small blocks, one saved after each)."""
    hang_s = startup.guard(150)       # hang guard only, never reached by a passing run (tests/timing.py)
    out = tmp_path / "r"
    assert main([*_ROB, "--out", str(out)]) == 0
    old = {p.name for p in out.iterdir()}
    env = {**os.environ, "EXO_GYM_QUIET_COMPILE": "1"}
    # 400 x 400 s episodes: minutes of work; a block of 2 is under a second
    argv = ["robustness", "--controller", "smc", "--episodes", "400", "--duration", "400", "--chunk", "2",
            "--quiet", "--checkpoint-every", "0", "--overwrite", "--out", str(out)]
    proc = subprocess.Popen([sys.executable, "-m", "exo_gym.cli", *argv], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.monotonic()
        while not (out / "checkpoint.json").is_file():
            assert proc.poll() is None, f"finished before its first checkpoint: {proc.communicate()}"
            assert time.monotonic() - t0 < hang_s, "no checkpoint written"
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=hang_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    left = {p.name for p in out.iterdir()}
    assert {"checkpoint.json", "checkpoint.npz"} <= left
    assert not left & (old - {"checkpoint.json", "checkpoint.npz"}), left


def test_robustness_overwrite_refused_removes_nothing(tmp_path, capsys):
    out = tmp_path / "r"
    assert main([*_ROB, "--no-figures", "--out", str(out)]) == 0
    before = _snapshot(out)
    refused([*_ROB, "--overwrite", "--resume", "--out", str(out)], ["--resume", "--overwrite"], capsys)
    refused([*_ROB, "--overwrite", "--episodes", "100000000", "--out", str(out)], ["episodes"], capsys)
    assert _snapshot(out) == before


# --- an interrupted pareto sweep is resumable, by the option its refusal names ----------------------

_PARETO = ["pareto", "--controller", "smc_irc", "--params", "wn,zeta", "--eps", "0.5", "--budget", "30",
           "--duration", "0.5", "--quiet"]


def _interrupted_pareto(out: Path, monkeypatch) -> None:
    """A sweep stopped by Ctrl-C right after its first point was checkpointed."""
    import tuning.pareto as tp

    write = tp.atomic_write_json

    def write_then_stop(path, obj, *a, **k):
        write(path, obj, *a, **k)
        if Path(path).name == "checkpoint.json":
            raise KeyboardInterrupt

    monkeypatch.setattr(tp, "atomic_write_json", write_then_stop)
    assert main([*_PARETO, "--out", str(out)]) == 130
    monkeypatch.undo()
    # the checkpoint, and the note of the interrupt (exo_gym.runfiles.output_folders)
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == ["INTERRUPTED.txt",
                                                                                  "checkpoint.json"]


def test_interrupted_pareto_is_refused_naming_resume_and_overwrite(tmp_path, monkeypatch, capsys):
    out = tmp_path / "p"
    _interrupted_pareto(out, monkeypatch)
    capsys.readouterr()
    before = _snapshot(out)
    line = refused([*_PARETO, "--out", str(out)], ["interrupted", "--resume", "--overwrite"], capsys)
    assert "already holds results" not in line
    refused([*_PARETO, "--resume", "--overwrite", "--out", str(out)], ["--resume", "--overwrite"], capsys)
    refused([*_PARETO, "--resume", "--budget", "40", "--out", str(out)], ["--resume", "budget_per_point"],
             capsys)
    assert _snapshot(out) == before


def test_pareto_resume_continues_to_the_uninterrupted_result(tmp_path, monkeypatch, capsys):
    out = tmp_path / "p"
    _interrupted_pareto(out, monkeypatch)
    assert main([*_PARETO, "--resume", "--out", str(out)]) == 0
    assert not (out / "INTERRUPTED.txt").exists()          # the finished resume removes the note
    timing = json.loads((out / "timing.json").read_text())
    assert timing["resumed_points"] == 1
    assert main([*_PARETO, "--out", str(tmp_path / "ref")]) == 0
    capsys.readouterr()
    for name in ("pareto.json", "front.csv", "checkpoint.json"):
        assert (out / name).read_bytes() == (tmp_path / "ref" / name).read_bytes(), name


def test_pareto_overwrite_starts_again(tmp_path, monkeypatch, capsys):
    out = tmp_path / "p"
    _interrupted_pareto(out, monkeypatch)
    assert main([*_PARETO, "--overwrite", "--out", str(out)]) == 0
    capsys.readouterr()
    timing = json.loads((out / "timing.json").read_text())
    assert timing["resumed_points"] == 0 and timing["new_evaluations"] > 0


def test_pareto_resume_refused_without_a_sweep_to_continue(tmp_path, capsys):
    refused([*_PARETO, "--resume", "--out", str(tmp_path / "none")], ["--resume", "no checkpoint"], capsys)
    assert not (tmp_path / "none").exists()
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "checkpoint.json").write_text('{"settings": ')
    before = _snapshot(bad)
    refused([*_PARETO, "--resume", "--out", str(bad)], ["--resume", "checkpoint.json"], capsys)
    assert _snapshot(bad) == before
    done = tmp_path / "done"
    assert main([*_PARETO, "--out", str(done)]) == 0
    capsys.readouterr()
    before = _snapshot(done)
    refused([*_PARETO, "--resume", "--out", str(done)], ["--resume", "finished", "--overwrite"], capsys)
    refused([*_PARETO, "--out", str(done)], ["already holds results", "--overwrite"], capsys)
    assert _snapshot(done) == before


def test_trace_onto_a_symlink_writes_its_target_and_keeps_the_link(tmp_path, capsys):
    """An output that is a symbolic link: the file it points to is replaced (atomically), the link
    stays a link (renaming onto the link would have put a plain file in its place)."""
    target = tmp_path / "data" / "trace.csv"
    target.parent.mkdir()
    target.write_text("old")
    link = tmp_path / "t.csv"
    link.symlink_to(target)
    assert main(["simulate", "--duration", "0.1", "--trace", str(link)]) == 0
    capsys.readouterr()
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert target.read_text().startswith("t,q_meas_hip,")           # the trace, not "old"
    assert not [p for p in target.parent.iterdir() if p.name.startswith(".")]   # no temporary left


def test_trace_onto_a_dangling_symlink_is_refused(tmp_path, capsys):
    link = tmp_path / "t.csv"
    link.symlink_to(tmp_path / "nowhere" / "x.csv")
    refused(["simulate", "--duration", "0.1", "--trace", str(link)], ["--trace", "symbolic link",
            "does not exist"], capsys, tmp_path, no_new_paths=True)
    assert link.is_symlink() and not (tmp_path / "nowhere").exists()


def test_outputs_differing_in_case_only_are_refused_on_a_case_insensitive_file_system(
        tmp_path, capsys, monkeypatch):
    """``--trace t.JSON`` puts its settings in ``t.json``: one file where letter case is ignored
    (macOS, Windows).  Refused there; here (case-sensitive) the probe says so and both are written."""
    from exo_gym.cli import options

    trace = tmp_path / "t.JSON"
    if not options._case_insensitive(tmp_path):
        assert main(["simulate", "--duration", "0.1", "--trace", str(trace)]) == 0
        capsys.readouterr()
        assert trace.is_file() and (tmp_path / "t.json").is_file()
        trace.unlink()
        (tmp_path / "t.json").unlink()
        monkeypatch.setattr(options, "_case_insensitive", lambda folder: True)
    refused(["simulate", "--duration", "0.1", "--trace", str(trace)], ["--trace", "case-insensitive"],
            capsys, tmp_path, no_new_paths=True)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".case-probe-")]
