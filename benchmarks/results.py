"""Regenerate the published results: ``python benchmarks/results.py --size full|ci``.

Each *section* of the results pages (:data:`benchmarks.results_sections.SECTIONS`) names the
``exo-gym`` commands behind it, the JSON files of theirs it keeps and the Markdown tables it writes
from that JSON. This script runs the commands (into ``--runs``, default ``runs/results``), copies
the JSON they wrote to ``--out``/<section>/ (default ``docs/results``) with a ``commands.json``
recording each exact command and the commit it ran at, then writes each table to
``--out``/<section>/<table>.md, stamped with that commit and those commands. ``docs/results.md``
includes the tables (``--8<--``), so the page shows what the JSON holds and nothing else.

``--size ci`` runs every command at a tiny size (short episodes, few episodes, small budgets) into a
scratch folder: the tables have the page's shape, not its numbers (the test
``tests/benchmarks/test_results.py`` compares the shapes). ``--tables-only`` runs nothing and
rewrites the tables from the JSON already kept. Sections whose commands do not fit a session (PPO
runs of millions of steps) are listed with their commands by ``--list`` and marked on the page as
not regenerated at the current code.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make ``benchmarks`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.results_sections import SECTIONS, Section  # noqa: E402
from benchmarks.results_tables import write_tables  # noqa: E402
from exo_gym.io import atomic_write_json  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


#: the code every ``exo-gym`` command imports; a command run by a module of ``benchmarks/`` adds its file
CODE = ("exo_gym", "tuning", "agents", "pyproject.toml")


def _code_of(command: str) -> tuple[str, ...]:
    """The code a recorded command ran: :data:`CODE`, and its module's file if it is ``python -m ...``."""
    if command.startswith("python -m "):
        return (*CODE, command.split()[2].replace(".", "/") + ".py")
    return CODE


def commit() -> str:
    """The checkout's short commit, with ``-dirty`` when the code the commands run (:data:`CODE`, the
    ``benchmarks/`` helpers included) differs from it; the results this script writes under ``docs/``
    do not count, or every run after the first would be dirty."""
    head = (
        subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=False
        ).stdout.strip()
        or "unknown"
    )
    dirty = subprocess.run(
        ["git", "status", "--porcelain", "--", *CODE, "benchmarks"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
    ).stdout.strip()
    return head + ("-dirty" if dirty else "")


def _relative(path: Path) -> str:
    """``path`` relative to the checkout when it is inside it (how the page names run folders)."""
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


def _record(folder: Path, name: str, entry: dict) -> None:
    """Add one command's entry to ``folder/commands.json``, keeping the others' (several runs of the
    script may fill one section, e.g. its long commands in parallel with ``--commands``)."""
    path = folder / "commands.json"
    record = json.loads(path.read_text()) if path.is_file() else {"section": folder.name, "commands": {}}
    record["commands"][name] = entry
    atomic_write_json(path, record)


def _run_section(
    section: Section, size: str, runs: Path, out: Path, quiet: bool, at: str, only: list[str] | None = None
) -> None:
    """Run a section's commands (those named in ``only``, if given), copy their JSON to
    ``out/<section>/`` and record each command with the commit and size it ran at."""
    folder = out / section.name
    folder.mkdir(parents=True, exist_ok=True)
    work = runs / section.name
    work.mkdir(parents=True, exist_ok=True)
    for cmd in section.commands:
        if only is not None and cmd.name not in only:
            continue
        argv = cmd.argv_for(size, work)
        if cmd.prepare is not None:
            cmd.prepare(work)
        shown = cmd.shown(size, _relative(work))
        if not quiet:
            print(f"[{section.name}] {shown}", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", cmd.module, *argv],
            cwd=ROOT,
            check=True,
            stdout=subprocess.DEVNULL,
            env={**os.environ, "EXO_GYM_NO_PROGRESS": "1"},
        )
        wall = time.perf_counter() - t0
        for src, dst in cmd.keep:
            target = folder / dst
            shutil.copyfile(work / cmd.name / src, target.with_suffix(target.suffix + ".tmp"))
            os.replace(target.with_suffix(target.suffix + ".tmp"), target)
        _record(
            folder,
            cmd.name,
            {
                "command": shown,
                "commit": at,
                "size": size,
                "wall_s": round(wall, 1),
                "kept": [dst for _, dst in cmd.keep],
            },
        )


def stale(out: Path) -> list[str]:
    """The kept JSON files written at a commit whose code differs from the checkout's HEAD (or from a
    dirty tree), as ``section/file: why`` lines; empty when every one is at the current code."""
    found = []
    for path in sorted(out.glob("*/commands.json")):
        for entry in json.loads(path.read_text())["commands"].values():
            at = entry["commit"]
            if at.endswith("-dirty"):
                why = f"written from a tree with uncommitted changes at {at}"
            else:
                diff = subprocess.run(
                    ["git", "diff", "--quiet", at, "HEAD", "--", *CODE],
                    cwd=ROOT,
                    capture_output=True,
                    check=False,
                )
                if diff.returncode == 0:
                    continue
                why = f"the code changed since {at}" if diff.returncode == 1 else f"unknown commit {at}"
            found += [f"{path.parent.name}/{k}: {why} (`{entry['command']}`)" for k in entry["kept"]]
    return found


def _list(sections: list[Section]) -> None:
    for s in sections:
        state = "regenerated" if s.regenerated else "NOT regenerated by this script (too long)"
        print(f"{s.name}: {s.title} [{state}]")
        for cmd in s.commands:
            print(f"    {cmd.name}: {cmd.shown('full', f'runs/results/{s.name}')}")
        for cmd in s.manual:
            print(f"    not run here: {cmd.shown('full')}")


class _Refused(Exception):
    """A bad option: one line on stderr, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, no usage block (as exo-gym's commands)
        raise _Refused(message)


def main(argv: list[str] | None = None) -> int:
    """The command line; returns the exit status (2 for a refused option, 1 for a failed command)."""
    try:
        return _main(argv)
    except _Refused as exc:
        print(f"results.py: {exc}", file=sys.stderr)
        return 2
    except subprocess.CalledProcessError as exc:
        print(
            f"results.py: a command failed (exit {exc.returncode}): {' '.join(exc.cmd[2:])}", file=sys.stderr
        )
        return 1


def _main(argv: list[str] | None) -> int:
    p = _Parser(prog="python benchmarks/results.py", description=__doc__.splitlines()[0])
    p.add_argument(
        "--size",
        choices=["full", "ci"],
        default="full",
        help="full: the published sizes; ci: tiny episodes, the tables' shape only (default full)",
    )
    p.add_argument(
        "--only",
        default=None,
        metavar="SECTION[,SECTION]",
        help=f"sections to run, of {', '.join(s.name for s in SECTIONS)} (default all)",
    )
    p.add_argument(
        "--out",
        default=None,
        metavar="DIR",
        help="where the JSON and tables go (default docs/results for full, runs/results-ci for ci)",
    )
    p.add_argument(
        "--runs",
        default=None,
        metavar="DIR",
        help="where the commands write their folders (default runs/results[-ci])",
    )
    p.add_argument(
        "--commands",
        default=None,
        metavar="NAME[,NAME]",
        help="run only these commands of the chosen sections (--list names them)",
    )
    p.add_argument(
        "--tables-only", action="store_true", help="run nothing: rewrite the tables from the kept JSON"
    )
    p.add_argument("--list", action="store_true", help="list the sections and their commands, run nothing")
    p.add_argument(
        "--check",
        action="store_true",
        help="run nothing: list the kept JSON written at other code than HEAD's (exit 1 if any)",
    )
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    args = p.parse_args(argv)
    names = [s.name for s in SECTIONS]
    chosen = names if args.only is None else [n.strip() for n in args.only.split(",")]
    unknown = [n for n in chosen if n not in names]
    if unknown:
        p.error(f"--only: unknown section {unknown[0]!r}; allowed: {', '.join(names)}")
    only = None if args.commands is None else [n.strip() for n in args.commands.split(",")]
    known = {c.name for s in SECTIONS if s.name in chosen for c in s.commands}
    if only is not None and not set(only) <= known:
        bad = sorted(set(only) - known)[0]
        p.error(
            f"--commands: {bad!r} is no command of {', '.join(chosen)}; allowed: {', '.join(sorted(known))}"
        )
    if args.tables_only and args.list:
        p.error("--tables-only and --list: pass one")
    sections = [s for s in SECTIONS if s.name in chosen]
    if args.check:
        lines = stale(Path(args.out) if args.out else ROOT / "docs/results")
        print("\n".join(lines) if lines else "every kept JSON was written at the current code")
        return 1 if lines else 0
    if args.list:
        _list(sections)
        return 0
    suffix = "" if args.size == "full" else "-ci"
    out = (
        Path(args.out) if args.out else ROOT / ("docs/results" if args.size == "full" else "runs/results-ci")
    )
    runs = Path(args.runs) if args.runs else ROOT / f"runs/results{suffix}"
    at = commit()  # once: the code every command below imports is the checkout's at the start
    for s in sections:
        if s.regenerated and not args.tables_only:
            _run_section(s, args.size, runs, out, args.quiet, at, only)
        for path in write_tables(s, out):
            if not args.quiet:
                print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
