"""An interrupted or failed command removes the output folder it created and left empty, and
leaves ``INTERRUPTED.txt`` in one it wrote to (:func:`exo_gym.runfiles.output_folders`)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from exo_gym.cli import main
from exo_gym.cli.options import run_dir
from exo_gym.runfiles import INTERRUPTED_NOTE, make_output_folder, output_folders
from tests.timing import cpu_seconds, startup_fixture, wait_for_cpu  # noqa: F401  (startup fixture)

ROOT = Path(__file__).resolve().parents[2]


def test_a_failure_removes_the_folders_it_created_and_left_empty(tmp_path):
    out = tmp_path / "new" / "deeper"
    with pytest.raises(RuntimeError), output_folders():
        assert run_dir(str(out), "x") == out and out.is_dir()
        raise RuntimeError("stopped")
    assert not (tmp_path / "new").exists()      # the parent it created too
    assert tmp_path.is_dir()                    # and nothing that existed before


def test_an_interrupt_leaves_a_note_in_a_folder_it_wrote_to(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt), output_folders():
        make_output_folder(out)
        (out / "part.csv").write_text("1\n")
        raise KeyboardInterrupt
    assert sorted(p.name for p in out.iterdir()) == [INTERRUPTED_NOTE, "part.csv"]
    assert "interrupted" in (out / INTERRUPTED_NOTE).read_text()
    # a later run of that folder that finishes takes the note away
    with output_folders():
        make_output_folder(out)
    assert sorted(p.name for p in out.iterdir()) == ["part.csv"]


def test_a_folder_that_existed_is_kept_even_when_empty(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    with pytest.raises(ValueError), output_folders():
        make_output_folder(out)
        raise ValueError("refused")
    assert out.is_dir() and not any(out.iterdir())      # nothing written on a refusal


def test_the_command_line_removes_the_folder_of_a_refusal_after_it(tmp_path, monkeypatch):
    """A refusal found after the command made its folder: exit 2 and the folder is gone."""
    from exo_gym.cli import core

    def refuse(name, args):
        run_dir(args.out, "compare", args.overwrite)
        raise ValueError("--duration: refused after the folder was made")

    monkeypatch.setattr(core, "run", refuse)
    assert main(["compare", "--out", str(tmp_path / "c")]) == 2
    assert not (tmp_path / "c").exists()


@pytest.mark.slow
def test_ctrl_c_removes_the_empty_folder(tmp_path, startup):
    """A real SIGINT to a real ``exo-gym compare`` while it simulates (its folder made, nothing
    written yet): exit 130 and no folder left behind."""
    hang_s = startup.guard(240)
    out = tmp_path / "runs" / "compare"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    cmd = [sys.executable, "-m", "exo_gym.cli", "compare", "--out", str(out), "--duration", "600",
           "--no-figures"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + hang_s
        while not out.is_dir():
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
            time.sleep(0.02)
        # into the simulation: a second of CPU past the folder (a SIGINT within ~0.05 s of it can
        # exit -2 instead of 130, as on main before this guard: a separate issue)
        assert wait_for_cpu(proc, cpu_seconds(proc.pid) + 1.0, hang_s), proc.stderr.read()
        proc.send_signal(signal.SIGINT)
        err = proc.communicate(timeout=hang_s)[1]
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert err.strip().endswith("interrupted")
    assert not out.exists() and not (tmp_path / "runs").exists()
