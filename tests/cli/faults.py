"""The one check of a refused command that the fault-injection tests share."""

from __future__ import annotations

from pathlib import Path

from exo_gym.cli import main


def _files(tmp: Path) -> dict:
    return {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in tmp.rglob("*") if p.is_file()}


def refused(argv: list[str], words: list[str], capsys, tmp: Path | None = None, *,
            ignore_hidden: bool = False, no_new_paths: bool = False, whole_stderr: bool = False) -> str:
    """Run ``exo-gym ARGV`` and check the refusal: exit 2, no traceback, no ``internal error``, one
    error line naming every word of ``words`` (the only line on stderr with ``whole_stderr``); with
    ``tmp``, no file under it changed and none written (``ignore_hidden``: but dot files), nor any
    folder either with ``no_new_paths``.  Returns the error line."""
    before = _files(tmp) if tmp is not None else {}
    paths = set(tmp.rglob("*")) if tmp is not None else set()
    rc = main(argv)
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err and "Traceback" not in cap.out
    assert "internal error" not in cap.err, cap.err
    assert rc == 2, f"exit {rc}, stderr:\n{cap.err}"
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith(f"exo-gym {argv[0]}: error: ")]
    assert len(errors) == 1, f"expected one error line, got:\n{cap.err}"
    if whole_stderr:
        assert lines == errors, cap.err
    for w in words:
        assert w.lower() in errors[0].lower(), f"{w!r} not named in: {errors[0]}"
    if tmp is not None:
        after = _files(tmp)
        assert all(after.get(p) == v for p, v in before.items()), "an existing file was modified"
        new = [p for p in after if p not in before and not (ignore_hidden and p.name.startswith("."))]
        assert not new, f"files written by a refused command: {new}"
        if no_new_paths:
            made = set(tmp.rglob("*")) - paths
            assert not made, f"made by a refused command: {sorted(map(str, made))}"
    return errors[0]
