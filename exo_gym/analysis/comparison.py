"""The paper's comparison (Tables 5 and 6) measured with this simulator.

:func:`run_comparison` runs the three controllers with Table 3 gains; the
table functions lay the results out like the paper's Tables 5 and 6, with
the published values in adjacent columns so that a reader sees at once what
reproduces and what does not.
"""

from __future__ import annotations

import csv
import io

import numpy as np

from exo_gym.control.registry import label
from exo_gym.physics.model import JOINT_LABELS
from exo_gym.sim.config import SimConfig, SimResult

__all__ = ["PAPER_TABLE5", "PAPER_TABLE6", "run_comparison",
           "table5_markdown", "table6_markdown", "comparison_csv"]

CONTROLLER_ORDER = ("smc", "stsmc", "smc_irc")

#: Published Table 5 (RMSE, deg): reference -> controller -> (hip, knee, ankle).
PAPER_TABLE5 = {
    "fourier": {"smc": (0.0280, 0.1079, 0.1164), "stsmc": (0.0071, 0.0094, 0.0142),
                "smc_irc": (0.0042, 0.0108, 0.0142)},
    "sine": {"smc": (0.0293, 0.0926, 0.2324), "stsmc": (0.0056, 0.0107, 0.0146),
             "smc_irc": (0.0034, 0.0127, 0.0155)},
}
#: Published Table 6 (Fourier reference): controller -> (CI per joint in Nm, EN per joint in Nm s).
PAPER_TABLE6 = {
    "smc": ((47897.457, 83834.476, 50597.934), (1510.4285, 769.17701, 259.34885)),
    "stsmc": ((16152.901, 53041.697, 33996.612), (1306.9233, 347.33722, 118.78576)),
    "smc_irc": ((229.68025, 550.78939, 416.12706), (1280.9737, 66.594739, 3.5165859)),
}


def run_comparison(reference: str = "fourier", record: bool = True, extra: tuple = (),
                   **config) -> dict[str, SimResult]:
    """Simulate SMC, ST-SMC and SMC + IRC with Table 3 gains on one reference, then the ``extra``
    controllers (any registered, plug-ins too) with their default gains."""
    out = {}
    for ctrl in (*CONTROLLER_ORDER, *(c for c in extra if c not in CONTROLLER_ORDER)):
        out[ctrl] = SimConfig(controller=ctrl, reference=reference, **config).run(None, record=record)
    return out


def _reduction(x: float, base: float) -> float:
    return 100.0 * (1.0 - x / base)


def table5_markdown(results: dict[str, dict[str, SimResult]]) -> str:
    """RMSE per joint, measured beside published, for each reference run (the paper's two first;
    a reference the paper did not run, e.g. a measured gait, has a measured column only)."""
    refs = [r for r in ("fourier", "sine") if r in results] + [r for r in results if r not in PAPER_TABLE5]
    head = "| Joint | Controller | " + " | ".join(
        f"{r.capitalize()} measured (deg) | {r.capitalize()} paper (deg)" if r in PAPER_TABLE5
        else f"{r} measured (deg)" for r in refs) + " |"
    lines = [head, "|" + "---|" * (2 + sum(2 if r in PAPER_TABLE5 else 1 for r in refs))]
    for j, joint in enumerate(JOINT_LABELS):
        for ctrl in CONTROLLER_ORDER:
            cells = []
            for r in refs:
                cells.append(f"{results[r][ctrl].metrics.rmse_deg[j]:.4f}")
                if r in PAPER_TABLE5:
                    cells.append(f"{PAPER_TABLE5[r][ctrl][j]:.4f}")
            lines.append(f"| {joint} | {label(ctrl)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table6_markdown(results: dict[str, SimResult]) -> str:
    """CI and EN with reduction vs SMC, measured beside published (Table 6 is Fourier: on another
    reference the paper columns are still its Fourier values)."""
    lines = ["| Joint | Controller | CI measured (Nm) | CI paper (Nm) | CI red. measured | CI red. paper "
             "| EN measured (Nm s) | EN paper (Nm s) | EN red. measured | EN red. paper |",
             "|" + "---|" * 10]
    for j, joint in enumerate(JOINT_LABELS):
        ci_smc = results["smc"].metrics.chattering_index[j]
        en_smc = results["smc"].metrics.control_energy[j]
        pci_smc, pen_smc = PAPER_TABLE6["smc"][0][j], PAPER_TABLE6["smc"][1][j]
        for ctrl in CONTROLLER_ORDER:
            m = results[ctrl].metrics
            ci, en = m.chattering_index[j], m.control_energy[j]
            pci, pen = PAPER_TABLE6[ctrl][0][j], PAPER_TABLE6[ctrl][1][j]
            red = ctrl != "smc"
            lines.append(
                f"| {joint} | {label(ctrl)} | {ci:,.1f} | {pci:,.1f} | "
                f"{f'{_reduction(ci, ci_smc):.1f}%' if red else '-'} | "
                f"{f'{_reduction(pci, pci_smc):.1f}%' if red else '-'} | {en:,.2f} | {pen:,.2f} | "
                f"{f'{_reduction(en, en_smc):.1f}%' if red else '-'} | "
                f"{f'{_reduction(pen, pen_smc):.1f}%' if red else '-'} |")
    return "\n".join(lines)


def extra_metrics_markdown(results: dict[str, SimResult]) -> str:
    """Metrics the paper does not report: CI per second, HF torque share, sliding peak-to-peak
    (of every controller run, the paper's three first)."""
    lines = ["| Joint | Controller | CI/s (Nm/s) | HF share >25 Hz | s peak-to-peak, last 1 s (rad/s) |",
             "|---|---|---|---|---|"]
    for j, joint in enumerate(JOINT_LABELS):
        for ctrl in results:
            m = results[ctrl].metrics
            lines.append(f"| {joint} | {label(ctrl)} | {m.ci_per_s[j]:,.1f} | "
                         f"{m.hf_share[j]:.3f} | {m.s_p2p[j]:.4f} |")
    return "\n".join(lines)


def others_markdown(results: dict[str, SimResult]) -> str:
    """RMSE, CI and EN per joint of the controllers beyond the paper's three (default gains)."""
    lines = ["| Joint | Controller | RMSE (deg) | CI (Nm) | EN (Nm s) | failed |",
             "|---|---|---|---|---|---|"]
    for j, joint in enumerate(JOINT_LABELS):
        for ctrl in (c for c in results if c not in CONTROLLER_ORDER):
            m = results[ctrl].metrics
            lines.append(f"| {joint} | {label(ctrl)} | {m.rmse_deg[j]:.4f} | {m.chattering_index[j]:,.1f} | "
                         f"{m.control_energy[j]:,.2f} | {'yes' if m.failed else 'no'} |")
    return "\n".join(lines)


def sliding_reduction(results: dict[str, SimResult]) -> np.ndarray:
    """Reduction (%) of the last-second sliding peak-to-peak of SMC + IRC vs SMC (paper: > 80%)."""
    return 100.0 * (1.0 - results["smc_irc"].metrics.s_p2p / results["smc"].metrics.s_p2p)


def comparison_csv(results: dict[str, dict[str, SimResult]]) -> str:
    """One row per reference, controller and joint, measured and published values."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["reference", "controller", "joint", "rmse_deg", "paper_rmse_deg", "chattering_index",
                "paper_chattering_index", "control_energy", "paper_control_energy", "ci_per_s",
                "hf_share", "s_p2p", "failed"])
    blank = (("",) * 3, ("",) * 3)
    for r, res in results.items():
        for ctrl in res:
            m = res[ctrl].metrics
            for j, joint in enumerate(JOINT_LABELS):
                p6 = PAPER_TABLE6.get(ctrl, blank) if r == "fourier" else blank
                p5 = PAPER_TABLE5[r][ctrl][j] if ctrl in PAPER_TABLE5.get(r, {}) else ""
                w.writerow([r, ctrl, joint.lower(), f"{m.rmse_deg[j]:.6g}", p5,
                            f"{m.chattering_index[j]:.6g}", p6[0][j], f"{m.control_energy[j]:.6g}",
                            p6[1][j], f"{m.ci_per_s[j]:.6g}", f"{m.hf_share[j]:.6g}",
                            f"{m.s_p2p[j]:.6g}", bool(m.failed)])
    return buf.getvalue()


def findings(results: dict[str, dict[str, SimResult]]) -> list[str]:
    """Plain statements of what reproduces, computed from the results."""
    out = []
    for r, res in results.items():
        ci = {c: res[c].metrics.chattering_index for c in CONTROLLER_ORDER}
        rm = {c: res[c].metrics.rmse_deg for c in CONTROLLER_ORDER}
        order_ok = bool(np.all(ci["smc"] > ci["stsmc"]) and np.all(ci["stsmc"] > ci["smc_irc"]))
        red = _reduction(ci["smc_irc"], ci["smc"])
        out.append(f"{r}: CI(SMC) > CI(ST-SMC) > CI(SMC + IRC) on every joint: "
                   f"{'yes' if order_ok else 'no'}; SMC + IRC CI reduction vs SMC "
                   f"{', '.join(f'{v:.1f}%' for v in red)} (paper, Fourier: 99.5%, 99.3%, 99.2%).")
        best = [min(CONTROLLER_ORDER, key=lambda c, j=j: rm[c][j]) for j in range(3)]
        out.append(f"{r}: lowest RMSE per joint (hip, knee, ankle): "
                   f"{', '.join(label(b) for b in best)} (Table 5 claims SMC + IRC lowest; "
                   f"SMC + IRC measured {', '.join(f'{v:.3f}' for v in rm['smc_irc'])} deg).")
        sr = sliding_reduction(res)
        out.append(f"{r}: last-second sliding peak-to-peak of SMC + IRC vs SMC: "
                   f"{', '.join(f'{v:+.0f}%' for v in -sr)} change (paper: decreased by over 80%).")
    return out


def sensitivity(reference: str = "fourier", n: int = 8, seed: int = 0, scale_deg: float = 1e-9,
                **config) -> dict:
    """Spread of the metrics over ``n`` starts perturbed by ~``scale_deg`` (seeded).

    The filtered and super-twisting loops settle into limit cycles that are
    sensitive to the initial state at round-off level, so a single run's
    RMSE is one sample of a distribution; this measures its width.
    """
    rng = np.random.default_rng(seed)
    offsets = rng.normal(0.0, scale_deg, size=(n, 3))
    out = {}
    for ctrl in CONTROLLER_ORDER:
        ms = [SimConfig(controller=ctrl, reference=reference, initial_offset_deg=o, **config)
              .run(None, record=False).metrics for o in offsets]
        rm = np.array([m.rmse_deg for m in ms])
        ci = np.array([m.chattering_index for m in ms])
        out[ctrl] = {"rmse_mean": rm.mean(0), "rmse_std": rm.std(0, ddof=1),
                     "ci_mean": ci.mean(0), "ci_std": ci.std(0, ddof=1)}
    return out


def sensitivity_markdown(sens: dict, n: int, scale_deg: float) -> str:
    lines = [f"Mean and standard deviation over {n} starts perturbed by N(0, {scale_deg:g} deg) per joint.",
             "", "| Joint | Controller | RMSE mean (deg) | RMSE std (deg) | CI mean (Nm) | CI std (Nm) |",
             "|---|---|---|---|---|---|"]
    for j, joint in enumerate(JOINT_LABELS):
        for ctrl in CONTROLLER_ORDER:
            s = sens[ctrl]
            lines.append(f"| {joint} | {label(ctrl)} | {s['rmse_mean'][j]:.4f} | "
                         f"{s['rmse_std'][j]:.4f} | {s['ci_mean'][j]:,.1f} | {s['ci_std'][j]:,.1f} |")
    return "\n".join(lines)
