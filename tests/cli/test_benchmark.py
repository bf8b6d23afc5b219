"""``exo-gym benchmark``: bad input is one line and exit 2, before any work."""

from __future__ import annotations

import pytest

from exo_gym.cli import main


def _err(capsys, *args):
    rc = main(["benchmark", *args])
    err = capsys.readouterr().err.strip()
    return rc, err


@pytest.mark.parametrize("args, needle", [
    (["--controllers", "smc,nope"], "--controllers: unknown controller 'nope'"),
    (["--controllers", "smc,smc"], "--controllers: a controller is listed twice"),
    (["--controllers", ","], "--controllers: give all"),
    (["--seeds", "2"], "--seeds: the nominal scenario is deterministic"),
    (["--held-out", "3"], "--held-out: the nominal scenario is deterministic"),
    (["--scenario", "realistic", "--held-out", "0"], "--held-out: give at least 1"),
    (["--budget", "5"], "--budget: 5 episodes is too small"),
    (["--budget", "0"], "--budget"),
    (["--scenario", "windy"], "--scenario"),
    (["--plugin", "/nonexistent/plug.py"], "--plugin /nonexistent/plug.py: no such file"),
    (["--budget", "1000000000", "--scenario", "realistic"], "the benchmark"),
])
def test_bad_input_is_one_line_exit_2(capsys, args, needle):
    rc, err = _err(capsys, *args)
    assert rc == 2
    assert len(err.splitlines()) == 1 and err.startswith("exo-gym benchmark: error:")
    assert needle in err


def test_plugin_that_raises_and_bad_pareto_file(tmp_path, capsys):
    bad = tmp_path / "bad.py"
    bad.write_text("raise RuntimeError('boom')\n")
    rc, err = _err(capsys, "--plugin", str(bad))
    assert rc == 2 and f"--plugin {bad}: RuntimeError: boom" in err and len(err.splitlines()) == 1
    txt = tmp_path / "notes.txt"
    txt.write_text("x")
    rc, err = _err(capsys, "--plugin", str(txt))
    assert rc == 2 and "expected a Python file" in err
    pareto = tmp_path / "pareto.json"
    pareto.write_text("[1, 2]")
    rc, err = _err(capsys, "--pareto", str(pareto))
    assert rc == 2 and "not a pareto.json" in err


def test_out_that_is_a_file_is_refused_before_work(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    rc, err = _err(capsys, "--out", str(f), "--budget", "20", "--duration", "0.3")
    assert rc == 2 and "is a file" in err


def test_help_states_defaults(capsys):
    with pytest.raises(SystemExit):
        main(["benchmark", "--help"])
    text = capsys.readouterr().out
    for opt in ("--scenario", "--controllers", "--plugin", "--budget", "--seeds", "--held-out", "--seed",
                "--pareto", "--out"):
        assert opt in text
