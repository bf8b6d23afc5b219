"""``benchmarks/results.py``: every number of the generated tables is in the JSON they name, the
results page includes every table, and a ``--size ci`` run writes tables of the page's shape."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from benchmarks import results
from benchmarks.results_sections import SECTIONS
from benchmarks.results_tables import TABLES

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs" / "results"
PAGE = ROOT / "docs" / "results.md"

# a number as the tables print it: optional sign, thousands separators, decimals, exponent
NUMBER = re.compile(r"[-+]?(?:\d{1,3}(?:,\d{3})+|\d+)(?:\.\d+)?(?:e[-+]?\d+)?")


def _tables(regenerated: bool = True):
    """The tables whose file holds a table (``regenerated``), or else the note that it was not."""
    out = []
    for section, tables in TABLES.items():
        for t in tables:
            note = (DOCS / section / f"{t.name}.md").read_text().startswith("!!! warning")
            if note != regenerated:
                out.append((section, t))
    return out


def parse_table(path: Path) -> tuple[list[str], list[list[str]], str]:
    """The header, the rows (cells stripped) and the stamp line of a generated table."""
    lines = path.read_text().splitlines()
    body = [ln for ln in lines if ln.startswith("|")]
    cells = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in body]
    assert set(body[1].replace("|", "")) <= set("-:"), path  # the separator line
    return cells[0], cells[2:], lines[0]


def _leaves(obj) -> list[float]:
    if isinstance(obj, bool):
        return []
    if isinstance(obj, (int, float)):
        return [obj]
    if isinstance(obj, dict):
        return [x for v in obj.values() for x in _leaves(v)]
    if isinstance(obj, list):
        return [x for v in obj for x in _leaves(v)]
    return []


def _allowed(section: str, table) -> set[str]:
    """Every token the table's formatters make of the numbers in its JSON (and ``.derived.json``)."""
    files = [DOCS / s for s in table.sources]
    derived = DOCS / section / f"{table.name}.derived.json"
    if derived.is_file():
        files.append(derived)
    tokens = set()
    for f in files:
        for x in _leaves(json.loads(f.read_text())):
            texts = [fmt(x) for fmt in table.formats]
            if isinstance(x, int):
                texts.append(str(x))
            for t in texts:
                tokens.update(NUMBER.findall(t))
    return tokens


@pytest.mark.parametrize(("section", "table"), _tables(), ids=lambda v: getattr(v, "name", v))
def test_every_number_of_a_table_is_in_its_json(section, table):
    header, rows, _ = parse_table(DOCS / section / f"{table.name}.md")
    assert tuple(header) == table.header
    allowed = _allowed(section, table)
    checked = 0
    for row in rows:
        assert len(row) == len(header)
        for cell in row[table.labels :]:
            for token in NUMBER.findall(cell):
                assert token in allowed, (
                    f"{section}/{table.name}: {token!r} (in {cell!r}) is in none of {table.sources}"
                )
                checked += 1
    assert checked >= len(rows)  # a table of numbers, not of labels


def test_a_number_not_in_the_json_is_caught(tmp_path):
    """The check above can fail: a table edited by hand is refused."""
    section, table = "compare", TABLES["compare"][0]
    text = (DOCS / section / f"{table.name}.md").read_text()
    first = parse_table(DOCS / section / f"{table.name}.md")[1][0][2]
    edited = text.replace(f"| {first} |", "| 0.1234 |", 1)
    assert edited != text
    (tmp_path / "t.md").write_text(edited)
    _, rows, _ = parse_table(tmp_path / "t.md")
    assert "0.1234" not in _allowed(section, table) and rows[0][2] == "0.1234"


def test_every_table_is_stamped_with_its_commit_and_commands():
    """The stamp names each command that wrote a source, and the commit it ran at, at full size."""
    for section, table in _tables():
        stamp = parse_table(DOCS / section / f"{table.name}.md")[2]
        for src in table.sources:
            record = json.loads((DOCS / Path(src).parent / "commands.json").read_text())
            writers = [c for c in record["commands"].values() if Path(src).name in c["kept"]]
            assert writers, (table.name, src)
            for c in writers:
                assert c["size"] == "full" and f"`{c['command']}`" in stamp, (table.name, src)
                assert re.fullmatch(r"[0-9a-f]{7,}(-dirty)?", c["commit"]) and c["commit"] in stamp


def test_the_reductions_are_the_papers_definition():
    """Table 6's reductions, recomputed from the command's JSON: 100 (1 - x / x_SMC) per joint."""
    cmp = json.loads((DOCS / "compare" / "comparison.json").read_text())["fourier"]
    _, rows, _ = parse_table(DOCS / "compare" / "table6.md")
    names = {"SMC": "smc", "ST-SMC": "stsmc", "SMC + IRC": "smc_irc"}
    joints = ["Hip", "Knee", "Ankle"]
    for row in rows:
        c, j = names[row[1]], joints.index(row[0])
        if c == "smc":
            continue
        for col, key in ((4, "chattering_index"), (8, "control_energy")):
            want = 100 * (1 - cmp[c][key][j] / cmp["smc"][key][j])
            assert float(row[col].rstrip(" %")) == pytest.approx(want, abs=0.051)


def test_a_table_not_regenerated_names_its_command():
    """A table whose JSON is missing says so and names the command that would write it."""
    commands = {Path(dst).stem: c for s in SECTIONS for c in s.commands for _, dst in c.keep}
    for section, table in _tables(regenerated=False):
        text = (DOCS / section / f"{table.name}.md").read_text()
        assert "Not regenerated at the current code" in text
        missing = [src for src in table.sources if not (DOCS / src).is_file()]
        assert missing, table.name
        for src in missing:
            assert f"`{commands[Path(src).stem].shown('full', f'runs/results/{section}')}`" in text


def test_the_page_includes_every_table_and_marks_what_was_not_regenerated():
    page = PAGE.read_text()
    for section, table in _tables() + _tables(regenerated=False):
        assert f'--8<-- "docs/results/{section}/{table.name}.md"' in page, table.name
    for s in SECTIONS:
        if not s.regenerated:  # another page's section: the page says its numbers may be older
            assert f"]({s.name}.md)" in page and "not regenerated at the current code" in page
    blocks = page.split("!!! warning")[1:]  # a command this script does not run is named in a warning
    for cmd in next(s for s in SECTIONS if s.name == "ppo").manual:
        assert any(f"exo-gym {cmd.argv[0]} {cmd.argv[1]}" in b.split("\n\n#")[0] for b in blocks), cmd.name


def test_a_bad_option_is_refused_in_one_line(capsys):
    assert results.main(["--only", "nope"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--only" in err and "compare" in err
    assert results.main(["--size", "huge"]) == 2
    assert "--size" in capsys.readouterr().err


@pytest.mark.slow
def test_a_ci_run_writes_tables_of_the_pages_shape(tmp_path):
    """Every command at a tiny size (about a minute and a half on two cores): the same tables, the
    same headers, rows and columns as the published ones."""
    assert (
        results.main(
            [
                "--size",
                "ci",
                "--out",
                str(tmp_path / "out"),
                "--runs",
                str(tmp_path / "runs"),
                "--quiet",
                "--only",
                ",".join(s.name for s in SECTIONS if s.regenerated),
            ]
        )
        == 0
    )
    for section, table in _tables():  # the published ones: the same shape
        got_header, got_rows, stamp = parse_table(tmp_path / "out" / section / f"{table.name}.md")
        want_header, want_rows, _ = parse_table(DOCS / section / f"{table.name}.md")
        assert got_header == want_header, table.name
        assert len(got_rows) == len(want_rows), table.name
        assert all(len(r) == len(want_header) for r in got_rows), table.name
        assert "--duration 0.4" in stamp


def test_the_readme_findings_quote_the_results_page():
    """Each number of the README's findings (but the speed bullet, which says it is not regenerated)
    is one the results page's summary gives: the README cannot drift from the page."""
    readme = (ROOT / "README.md").read_text()
    findings = re.search(r"^## Headline findings$(.*?)(?=^## )", readme, re.M | re.S).group(1)
    bullets = [b for b in findings.split("\n- ")[1:] if "not regenerated by that script" not in b]
    summary = re.search(r"^## In short$(.*?)(?=^## )", PAGE.read_text(), re.M | re.S).group(1)
    allowed = set(NUMBER.findall(summary))
    quoted = [t for b in bullets for t in NUMBER.findall(b.split("([")[0])]
    assert len(quoted) >= 8
    assert [t for t in quoted if t not in allowed] == []


def test_check_finds_json_written_at_other_code(tmp_path):
    """``--check``: JSON recorded at HEAD is current; at the repository's first commit (other code) or
    from a dirty tree it is listed, with its command."""
    import subprocess

    head, root = (
        subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()[-1]
        for a in (["rev-parse", "--short", "HEAD"], ["rev-list", "--max-parents=0", "HEAD"])
    )
    (tmp_path / "s").mkdir()
    entries = {
        n: {"command": f"exo-gym {n}", "commit": c, "size": "full", "kept": [f"{n}.json"]}
        for n, c in (("now", head), ("old", root[:7]), ("dirty", f"{head}-dirty"))
    }
    (tmp_path / "s" / "commands.json").write_text(json.dumps({"section": "s", "commands": entries}))
    found = results.stale(tmp_path)
    assert [line.split(":")[0] for line in found] == ["s/old.json", "s/dirty.json"]
    assert "`exo-gym old`" in found[0] and "uncommitted" in found[1]
