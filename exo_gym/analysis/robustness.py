"""Monte Carlo robustness report of the controllers over a scenario (``exo-gym robustness``,
whose command line is :mod:`exo_gym.cli.robustness`).

Runs ``--episodes`` seeded episodes of a :class:`~exo_gym.sim.scenario.Scenario`
per controller through the parallel batch kernel (:meth:`SimConfig.run_batch`,
all cores, in chunks, with a progress bar on stderr), and one episode of the
``nominal`` scenario per controller (nominal is deterministic) so that the
report shows how RMSE and CI change from nominal to the scenario.

Seeds
    Episode ``i`` uses seed ``numpy.random.SeedSequence(S).generate_state(N)[i]``
    (a uint32; :func:`exo_gym.sim.stats.episode_seeds`).  The first ``k`` seeds do
    not depend on ``N``, and every controller sees the same ``N`` episodes (common
    random numbers: a paired comparison).

Statistics
    Per controller and joint: mean, std, worst (max: larger is worse for all
    four metrics) and CVaR at 90% (:func:`exo_gym.sim.stats.summary`) of RMSE, CI,
    EN and the high-frequency torque share, over the episodes that completed.
    Failed episodes stop early, so their metrics cover a shorter time; they
    are counted in the failure rate (with a count per reason) instead.

Outputs (under ``runs/robustness-<scenario>-<seed>/`` or ``--out``)
    ``results.json`` (the object ``--json`` prints), ``report.md``,
    ``summary.csv``, ``episodes.csv`` (one row per controller and episode) and
    ``box_<metric>.png`` (:func:`write_report`).  These depend only on the options:
    the same options give the same files, byte for byte.  Wall time is kept out of
    them: the command puts it on stderr and in ``timing.json``, the one file outside
    that guarantee.
"""

from __future__ import annotations

import csv
import io
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from exo_gym.analysis.figures import new_figure
from exo_gym.io import atomic_savefig, atomic_write_text
from exo_gym.physics.model import JOINTS
from exo_gym.sim.stats import CVAR_ALPHA, episode_seeds, summary

__all__ = ["robustness", "results_json", "markdown", "summary_csv", "episodes_csv", "box_figures",
           "write_report", "STAT_METRICS", "SEED_RULE"]

#: Metrics summarised, with their labels and units.
STAT_METRICS = {"rmse_deg": ("RMSE", "deg"), "chattering_index": ("CI", "Nm"),
                "control_energy": ("EN", "Nm s"), "hf_share": ("HF share", "-")}
SEED_RULE = "numpy.random.SeedSequence(seed).generate_state(episodes)[i] (uint32)"


def _floats(a) -> list:
    return [float(v) for v in np.asarray(a, dtype=float)]


def _ratio(a, b) -> list:
    """a / b per joint (None where b is 0)."""
    return [None if bv == 0 else float(av / bv) for av, bv in zip(a, b, strict=True)]


def robustness(controllers, scenario, episodes: int, seed: int, sim_kwargs: dict | None = None,
               gains=None, chunk: int = 50, progress: bool = True) -> tuple[dict, dict]:
    """Run the Monte Carlo study.

    Parameters
    ----------
    controllers : sequence of {"smc", "stsmc", "smc_irc"}
    scenario : Scenario, preset name or JSON path
    episodes, seed : int
        Number of episodes and the seed they are derived from (:func:`episode_seeds`).
    sim_kwargs : dict, optional
        Further :class:`~exo_gym.sim.config.SimConfig` settings (duration, dt, ...).
    gains : optional
        Gains for a single controller (Table 3 by default).
    chunk : int
        Episodes per batch-kernel call.

    Returns
    -------
    result : dict
        The JSON-ready report (deterministic for fixed arguments).
    raw : dict
        Per controller the batch metrics and the nominal metrics (for tables and figures).
    """
    from tqdm import tqdm

    from exo_gym.sim.config import SimConfig
    from exo_gym.sim.scenario import get_scenario

    if episodes <= 0:
        raise ValueError(f"episodes must be > 0, got {episodes}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    if gains is not None and len(controllers) != 1:
        raise ValueError("gains need a single controller (not 'all')")
    sim_kwargs = dict(sim_kwargs or {})
    sc = get_scenario(scenario)
    seeds = episode_seeds(seed, episodes)
    settings = None
    out = {}
    raw = {}
    bar = tqdm(total=episodes * len(controllers), desc=f"robustness {sc.name}", unit="ep",
               file=sys.stderr, disable=not progress, leave=False)
    try:
        for name in controllers:
            nominal_cfg = SimConfig(controller=name, scenario="nominal", **sim_kwargs)
            g, garr = nominal_cfg.gains_array(gains)
            nom = nominal_cfg.run(g, seed=None, record=False).metrics
            cfg = SimConfig(controller=name, scenario=sc, **sim_kwargs)
            parts = []
            for i in range(0, episodes, chunk):
                s = seeds[i:i + chunk]
                parts.append(cfg.run_batch(np.repeat(garr[None], len(s), axis=0), s).metrics)
                bar.update(len(s))
            m = _concat(parts)
            if settings is None:
                settings = {k: v for k, v in cfg.settings().items() if k not in ("controller", "scenario")}
            del cfg  # drop its draw cache before the next controller
            out[name] = _summarise(m, nom, g)
            raw[name] = {"metrics": m, "nominal": nom}
    finally:
        bar.close()
    result = {"command": "robustness", "scenario": sc.to_dict(),
              "episodes": episodes, "seed": seed, "seed_rule": SEED_RULE, "cvar_alpha": CVAR_ALPHA,
              "statistics_over": "completed episodes", "settings": settings,
              "episode_seeds": seeds, "controllers": out}
    return result, raw


def _concat(parts):
    from exo_gym.sim.metrics import Metrics

    if len(parts) == 1:
        return parts[0]
    kw = {}
    for f in Metrics.__dataclass_fields__:
        vals = [getattr(p, f) for p in parts]
        kw[f] = sum(vals, []) if isinstance(vals[0], list) else np.concatenate(vals)
    return Metrics(**kw)


def _summarise(m, nom, gains) -> dict:
    failed = np.asarray(m.failed, dtype=bool)
    ok = ~failed
    n = int(failed.size)
    reasons = Counter(r for r, f in zip(m.fail_reason, failed, strict=True) if f)
    stats = {k: summary(getattr(m, k)[ok], worst=True) for k in STAT_METRICS}
    nominal = {k: _floats(getattr(nom, k)) for k in STAT_METRICS}
    nominal["max_torque"] = _floats(nom.max_torque)
    nominal["failed"] = bool(nom.failed)
    nominal["fail_reason"] = nom.fail_reason
    change = {k: (None if stats[k] is None else _ratio(stats[k]["mean"], nominal[k]))
              for k in ("rmse_deg", "chattering_index")}
    ft = m.fail_time[failed]
    return {"gains": gains.to_dict(), "nominal": nominal, "episodes": n, "completed": int(ok.sum()),
            "failed": int(failed.sum()), "failure_rate": float(failed.sum() / n),
            "fail_reasons": dict(sorted(reasons.items())),
            "fail_time_median": float(np.median(ft)) if ft.size else None,
            "stats": stats, "mean_over_nominal": change,
            "max_torque_worst": _floats(m.max_torque.max(axis=0))}


# --- reports ------------------------------------------------------------------


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.4g}"


def markdown(result: dict) -> str:
    """The report's Markdown tables."""
    sc = result["scenario"]["name"]
    st = result["settings"]
    lines = [f"# Robustness: scenario `{sc}`, {result['episodes']} episodes, seed {result['seed']}", "",
             f"Reference {st['reference']['kind']}, {st['duration']:g} s per episode, dt {st['dt']:g} s, "
             f"{st['substeps']} RK4 substeps. Episode seeds: {result['seed_rule']}. "
             f"Statistics over {result['statistics_over']}; CVaR at {result['cvar_alpha']:g}.", "",
             f"## Nominal -> `{sc}` (mean over completed episodes; x = mean / nominal)", "",
             "| controller | joint | RMSE nominal (deg) | RMSE mean (deg) | RMSE x | CI nominal (Nm) "
             "| CI mean (Nm) | CI x | failed |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, c in result["controllers"].items():
        for j, joint in enumerate(JOINTS):
            r, ci = c["stats"]["rmse_deg"], c["stats"]["chattering_index"]
            x = c["mean_over_nominal"]
            lines.append(
                f"| {name} | {joint} | {_fmt(c['nominal']['rmse_deg'][j])} | "
                f"{_fmt(r['mean'][j] if r else None)} | {_fmt(x['rmse_deg'][j] if r else None)} | "
                f"{_fmt(c['nominal']['chattering_index'][j])} | {_fmt(ci['mean'][j] if ci else None)} | "
                f"{_fmt(x['chattering_index'][j] if ci else None)} | {c['failed']}/{c['episodes']} |")
    for key, (label, unit) in STAT_METRICS.items():
        lines += ["", f"## {label} ({unit})", "",
                  "| controller | joint | nominal | mean | std | worst | CVaR90 |",
                  "|---|---|---|---|---|---|---|"]
        for name, c in result["controllers"].items():
            s = c["stats"][key]
            for j, joint in enumerate(JOINTS):
                vals = [s[k][j] for k in ("mean", "std", "worst", "cvar90")] if s else [None] * 4
                lines.append(f"| {name} | {joint} | {_fmt(c['nominal'][key][j])} | "
                             + " | ".join(_fmt(v) for v in vals) + " |")
    lines += ["", "## Failures", "", "| controller | failed | rate | median time (s) | reasons |",
              "|---|---|---|---|---|"]
    for name, c in result["controllers"].items():
        reasons = "; ".join(f"{k}: {v}" for k, v in c["fail_reasons"].items()) or "-"
        lines.append(f"| {name} | {c['failed']}/{c['episodes']} | {c['failure_rate']:.3g} | "
                     f"{_fmt(c['fail_time_median'])} | {reasons} |")
    return "\n".join(lines) + "\n"


def _csv_text(rows) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    return buf.getvalue()


def summary_csv(result: dict) -> str:
    rows = [["controller", "joint", "metric", "nominal", "mean", "std", "worst", "cvar90",
             "episodes", "failed"]]
    for name, c in result["controllers"].items():
        for key in STAT_METRICS:
            s = c["stats"][key]
            for j, joint in enumerate(JOINTS):
                vals = [repr(s[k][j]) if s else "" for k in ("mean", "std", "worst", "cvar90")]
                rows.append([name, joint, key, repr(c["nominal"][key][j]), *vals, c["episodes"], c["failed"]])
    return _csv_text(rows)


def episodes_csv(result: dict, raw: dict) -> str:
    keys = list(STAT_METRICS) + ["max_torque"]
    rows = [["controller", "episode", "seed", *[f"{k}_{j}" for k in keys for j in JOINTS],
             "failed", "fail_reason", "fail_time"]]
    for name, r in raw.items():
        m = r["metrics"]
        for i, s in enumerate(result["episode_seeds"]):
            vals = [repr(float(getattr(m, k)[i, j])) for k in keys for j in range(3)]
            failed = bool(m.failed[i])
            rows.append([name, i, s, *vals, int(failed), m.fail_reason[i],
                         repr(float(m.fail_time[i])) if failed else ""])
    return _csv_text(rows)


def box_figures(result: dict, raw: dict, out: Path) -> list[Path]:
    """One PNG per metric: a panel per joint, a box per controller, nominal as a cross."""
    paths = []
    names = list(raw)
    for key, (label, unit) in STAT_METRICS.items():
        fig, axes = new_figure(1, 3, figsize=(3.2 * 3, 3.6))
        fig.subplots_adjust(left=0.08, right=0.98, bottom=0.1, top=0.84, wspace=0.3)  # fixed: fast
        for j, ax in enumerate(axes):
            data = []
            for n in names:
                m = raw[n]["metrics"]
                data.append(getattr(m, key)[~np.asarray(m.failed, dtype=bool), j])
            ax.boxplot(data, tick_labels=names, showfliers=True)
            ax.plot(range(1, len(names) + 1), [result["controllers"][n]["nominal"][key][j] for n in names],
                    "rx", label="nominal")
            ax.set_title(JOINTS[j])
            if key == "chattering_index":
                ax.set_yscale("log")
            if j == 0:
                ax.set_ylabel(f"{label} ({unit})")
                ax.legend(loc="best", fontsize="small")
        fig.suptitle(f"{label}: scenario {result['scenario']['name']}, {result['episodes']} episodes "
                     f"(completed), seed {result['seed']}")
        paths.append(atomic_savefig(fig, out / f"box_{key}.png", dpi=110, metadata={"Software": None}))
    return paths


def results_json(result: dict) -> str:
    """``results.json``: the result as indented JSON (NaN refused), one trailing newline."""
    return json.dumps(result, indent=2, allow_nan=False) + "\n"


def write_report(result: dict, raw: dict, out, figures: bool = True) -> list[Path]:
    """Write ``results.json``, ``report.md``, ``summary.csv``, ``episodes.csv`` and the box plots.

    Parameters
    ----------
    result, raw : dict
        The two results of :func:`robustness`.
    out : path
        Output folder (created if missing).
    figures : bool
        Also write ``box_<metric>.png``.

    Returns
    -------
    list of Path
        The files written.
    """
    out = Path(out)
    paths = [atomic_write_text(out / "results.json", results_json(result)),
             atomic_write_text(out / "report.md", markdown(result)),
             atomic_write_text(out / "summary.csv", summary_csv(result)),
             atomic_write_text(out / "episodes.csv", episodes_csv(result, raw))]
    if figures:
        paths += box_figures(result, raw, out)
    return paths
