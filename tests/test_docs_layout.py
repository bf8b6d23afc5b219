"""The layout on the docs' home page (docs/index.md, section "Layout") describes today's tree.

The section is a set of Markdown tables whose rows each start with one path in backticks,
relative to the repository root (a folder ends with ``/``).  Every ``.py`` file of the packages
``exo_gym/``, ``tuning/`` and ``agents/`` must have a row (a package's ``__init__.py`` is covered
by its folder's row), every folder holding modules must have one, and every path listed must exist.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
INDEX = ROOT / "docs" / "index.md"
PACKAGES = ("exo_gym", "tuning", "agents", "benchmarks")
SECTION = "## Layout"

_ROW = re.compile(r"^\|\s*`([^`]+)`\s*\|")


def layout_paths(markdown: str) -> list[str]:
    """The paths of the layout section's table rows, in page order.

    The section runs from the ``## Layout`` heading to the next heading of level 2; a row is a
    table line whose first cell is exactly one backticked path.
    """
    lines = markdown.splitlines()
    try:
        start = next(i for i, line in enumerate(lines) if line.strip() == SECTION)
    except StopIteration:
        raise ValueError(f"no {SECTION!r} section") from None
    paths = []
    for line in lines[start + 1:]:
        if line.startswith("## "):
            break
        m = _ROW.match(line)
        if m:
            paths.append(m.group(1).strip())
    return paths


def package_entries(root: Path, packages=PACKAGES) -> set[str]:
    """What the layout must list: every module (``.py`` file) of the packages and every folder that
    holds one, as root-relative paths (folders with a trailing ``/``); ``__init__.py`` is its
    folder's row."""
    want = set()
    for pkg in packages:
        base = root / pkg
        if not base.is_dir():
            continue
        for p in base.rglob("*.py"):
            if "__pycache__" in p.parts:
                continue
            rel = p.relative_to(root)
            want.add(f"{rel.parent.as_posix()}/")
            if p.name != "__init__.py":
                want.add(rel.as_posix())
    return want


def layout_problems(root: Path, markdown: str, packages=PACKAGES) -> list[str]:
    """Every disagreement between the layout section and the tree under ``root``, one line each."""
    listed = layout_paths(markdown)
    problems = [f"listed twice: {p}" for p in sorted({p for p in listed if listed.count(p) > 1})]
    for p in listed:
        target = root / p.rstrip("/")
        if p.endswith("/") and not target.is_dir():
            problems.append(f"listed but not a folder in the tree: {p}")
        elif not p.endswith("/") and not target.is_file():
            problems.append(f"listed but not a file in the tree: {p}")
    problems += [f"not in the layout: {p}" for p in sorted(package_entries(root, packages) - set(listed))]
    return problems


def test_the_layout_lists_every_module_and_nothing_else():
    problems = layout_problems(ROOT, INDEX.read_text(encoding="utf-8"))
    assert not problems, ("docs/index.md, section Layout, disagrees with the tree (one row per "
                          "module):\n" + "\n".join(problems))


# --- the checker itself, on a tree of its own ------------------------------------------------

_PAGE = """# Home

## Layout

| path | what it is |
|---|---|
| `pkg/` | the package |
| `pkg/a.py` | module a |
| `pkg/sub/` | a subpackage |
| `pkg/sub/b.py` | module b |
| `examples/` | examples |

Text with `pkg/c.py` outside a table row is not a row.

## Next section

| `pkg/not_in_layout.py` | after the section: ignored |
"""


def _tree(root: Path, files) -> None:
    for f in files:
        (root / f).parent.mkdir(parents=True, exist_ok=True)
        (root / f).write_text("")


def test_the_parser_reads_the_rows_of_the_section_only():
    assert layout_paths(_PAGE) == ["pkg/", "pkg/a.py", "pkg/sub/", "pkg/sub/b.py", "examples/"]


def test_a_matching_tree_passes(tmp_path):
    _tree(tmp_path, ["pkg/__init__.py", "pkg/a.py", "pkg/sub/__init__.py", "pkg/sub/b.py",
                     "pkg/__pycache__/a.py", "examples/x.py"])
    assert layout_problems(tmp_path, _PAGE, packages=("pkg",)) == []


def test_a_module_added_without_a_row_fails(tmp_path):
    _tree(tmp_path, ["pkg/__init__.py", "pkg/a.py", "pkg/sub/__init__.py", "pkg/sub/b.py", "examples/x.py",
                     "pkg/new.py", "pkg/newsub/__init__.py"])
    assert layout_problems(tmp_path, _PAGE, packages=("pkg",)) == [
        "not in the layout: pkg/new.py", "not in the layout: pkg/newsub/"]


def test_a_row_whose_module_moved_away_fails(tmp_path):
    _tree(tmp_path, ["pkg/__init__.py", "pkg/sub/__init__.py", "pkg/moved/b.py", "examples/x.py"])
    (tmp_path / "pkg" / "a.py").mkdir()          # a folder where the row says file
    assert layout_problems(tmp_path, _PAGE, packages=("pkg",)) == [
        "listed but not a file in the tree: pkg/a.py",
        "listed but not a file in the tree: pkg/sub/b.py",
        "not in the layout: pkg/moved/", "not in the layout: pkg/moved/b.py"]


def test_a_row_listed_twice_fails(tmp_path):
    _tree(tmp_path, ["pkg/__init__.py", "pkg/a.py", "pkg/sub/__init__.py", "pkg/sub/b.py", "examples/x.py"])
    page = _PAGE.replace("| `examples/` | examples |", "| `examples/` | examples |\n| `pkg/a.py` | again |")
    assert layout_problems(tmp_path, page, packages=("pkg",)) == ["listed twice: pkg/a.py"]
