"""Progress and wall time (:mod:`exo_gym.progress`) show on a terminal only, and a bar's clock
moves through a step that gives it no update."""

from __future__ import annotations

import sys
import time

from exo_gym import progress


def _terminal(monkeypatch) -> None:
    """Captured stderr as a terminal (set in the test body: capsys's stream is in place then)."""
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    monkeypatch.delenv("EXO_GYM_NO_PROGRESS", raising=False)


def test_nothing_off_a_terminal(capsys):
    assert not progress.on_terminal()           # pytest's captured stderr is no terminal
    b = progress.bar(3, "x")
    b.update(3)
    b.close()
    progress.stage("compiling")
    with progress.wall_time("exo-gym x"):
        pass
    assert capsys.readouterr().err == ""


def test_on_a_terminal_the_bar_the_stage_and_the_wall_time(capsys, monkeypatch):
    _terminal(monkeypatch)
    b = progress.bar(2, "work", unit="ep", mininterval=0)
    b.update(2)
    b.close()
    progress.stage("compiling the kernels")
    with progress.wall_time("exo-gym x"):
        time.sleep(0.05)
    err = capsys.readouterr().err
    assert "work: 100%" in err and "2/2" in err
    assert "compiling the kernels\n" in err
    last = err.rstrip("\n").rsplit("\n", 1)[-1]
    seconds = float(last.removeprefix("exo-gym x: ").removesuffix(" s wall time"))
    assert last.endswith(" s wall time") and seconds >= 0.05


def test_the_switch_turns_it_off_on_a_terminal(capsys, monkeypatch):
    _terminal(monkeypatch)
    monkeypatch.setenv("EXO_GYM_NO_PROGRESS", "1")
    with progress.wall_time("exo-gym x"):
        progress.stage("compiling")
    assert capsys.readouterr().err == ""


def test_ticking_redraws_through_a_long_step(capsys, monkeypatch):
    _terminal(monkeypatch)
    b = progress.bar(1, "long", bar_format="{desc} [{elapsed}]")
    with progress.ticking(b, every_s=0.05):
        time.sleep(0.4)                         # no update: only the redraws move the clock
    b.close()
    assert capsys.readouterr().err.count("long [") >= 4
