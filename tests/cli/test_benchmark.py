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
    (["--tuner-seeds", "1"], "--tuner-seeds (the interval is over tuner seeds) must be >= 2"),
    (["--tuner-seeds", "0"], "--tuner-seeds"),
    (["--select", "2"], "--select: the nominal scenario is deterministic"),
    (["--scenario", "realistic", "--select", "0"], "--select: give at least 1"),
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
                "--pareto", "--out", "--full", "--tuner-seeds", "--select"):
        assert opt in text


class _Bar:
    """A stand-in for exo_gym.progress.bar that keeps what the command told it."""

    made: list = []

    def __init__(self, total, desc, unit="it", disable=False, **kw):
        self.total, self.n, self.postfix = total, 0, []
        _Bar.made.append(self)

    def update(self, n):
        self.n += n

    def set_postfix_str(self, text, refresh=True):
        self.postfix.append(text)

    def write(self, *a, **k):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_bar_total_is_exact_and_shows_best_j(tmp_path, monkeypatch, capsys):
    import exo_gym.progress
    from exo_gym.sim.config import SimConfig

    ran = [0]
    real = SimConfig.run_batch

    def counted(self, gains, seeds, *a, **k):
        ran[0] += len(seeds)
        return real(self, gains, seeds, *a, **k)

    monkeypatch.setattr(SimConfig, "run_batch", counted)
    monkeypatch.setattr(exo_gym.progress, "bar", _Bar)
    _Bar.made.clear()
    rc = main(["benchmark", "--scenario", "realistic", "--controllers", "smc,ctc", "--budget", "40",
               "--seeds", "2", "--select", "2", "--held-out", "3", "--tuner-seeds", "2", "--duration", "0.3",
               "--no-figures", "--out", str(tmp_path / "b")])
    assert rc == 0
    (b,) = _Bar.made
    assert b.n == b.total == ran[0]                   # the total ends exact: every episode, no more
    assert any("best J" in p for p in b.postfix) and any(p.startswith("ctc 2/2") for p in b.postfix)


def test_full_sets_the_full_sizes(tmp_path, monkeypatch, capsys):
    import tuning.benchmark as bm

    seen = {}

    def stop(controllers, scenario, **kw):
        seen.update(kw)
        raise ValueError("stopped before any episode")

    monkeypatch.setattr(bm, "run_benchmark", stop)
    f = bm.SIZES["full"]
    for flag, size in (([], bm.SIZES["default"]), (["--full"], f)):
        seen.clear()
        rc = main(["benchmark", "--scenario", "realistic", *flag, "--controllers", "smc",
                   "--out", str(tmp_path / f"r{len(flag)}")])
        assert rc == 2 and "stopped before any episode" in capsys.readouterr().err
        assert {k: seen[k] for k in ("n_seeds", "n_select", "n_held_out", "tuner_seeds", "budget")} == {
            "n_seeds": size["n_seeds"], "n_select": size["n_select"], "n_held_out": size["n_held_out"],
            "tuner_seeds": size["tuner_seeds"], "budget": size["candidates"]["other"] * size["n_seeds"]}
