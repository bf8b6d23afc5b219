"""``python -m agents.tbexport --compare``: learning curves of several runs on one figure."""

from __future__ import annotations

import pytest

pytest.importorskip("tensorboard")

from agents.tbexport import compare_runs, main  # noqa: E402


def _write_run(folder, values: dict[str, list[float]], steps=(0, 4096, 8192)):
    from torch.utils.tensorboard import SummaryWriter

    w = SummaryWriter(str(folder / "tb"))
    for tag, vs in values.items():
        for step, v in zip(steps, vs, strict=True):
            w.add_scalar(tag, v, step)
    w.close()


CURVE = {"eval/J_mean": [12.5, 11.75, 11.25], "exo/J": [13.0, 12.0, 11.5],
         "rollout/ep_rew_mean": [-40.0, -35.0, -30.5]}


def test_identical_runs_differ_by_nothing_and_a_changed_value_is_found(tmp_path):
    a, b, c = (tmp_path / n for n in "abc")
    _write_run(a, CURVE)
    _write_run(b, CURVE)
    changed = {**CURVE, "exo/J": [13.0, 12.25, 11.5]}
    _write_run(c, changed)
    out = tmp_path / "curves.png"
    diffs = compare_runs([a, b, c], out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert diffs["eval/J_mean"] == [0.0, 0.0]
    assert diffs["rollout/ep_rew_mean"] == [0.0, 0.0]
    assert diffs["exo/J"] == [0.0, pytest.approx(0.25)]


def test_runs_without_a_common_step_say_so(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    _write_run(a, {"exo/J": [1.0, 2.0, 3.0]})
    _write_run(b, {"exo/J": [1.0, 2.0, 3.0]}, steps=(1, 2, 3))
    assert compare_runs([a, b], tmp_path / "c.png") == {"exo/J": [None]}


def test_cli_compare_prints_the_differences_and_refuses_one_run(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    _write_run(a, CURVE)
    _write_run(b, CURVE)
    assert main(["--compare", str(a), str(b), "--out", str(tmp_path / "f.png")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].endswith("f.png") and "exo/J: largest difference from a: 0" in lines
    assert main(["--compare", str(a), "--out", str(tmp_path / "g.png")]) == 2
    assert "at least two" in capsys.readouterr().err
    assert main(["--compare", str(a), str(tmp_path / "missing")]) == 2
    assert "no TensorBoard event files" in capsys.readouterr().err
