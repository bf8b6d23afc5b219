"""The core commands: ``simulate``, ``compare`` and ``convergence``."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from exo_gym.cli.options import (
    add_gain_options,
    add_out_option,
    add_sim_options,
    distinct_outputs,
    finite_float,
    gains_from_args,
    output_file,
    print_json,
    run_dir,
    seed_int,
    sim_config_kwargs,
    to_json,
)
from exo_gym.control.registry import CONTROLLERS, PAPER_CONTROLLERS, controller_names
from exo_gym.io import atomic_write_json, atomic_write_text
from exo_gym.progress import bar


def add_arguments(name: str, p) -> None:
    if name == "simulate":
        p.add_argument("--controller", choices=list(CONTROLLERS), default="smc_irc",
                       help="sliding-mode controller (default smc_irc)")
        add_sim_options(p)
        add_gain_options(p)
        p.add_argument("--scenario", default="nominal",
                       help="disturbances: a preset (nominal, realistic, stress) or a scenario JSON file "
                            "(default nominal)")
        p.add_argument("--seed", type=seed_int, default=0,
                       help="seed of the scenario's random draws, an integer in [0, 2**63) (default 0)")
        p.add_argument("--initial-offset", type=finite_float, default=0.0, metavar="DEG",
                       help="initial q minus q_d(0), degrees, within +-90 (beyond the scenario's error "
                            "bound, 30 by default, the episode fails at once) (default 0)")
        p.add_argument("--json", action="store_true", help="print one JSON object")
        p.add_argument("--trace", default=None, metavar="FILE.csv",
                       help="write t, q_meas, dq_meas, tau of every control step (full precision) "
                            "and the settings to FILE.json (default: no trace)")
    elif name == "compare":
        p.add_argument("--reference", default="both",
                       help="reference(s) to compare on: both (fourier and sine), or comma-separated "
                            "fourier, sine, measured gaits (winter, schwartz:free, schwartz:* for the "
                            "five speeds, opensim-subject01) or CSV files (default both)")
        p.add_argument("--controllers", default="", metavar="LIST",
                       help="comma-separated controllers to run beside the paper's three, with their default "
                            "gains (any registered one, plug-ins too) (default: none)")
        add_sim_options(p, reference=False)
        add_out_option(p, "compare")
        p.add_argument("--no-figures", action="store_true", help="tables only")
        p.add_argument("--print", action="store_true", dest="print_tables",
                       help="print the Markdown tables on stdout even when it is not a terminal "
                            "(on a terminal they are printed unless --quiet)")
        p.add_argument("--quiet", action="store_true",
                       help="print only the paths written (what a pipe gets without --print)")
    elif name == "convergence":
        p.add_argument("--controller", choices=list(CONTROLLERS) + ["all"], default="all",
                       help="controller(s) to study; all: the paper's three (default all)")
        p.add_argument("--reference", default="fourier",
                       help="joint reference: fourier, sine or a CSV file (default fourier)")
        p.add_argument("--substeps", default="1,2,4,8,16",
                       help="comma-separated RK4 substeps per control period, the finest is the "
                            "reference (default 1,2,4,8,16)")
        p.add_argument("--json", action="store_true", help="print one JSON object")


def run(name: str, args) -> int:
    return {"simulate": _simulate, "compare": _compare, "convergence": _convergence}[name](args)


def _simulate(args) -> int:
    from exo_gym.sim.config import SimConfig

    gains = gains_from_args(args.controller, args)
    if args.trace is not None:
        output_file(args.trace, "--trace")
        output_file(str(Path(args.trace).with_suffix(".json")), "--trace")
        distinct_outputs(("--trace", Path(args.trace)),
                         ("--trace's settings file", Path(args.trace).with_suffix(".json")))
    try:
        cfg = SimConfig(controller=args.controller, scenario=args.scenario,
                        initial_offset_deg=args.initial_offset, **sim_config_kwargs(args))
    except ValueError as exc:
        if str(exc).startswith("initial_offset_deg"):
            raise ValueError(f"--initial-offset: {exc}") from None
        raise
    res = cfg.run(gains, seed=args.seed, record=args.trace is not None)
    d = res.to_dict()
    if args.trace is not None:
        _write_trace(args.trace, cfg, res, d)
    if args.json:
        print_json(d)
        return 0
    m = res.metrics
    ref = cfg.ref.describe().get("name", cfg.ref.name)     # a shipped gait by its name
    print(f"{args.controller} on {ref}, scenario {cfg.scenario.name}, {cfg.duration:g} s, "
          f"dt {cfg.dt:g} s, {cfg.substeps} substeps")
    print(f"gains: {to_json(d['gains'], indent=None)}")
    for label, key, fmt in (("RMSE (deg)", "rmse_deg", "{:.5f}"), ("CI (Nm)", "chattering_index", "{:.2f}"),
                            ("EN (Nm s)", "control_energy", "{:.3f}"), ("HF share", "hf_share", "{:.3f}")):
        print(f"  {label:<11} " + "  ".join(fmt.format(v) for v in d[key]) + "   (hip knee ankle)")
    if m.failed:
        print(f"  FAILED at t = {float(m.fail_time):.3f} s: {m.fail_reason}")
    return 0


def _write_trace(path, cfg, res, summary: dict) -> None:
    """``path``: one CSV row per control step, ``t, q_meas[3], dq_meas[3], tau[3]``, every number
    as ``repr`` (round-trips to the same double) and ``t = k * dt``; the settings beside it as JSON."""
    from pathlib import Path

    from exo_gym.physics.model import JOINTS

    path = Path(path)
    cols = ["t"] + [f"{sig}_{j}" for sig in ("q_meas", "dq_meas", "tau") for j in JOINTS]
    lines = [",".join(cols)]
    dt = cfg.dt
    for k in range(res.tau.shape[0]):
        vals = (k * dt, *res.q_meas[k].tolist(), *res.dq_meas[k].tolist(), *res.tau[k].tolist())
        lines.append(",".join(repr(float(v)) for v in vals))
    atomic_write_text(path, "\n".join(lines) + "\n")
    atomic_write_json(path.with_suffix(".json"), {
        "trace": path.name, "columns": cols, "rows": len(lines) - 1,
        "meaning": {"t": "k * dt (s), k = 0, 1, ...",
                    "q_meas": "joint angles the controller measured (rad): noisy and quantised with a "
                              "sensor channel, else the true q",
                    "dq_meas": "joint velocities the controller used (rad/s): the filtered finite-difference "
                               "estimate with a sensor channel, else the true dq",
                    "tau": "commanded torque (Nm) at step k: the controller's output clipped to "
                           "torque_limit (applied one step later when the scenario has a delay)"},
        "delay": bool(cfg.scenario.delay),
        "controller": cfg.controller, "gains": res.gains.to_dict(), "scenario": cfg.scenario.name,
        "seed": res.seed, "dt": dt, "torque_limit": list(cfg.scenario.torque_limit),
        "nominal": cfg.nominal_params.to_dict(), "settings": cfg.settings(),
        "metrics": {k: v for k, v in summary.items() if k not in ("gains", "settings")}})


def compare_references(args) -> list[str]:
    """The references of ``compare --reference`` (``both``: fourier and sine), each checked by
    building it for the episode's duration.

    Raises
    ------
    ValueError
        Naming ``--reference`` and what is wrong.
    """
    from exo_gym.physics.gait import expand_reference_set
    from exo_gym.physics.reference import make_reference

    spec = "fourier,sine" if args.reference == "both" else args.reference
    try:
        refs = list(dict.fromkeys(expand_reference_set(spec)))
        for r in refs:
            make_reference(r, gait_period=args.gait_period).check_duration(args.duration)
    except ValueError as exc:
        raise ValueError(f"--reference: {exc}") from None
    return refs


def _compare(args) -> int:
    from exo_gym.analysis.comparison import (
        comparison_csv,
        extra_metrics_markdown,
        findings,
        others_markdown,
        run_comparison,
        sensitivity,
        sensitivity_markdown,
        table5_markdown,
        table6_markdown,
    )
    from exo_gym.analysis.figures import comparison_figures

    refs = compare_references(args)      # refused before anything is written
    extra = _extra_controllers(args.controllers)
    out = run_dir(args.out, "compare", args.overwrite)
    cfg = {k: v for k, v in sim_config_kwargs(args).items() if k != "reference"}
    # stages: each reference's comparison and sensitivity, then its figures
    progress = bar(len(refs) * (2 if args.no_figures else 3), "compare", unit="stage")
    results = {}
    for r in refs:
        progress.set_postfix_str(f"{r}: Table 3 gains")
        results[r] = run_comparison(r, record=True, extra=extra, **cfg)
        progress.update()
    lines = ["# Paper comparison: Table 3 gains, nominal model",
             "",
             f"Command: `exo-gym compare --reference {args.reference} --duration {args.duration:g} "
             f"--dt {args.dt:g} --substeps {args.substeps} --gait-period {args.gait_period:g} "
             f"--irc-method {args.irc_method}"
             + (f" --hf-cutoff {args.hf_cutoff:g}" if args.hf_cutoff != 25.0 else "")
             + (f" --controllers {','.join(extra)}" if extra else "") + "`",
             "",
             "## Table 5: RMSE of the trajectory tracking", "", table5_markdown(results), ""]
    if "fourier" in results:
        lines += ["## Table 6: chattering and control energy (Fourier reference)", "",
                  table6_markdown(results["fourier"]), ""]
    for r in refs:
        if r not in ("fourier", "sine"):
            lines += [f"## Table 6 on the {r} reference (paper columns: its Fourier values)", "",
                      table6_markdown(results[r]), ""]
    for r in refs:
        lines += [f"## Beyond the paper ({r} reference)", "", extra_metrics_markdown(results[r]), ""]
        if extra:
            lines += [f"## Other controllers, default gains ({r} reference)", "",
                      others_markdown(results[r]), ""]
    sens = {}
    for r in refs:
        progress.set_postfix_str(f"{r}: sensitivity")
        sens[r] = sensitivity(r, n=8, seed=0, scale_deg=1e-9, **cfg)
        progress.update()
    for r in refs:
        lines += [f"## Sensitivity to the initial state ({r} reference)", "",
                  sensitivity_markdown(sens[r], 8, 1e-9), ""]
    lines += ["## Findings", ""] + [f"- {f}" for f in findings(results)] + [""]
    md = "\n".join(lines)
    atomic_write_text(out / "comparison.md", md)
    atomic_write_text(out / "comparison.csv", comparison_csv(results))
    atomic_write_json(out / "comparison.json", {
        r: {c: res.to_dict() for c, res in rr.items()} for r, rr in results.items()})
    written = [out / "comparison.md", out / "comparison.csv", out / "comparison.json"]
    if not args.no_figures:
        for r in refs:
            progress.set_postfix_str(f"{r}: figures")
            written += comparison_figures(results[r], r, out)
            progress.update()
    progress.close()
    # the result itself for a person at a terminal; a pipe (or --quiet) gets the paths alone
    if args.print_tables or (sys.stdout.isatty() and not args.quiet):
        print(md)
    print("wrote:")
    for p in written:
        print(f"  {p}")
    return 0


def _extra_controllers(text: str) -> tuple[str, ...]:
    """``--controllers``: registered names beside the paper's three, each once."""
    names = controller_names()
    if not text.strip():
        return ()
    items = [c.strip() for c in text.split(",")]
    if "" in items:          # "smc,,irc" or ",": a slip, not a request for nothing
        raise ValueError(f"--controllers: an empty item in {text!r} (give names separated by commas)")
    out = tuple(items)
    for c in out:
        if c not in names:
            raise ValueError(f"--controllers: unknown controller {c!r} (choose from {', '.join(names)})")
    if len(set(out)) != len(out):
        raise ValueError(f"--controllers: a controller is listed twice in {text!r}")
    return tuple(c for c in out if c not in PAPER_CONTROLLERS)


def convergence_study(controllers, reference: str = "fourier", substeps=(1, 2, 4, 8, 16)) -> dict:
    """Metrics against the number of RK4 substeps, relative to the finest."""
    from exo_gym.sim.config import SimConfig

    out = {}
    for c in controllers:
        rows = {}
        for n in substeps:
            m = SimConfig(controller=c, reference=reference, substeps=n).run(None, record=False).metrics
            rows[n] = {"rmse_deg": m.rmse_deg, "chattering_index": m.chattering_index,
                       "control_energy": m.control_energy}
        finest = rows[max(substeps)]
        rel = {}
        for n in substeps:
            rel[n] = {k: float(np.max(np.abs(rows[n][k] / finest[k] - 1.0))) for k in finest}
        out[c] = {"metrics": {n: {k: v.tolist() for k, v in r.items()} for n, r in rows.items()},
                  "max_rel_change_vs_finest": rel}
    return out


def _convergence(args) -> int:
    try:
        subs = tuple(int(s) for s in args.substeps.split(","))
    except ValueError:
        raise ValueError(f"--substeps must be comma-separated integers, got {args.substeps!r}") from None
    if any(s < 1 for s in subs) or len(subs) < 2:
        raise ValueError("--substeps needs at least two integers >= 1")
    ctrls = list(PAPER_CONTROLLERS) if args.controller == "all" else [args.controller]
    res = convergence_study(ctrls, args.reference, subs)
    if args.json:
        print_json(res)
        return 0
    print(f"Max relative change per metric vs {max(subs)} substeps (over joints), {args.reference} reference")
    print("| controller | substeps | RMSE | CI | EN |")
    print("|---|---|---|---|---|")
    for c, r in res.items():
        for n, rel in r["max_rel_change_vs_finest"].items():
            print(f"| {c} | {n} | {rel['rmse_deg']:.2e} | {rel['chattering_index']:.2e} | "
                  f"{rel['control_energy']:.2e} |")
    return 0
