"""The tables of the results pages, written as Markdown from the JSON the commands wrote.

Each :class:`Table` names the JSON files it reads (paths under ``docs/results/``) and the
formatters its numbers use; ``tests/benchmarks/test_results.py`` checks that every number in a
written table is one of those files' values put through one of those formatters. Numbers that no
command writes but a table shows (the paper's published values; a reduction "x vs SMC") go to a
``<table>.derived.json`` beside the table, each with the formula that made it, and the table names it.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from exo_gym.io import atomic_write_json, atomic_write_text

JOINTS = ("hip", "knee", "ankle")
NAMES = {"smc": "SMC", "stsmc": "ST-SMC", "smc_irc": "SMC + IRC"}


def g4(x: float) -> str:
    """Four significant digits, as the commands print."""
    return f"{x:.4g}"


def f4(x: float) -> str:
    return f"{x:.4f}"


def f3(x: float) -> str:
    return f"{x:.3f}"


def c1(x: float) -> str:
    """Thousands separated, one decimal (CI in Nm)."""
    return f"{x:,.1f}"


def c0(x: float) -> str:
    return f"{x:,.0f}"


def f2(x: float) -> str:
    return f"{x:.2f}"


def pct(x: float) -> str:
    """A percentage with one decimal, e.g. ``98.9 %``."""
    return f"{x:.1f} %"


def spct(x: float) -> str:
    """A signed change with three significant digits, e.g. ``-61.2 %``."""
    return f"{x:+.3g} %"


def gnum(x: float) -> str:
    return f"{x:g}"


class Derived:
    """The numbers a table shows that no command wrote, recorded with their formula."""

    def __init__(self) -> None:
        self.values: dict[str, Any] = {}

    def put(self, key: str, formula: str, value: Any) -> Any:
        self.values[key] = {"formula": formula, "value": value}
        return value


Rows = list[list[str]]


@dataclass(frozen=True)
class Table:
    """One generated table.

    Attributes
    ----------
    name : str
        ``docs/results/<section>/<name>.md``.
    sources : tuple of str
        The JSON files it reads, relative to ``docs/results/`` (its ``.derived.json`` is added).
    header : tuple of str
        The column headers.
    labels : int
        Leading columns that name the row (controller, joint, case); the test does not read numbers in them.
    build : callable
        ``build(data, derived) -> rows``: ``data`` maps each source to its loaded JSON.
    formats : tuple of callable
        Every formatter a number of the table goes through.
    """

    name: str
    sources: tuple[str, ...]
    header: tuple[str, ...]
    labels: int
    build: Callable[[dict[str, Any], Derived], Rows]
    formats: tuple[Callable[[float], str], ...]


def _red(base: float, x: float) -> float:
    return 100.0 * (1.0 - x / base)


# ---- the paper's comparison -------------------------------------------------------------------


def _table5(data: dict, d: Derived) -> Rows:
    from exo_gym.analysis.comparison import PAPER_TABLE5

    cmp = data["compare/comparison.json"]
    rows = []
    for j, joint in enumerate(JOINTS):
        for c, name in NAMES.items():
            row = [joint.capitalize(), name]
            for ref in ("fourier", "sine"):
                paper = d.put(
                    f"paper_table5.{ref}.{c}.{joint}", "Hamza et al. 2026, Table 5", PAPER_TABLE5[ref][c][j]
                )
                row += [f4(cmp[ref][c]["rmse_deg"][j]), f4(paper)]
            rows.append(row)
    return rows


def _table6(data: dict, d: Derived) -> Rows:
    from exo_gym.analysis.comparison import PAPER_TABLE6

    res = data["compare/comparison.json"]["fourier"]
    rows = []
    for j, joint in enumerate(JOINTS):
        for c, name in NAMES.items():
            ci, en = res[c]["chattering_index"][j], res[c]["control_energy"][j]
            pci, pen = PAPER_TABLE6[c][0][j], PAPER_TABLE6[c][1][j]
            d.put(f"paper_table6.{c}.{joint}", "Hamza et al. 2026, Table 6 (CI, EN)", [pci, pen])
            reds = ["-"] * 4
            if c != "smc":
                f = "100 (1 - x / x_SMC), same joint"
                reds = [
                    pct(d.put(f"ci_red.{c}.{joint}", f, _red(res["smc"]["chattering_index"][j], ci))),
                    pct(d.put(f"ci_red_paper.{c}.{joint}", f, _red(PAPER_TABLE6["smc"][0][j], pci))),
                    pct(d.put(f"en_red.{c}.{joint}", f, _red(res["smc"]["control_energy"][j], en))),
                    pct(d.put(f"en_red_paper.{c}.{joint}", f, _red(PAPER_TABLE6["smc"][1][j], pen))),
                ]
            rows.append(
                [
                    joint.capitalize(),
                    name,
                    c1(ci),
                    c1(pci),
                    reds[0],
                    reds[1],
                    f2(en),
                    f2(pen),
                    reds[2],
                    reds[3],
                ]
            )
    return rows


def _beyond(data: dict, d: Derived) -> Rows:
    res = data["compare/comparison.json"]["fourier"]
    return [
        [
            joint.capitalize(),
            name,
            c1(res[c]["ci_per_s"][j]),
            f3(res[c]["hf_share"][j]),
            f4(res[c]["s_p2p"][j]),
        ]
        for j, joint in enumerate(JOINTS)
        for c, name in NAMES.items()
    ]


def _sensitivity(data: dict, d: Derived) -> Rows:
    sens = data["compare/sensitivity.json"]["controllers"]
    return [
        [
            joint.capitalize(),
            name,
            f4(sens[c]["rmse_mean"][j]),
            f4(sens[c]["rmse_std"][j]),
            c1(sens[c]["ci_mean"][j]),
            c1(sens[c]["ci_std"][j]),
        ]
        for j, joint in enumerate(JOINTS)
        for c, name in NAMES.items()
    ]


def _euler(data: dict, d: Derived) -> Rows:
    rows = []
    for method, src in (
        ("zoh (exact)", "compare/comparison.json"),
        ("euler (the paper's)", "compare/comparison-euler.json"),
    ):
        r = data[src]["fourier"]["smc_irc"]
        rows.append(
            [
                method,
                " / ".join(f4(v) for v in r["rmse_deg"]),
                " / ".join(c1(v) for v in r["chattering_index"]),
            ]
        )
    return rows


# ---- measured gait ------------------------------------------------------------------------------

_GAIT_ROWS = (
    ("fourier (Table 4), 2 s", "compare/comparison.json", "fourier"),
    ("fourier (Table 4), 1.1396 s", "gait/fourier-1.1396s.json", "fourier"),
    ("winter, 1.1396 s", "gait/winter.json", "winter"),
    *(
        (f"schwartz:{s}, 1.1396 s", "gait/schwartz.json", f"schwartz:{s}")
        for s in ("very-slow", "slow", "free", "fast", "very-fast")
    ),
    ("opensim-subject01, 2.5 s episode", "gait/opensim-subject01.json", "opensim-subject01"),
)


def _gait(data: dict, d: Derived) -> Rows:
    rows = []
    for label, src, ref in _GAIT_ROWS:
        r = data[src][ref]
        red = [
            d.put(
                f"ci_red.{label}.{joint}",
                "100 (1 - CI_SMC+IRC / CI_SMC), same joint",
                _red(r["smc"]["chattering_index"][j], r["smc_irc"]["chattering_index"][j]),
            )
            for j, joint in enumerate(JOINTS)
        ]
        rows.append(
            [
                label,
                *(" / ".join(f3(v) for v in r[c]["rmse_deg"]) for c in NAMES),
                *(" / ".join(c0(v) for v in r[c]["ci_per_s"]) for c in ("smc", "smc_irc")),
                " / ".join(pct(v) for v in red),
            ]
        )
    return rows


# ---- robustness ---------------------------------------------------------------------------------


def _realistic(data: dict, d: Derived) -> Rows:
    res = data["robustness/realistic.json"]
    rows = []
    for c, r in res["controllers"].items():
        st, x = r["stats"], r["mean_over_nominal"]
        for j, joint in enumerate(JOINTS):
            rows.append(
                [
                    c,
                    joint,
                    g4(r["nominal"]["rmse_deg"][j]),
                    g4(st["rmse_deg"]["mean"][j]),
                    g4(x["rmse_deg"][j]),
                    g4(st["rmse_deg"]["cvar90"][j]),
                    g4(r["nominal"]["chattering_index"][j]),
                    g4(st["chattering_index"]["mean"][j]),
                    g4(x["chattering_index"][j]),
                    g4(r["nominal"]["control_energy"][j]),
                    g4(st["control_energy"]["mean"][j]),
                    f"{r['failed']}/{r['episodes']}",
                ]
            )
    return rows


_STRESS = ("robustness/stress.json", "robustness/stress-20hz.json", "robustness/stress-9.5hz.json")


def _stress(data: dict, d: Derived) -> Rows:
    rows = []
    for c in NAMES:
        cells = []
        for src in _STRESS:
            r = data[src]["controllers"][c]
            lo, hi = r["failure_rate_ci95"]
            cell = f"{r['failed']}/{r['episodes']} [{f2(lo)}, {f2(hi)}]"
            if r["failed"]:
                cell += f", {g4(r['fail_time_median'])} s"
            cells.append(cell)
        rows.append([c, *cells])
    return rows


# ---- tuning -------------------------------------------------------------------------------------


def _metrics_row(label: str, m: dict) -> list[str]:
    return [
        label,
        *(g4(v) for v in m["rmse_deg"]),
        *(g4(v) for v in m["chattering_index"]),
        f2(m["failure_rate"]),
    ]


def _tune_rows(src: str) -> Callable[[dict, Derived], Rows]:
    def build(data: dict, d: Derived) -> Rows:
        r = data[src]
        rows = [
            _metrics_row("Table 3, tuning set", r["table3_metrics"]),
            _metrics_row("tuned, tuning set", r["metrics"]),
        ]
        for case in r["held_out"]["cases"].values():
            rows += [
                _metrics_row(f"Table 3, {case['description']}", case["table3"]),
                _metrics_row(f"tuned, {case['description']}", case["tuned"]),
            ]
        return rows

    return build


def _gains_text(gains: dict, free: list[str]) -> str:
    out = []
    for k in dict.fromkeys(f.split("[")[0] for f in free):  # "lam[hip]" -> "lam", once
        v = gains[k]
        out.append(f"{k} = " + ("/".join(g4(x) for x in v) if isinstance(v, list) else g4(v)))
    return ", ".join(out)


_NOMINAL_TUNES = (
    ("SMC + IRC, wn, zeta, nominal (DE)", "tuning/wn_zeta.json"),
    ("SMC + IRC, wn, zeta, nominal (grid)", "tuning/wn_zeta-grid.json"),
)
_REALISTIC_TUNES = (
    ("SMC, all shared, realistic, 4 seeds", "tuning/realistic-smc.json"),
    ("ST-SMC, all shared, realistic, 4 seeds", "tuning/realistic-stsmc.json"),
    ("SMC + IRC, 5 shared, realistic, 4 seeds", "tuning/realistic-smc_irc.json"),
)
_ALL_GAINS_TUNE = (("SMC + IRC, 15 per joint, realistic, 16 seeds", "tuning/realistic-all.json"),)
_TUNE_KINDS = (
    ("nominal", _NOMINAL_TUNES),
    ("realistic", _REALISTIC_TUNES),
    ("realistic-all", _ALL_GAINS_TUNE),
)


def _tunes_of(runs: tuple[tuple[str, str], ...]) -> Callable[[dict, Derived], Rows]:
    """One row per tune run: feasible, episodes, gains, objective of Table 3 and of the tuned gains."""

    def build(data: dict, d: Derived) -> Rows:
        return [
            [
                label,
                "yes" if data[src]["feasible"] else "no",
                str(data[src]["evaluations"]),
                _gains_text(data[src]["gains"], data[src]["free"]),
                g4(data[src]["objective"]["table3_value"]),
                g4(data[src]["objective"]["value"]),
            ]
            for label, src in runs
        ]

    return build


def _held_out_of(runs: tuple[tuple[str, str], ...]) -> Callable[[dict, Derived], Rows]:
    """One row per tune run and held-out case: the changes vs Table 3 and whether the bounds hold."""

    def build(data: dict, d: Derived) -> Rows:
        rows = []
        for label, src in runs:
            for case in data[src]["held_out"]["cases"].values():
                ch = case["change_vs_table3"]
                met = [("yes" if case[k]["meets_constraints"] else "**NO**") for k in ("tuned", "table3")]
                rows.append(
                    [
                        label,
                        case["description"],
                        spct(ch["ci_total_pct"]),
                        " / ".join(spct(v) for v in ch["rmse_pct"]),
                        ", ".join(met),
                    ]
                )
        return rows

    return build


_TUNE_HEADER = ("tune", "feasible", "episodes", "tuned gains", "objective, Table 3", "objective, tuned")
_HELD_HEADER = (
    "tune",
    "held out on",
    "CI total, tuned vs Table 3",
    "RMSE hip / knee / ankle, tuned vs Table 3",
    "bound met (tuned, Table 3)",
)


def _front(src: str, controller: str) -> Callable[[dict, Derived], Rows]:
    def build(data: dict, d: Derived) -> Rows:
        r = data[src]["controllers"][controller]
        t3 = r["table3"]
        rows = [
            [
                "Table 3",
                "-",
                g4(t3["ci_total"]),
                g4(t3["rmse_max_deg"]),
                "/".join(g4(v) for v in t3["rmse_deg"]),
                "-",
            ]
        ]
        for p in r["points"]:
            label = g4(p["eps_deg"]) + (" (Table 3's RMSE)" if p["kind"] != "sweep" else "")
            rows.append(
                [
                    label,
                    "yes" if p["feasible"] else "no",
                    g4(p["ci_total"]),
                    g4(p["rmse_max_deg"]),
                    "/".join(g4(v) for v in p["rmse_deg"]),
                    "yes" if p.get("non_dominated") else "",
                ]
            )
        return rows

    return build


def _change(case: dict) -> str:
    ch = case["change_vs_table3"]
    return f"{spct(ch['ci_total_pct'])}; " + " / ".join(spct(v) for v in ch["rmse_pct"])


def _iso(data: dict, d: Derived) -> Rows:
    rows = []
    for c, r in data["tuning/pareto-all.json"]["controllers"].items():
        iso = next(p for p in r["points"] if p["kind"] == "iso_table3")
        cases = r["iso_table3"]["held_out"]["cases"]
        rows.append(
            [
                NAMES.get(c, c),
                f"{g4(r['table3']['ci_total'])} Nm, {g4(r['table3']['rmse_max_deg'])} deg",
                f"{g4(iso['ci_total'])} Nm, {g4(iso['rmse_max_deg'])} deg",
                *(_change(case) for case in cases.values()),
            ]
        )
    return rows


TABLES: dict[str, tuple[Table, ...]] = {
    "compare": (
        Table(
            "table5",
            ("compare/comparison.json",),
            (
                "Joint",
                "Controller",
                "Fourier measured (deg)",
                "Fourier paper (deg)",
                "Sine measured (deg)",
                "Sine paper (deg)",
            ),
            2,
            _table5,
            (f4,),
        ),
        Table(
            "table6",
            ("compare/comparison.json",),
            (
                "Joint",
                "Controller",
                "CI measured (Nm)",
                "CI paper (Nm)",
                "CI red. measured",
                "CI red. paper",
                "EN measured (Nm s)",
                "EN paper (Nm s)",
                "EN red. measured",
                "EN red. paper",
            ),
            2,
            _table6,
            (c1, f2, pct),
        ),
        Table(
            "beyond",
            ("compare/comparison.json",),
            ("Joint", "Controller", "CI/s (Nm/s)", "HF share >25 Hz", "s peak-to-peak, last 1 s (rad/s)"),
            2,
            _beyond,
            (c1, f3, f4),
        ),
        Table(
            "sensitivity",
            ("compare/sensitivity.json",),
            ("Joint", "Controller", "RMSE mean (deg)", "RMSE std (deg)", "CI mean (Nm)", "CI std (Nm)"),
            2,
            _sensitivity,
            (f4, c1),
        ),
        Table(
            "euler",
            ("compare/comparison.json", "compare/comparison-euler.json"),
            (
                "SMC + IRC, Fourier, filter update",
                "RMSE hip / knee / ankle (deg)",
                "CI hip / knee / ankle (Nm)",
            ),
            1,
            _euler,
            (f4, c1),
        ),
    ),
    "gait": (
        Table(
            "gait",
            (
                "compare/comparison.json",
                "gait/fourier-1.1396s.json",
                "gait/winter.json",
                "gait/schwartz.json",
                "gait/opensim-subject01.json",
            ),
            (
                "reference, stride",
                "RMSE SMC (deg)",
                "RMSE ST-SMC (deg)",
                "RMSE SMC + IRC (deg)",
                "CI/s SMC (Nm/s)",
                "CI/s SMC + IRC (Nm/s)",
                "CI reduction SMC + IRC vs SMC",
            ),
            1,
            _gait,
            (f3, c0, pct),
        ),
    ),
    "robustness": (
        Table(
            "realistic",
            ("robustness/realistic.json",),
            (
                "controller",
                "joint",
                "RMSE nominal (deg)",
                "RMSE mean (deg)",
                "RMSE x",
                "RMSE CVaR90 (deg)",
                "CI nominal (Nm)",
                "CI mean (Nm)",
                "CI x",
                "EN nominal (Nm s)",
                "EN mean (Nm s)",
                "failed",
            ),
            2,
            _realistic,
            (g4,),
        ),
        Table(
            "stress",
            _STRESS,
            (
                "controller",
                "`stress` (23 Hz)",
                "`stress-20hz.json`",
                "`stress-9.5hz.json` (the paper's IRC wn = 60 rad/s)",
            ),
            1,
            _stress,
            (g4, f2),
        ),
    ),
    "tuning": (
        *(
            Table(f"tunes-{kind}", tuple(src for _, src in runs), _TUNE_HEADER, 1, _tunes_of(runs), (g4,))
            for kind, runs in _TUNE_KINDS
        ),
        *(
            Table(
                f"held-out-{kind}",
                tuple(src for _, src in runs),
                _HELD_HEADER,
                2,
                _held_out_of(runs),
                (spct,),
            )
            for kind, runs in _TUNE_KINDS
        ),
        *(
            Table(
                f"metrics-{Path(src).stem}",
                (src,),
                (
                    "gains, seeds",
                    "RMSE hip (deg)",
                    "RMSE knee",
                    "RMSE ankle",
                    "CI hip (Nm)",
                    "CI knee",
                    "CI ankle",
                    "failure rate",
                ),
                1,
                _tune_rows(src),
                (g4, f2),
            )
            for src in ("tuning/wn_zeta.json", "tuning/realistic-all.json")
        ),
        Table(
            "pareto-wn_zeta",
            ("tuning/pareto-wn_zeta.json",),
            (
                "eps (deg)",
                "feasible",
                "CI total (Nm)",
                "max RMSE (deg)",
                "RMSE hip/knee/ankle (deg)",
                "on front",
            ),
            1,
            _front("tuning/pareto-wn_zeta.json", "smc_irc"),
            (g4,),
        ),
        Table(
            "pareto-all",
            ("tuning/pareto-all.json",),
            (
                "controller",
                "Table 3: CI total, max RMSE",
                "least CI at Table 3's RMSE: CI total, max RMSE",
                "held out, gait 1.2 s: CI; RMSE hip/knee/ankle vs Table 3",
                "held out, sine: CI; RMSE vs Table 3",
            ),
            1,
            _iso,
            (g4, spct),
        ),
        *(
            Table(
                f"pareto-all-{c}",
                ("tuning/pareto-all.json",),
                (
                    "eps (deg)",
                    "feasible",
                    "CI total (Nm)",
                    "max RMSE (deg)",
                    "RMSE hip/knee/ankle (deg)",
                    "on front",
                ),
                1,
                _front("tuning/pareto-all.json", c),
                (g4,),
            )
            for c in NAMES
        ),
    ),
    "ppo": (
        Table(
            "baselines",
            ("ppo/tune-j-nominal.json", "ppo/tune-j-realistic.json"),
            ("tune", "feasible", "episodes", "tuned gains", "J, Table 3", "J, tuned"),
            1,
            _tunes_of(
                (
                    ("J, wn, zeta, nominal", "ppo/tune-j-nominal.json"),
                    ("J, 5 shared, realistic, 16 seeds", "ppo/tune-j-realistic.json"),
                )
            ),
            (g4,),
        ),
    ),
}


def markdown_table(header: tuple[str, ...], rows: Rows) -> str:
    """A GitHub-flavoured Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows]) + "\n"


def _stamp(table: Table, out: Path) -> str:
    """Which commit and which commands the table's JSON came from (the sections' ``commands.json``)."""
    commits, commands = set(), []
    for src in table.sources:
        rec = json.loads((out / Path(src).parent / "commands.json").read_text())
        for c in rec["commands"].values():
            if Path(src).name in c["kept"] and c["command"] not in commands:
                commands.append(c["command"])
                commits.add(c["commit"])
    cmds = "; ".join(f"`{c}`" for c in commands)
    sources = ", ".join(f"`docs/results/{s}`" for s in table.sources)
    return (
        f"*Generated by `python benchmarks/results.py` from {sources}, written at commit "
        f"{', '.join(sorted(commits))} by {cmds}.*\n\n"
    )


NOT_REGENERATED = "Not regenerated at the current code"


def _not_regenerated(table: Table, missing: list[str]) -> str:
    """What a table's file says while the JSON of one of its commands is missing."""
    from benchmarks.results_sections import SECTIONS

    names = {Path(m).name for m in missing}
    commands = [
        f"`{c.shown('full', f'runs/results/{s.name}')}`"
        for s in SECTIONS
        for c in s.commands
        if names & {dst for _, dst in c.keep}
    ]
    return (
        f'!!! warning "{NOT_REGENERATED}"\n    This table\'s command has not been run at the current code '
        f"by `python benchmarks/results.py --size full`: {'; '.join(commands)} (it writes "
        f"{', '.join(f'`docs/results/{m}`' for m in missing)}).\n"
    )


def write_tables(section, out: Path) -> list[Path]:
    """Write the section's tables (and their ``.derived.json``) under ``out/<section>/``; a table
    whose JSON is missing says so, with the command that would write it, instead."""
    written = []
    folder = out / section.name
    for table in TABLES.get(section.name, ()):
        missing = [src for src in table.sources if not (out / src).is_file()]
        if missing:
            atomic_write_text(folder / f"{table.name}.md", _not_regenerated(table, missing))
            written.append(folder / f"{table.name}.md")
            continue
        data = {src: json.loads((out / src).read_text()) for src in table.sources}
        derived = Derived()
        rows = table.build(data, derived)
        if derived.values:
            atomic_write_json(folder / f"{table.name}.derived.json", derived.values)
        atomic_write_text(
            folder / f"{table.name}.md", _stamp(table, out) + markdown_table(table.header, rows)
        )
        written.append(folder / f"{table.name}.md")
    return written
