"""The report of ``exo-gym evaluate``: its Markdown tables and its figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from exo_gym.analysis.figures import new_figure
from exo_gym.control.gainspace import JOINTS
from exo_gym.control.registry import get_controller

from .episodes import METRICS, Episodes

__all__ = ["markdown_tables", "interval_lines", "runs_markdown", "j_figure", "gain_schedule_figure"]


def _f(v: float) -> str:
    return f"{v:.4g}"


def markdown_tables(result: dict) -> str:
    """The Markdown report: J per controller, per-joint metrics, comparison, policy gains."""
    st = result["controllers"]
    s = result["seeds"]
    lines = [f"# Evaluation: {result['mode']} policy, {result['controller']}, "
             f"scenario {result['scenario']}", "",
             f"Model `{result['model']}`; {s['episodes']} held-out scenario seeds "
             f"{s['first']}..{s['last']} (`--seed {s['seed']}`); deterministic policy.", "",
             *([f"Loaded: {result['loaded']['description']}, saved at step "
                f"{result['loaded']['timesteps']}"
                + (f" of {result['loaded']['requested_timesteps']} requested"
                   if result['loaded'].get('requested_timesteps') else "") + ".", ""]
               if result.get("loaded") else []),
             "| gains | mean J | std J | CVaR90 J | failure rate |", "|---|---:|---:|---:|---:|"]
    for label, d in st.items():
        lines.append(f"| {label} | {_f(d['J']['mean'])} | {_f(d['J']['std'])} | {_f(d['J']['cvar90'])} | "
                     f"{d['failure_rate']:.3f} |")
    lines += ["", "| gains | joint | RMSE mean (deg) | RMSE std | RMSE CVaR90 | CI mean (Nm) | CI std | "
              "CI CVaR90 | EN mean (Nm s) | EN std | EN CVaR90 |",
              "|---|---|" + "---:|" * 9]
    for label, d in st.items():
        for j, joint in enumerate(JOINTS):
            cells = []
            for k in METRICS:
                cells += [_f(d[k]["mean"][j]), _f(d[k]["std"][j]), _f(d[k]["cvar90"][j])]
            lines.append(f"| {label} | {joint} | " + " | ".join(cells) + " |")
    if result["comparison"]:
        lines += ["", "| policy vs | mean J policy | mean J baseline | improvement | win rate | "
                  "RMSE CVaR90 not worse (all joints) |", "|---|---:|---:|---:|---:|---|"]
        for label, c in result["comparison"].items():
            lines.append(f"| {label} | {_f(c['J_mean_policy'])} | {_f(c['J_mean_baseline'])} | "
                         f"{100 * c['J_improvement']:+.2f}% | {c['win_rate']:.2f} | "
                         f"{'yes' if c['rmse_cvar90_not_worse'] else 'no'} |")
    if result.get("intervals"):
        lines += ["", *interval_lines(result["intervals"])]
    lines += ["", "Gains the policy put out (time-averaged per episode for a schedule; mean [min, max] "
              "over episodes, hip/knee/ankle):", ""]
    for n, d in result["policy_gains"].items():
        cells = [f"{_f(a)} [{_f(b)}, {_f(c)}]" for a, b, c in zip(d["mean"], d["min"], d["max"], strict=True)]
        lines.append(f"- `{n}`: " + "; ".join(cells))
    if result["figures"]:
        lines += ["", "Figures: " + ", ".join(f"`{Path(f).name}`" for f in result["figures"])]
    return "\n".join(lines) + "\n"


def _ci(e: dict, pct: bool = False) -> str:
    if pct:
        return f"{100 * e['point']:+.2f} % [{100 * e['low']:+.2f}, {100 * e['high']:+.2f}]"
    return f"{_f(e['point'])} [{_f(e['low'])}, {_f(e['high'])}]"


def interval_lines(iv: dict) -> list[str]:
    """The table of :func:`agents.episodes.interval_report`: IQM of J, probability of improvement
    and relative improvement of IQM against each baseline, with their 95 % intervals."""
    over = (f"{iv['runs']} training seeds x {iv['episodes']} episodes (stratified bootstrap: each "
            "episode's runs resampled)" if iv["runs"] > 1 else
            f"{iv['episodes']} episodes of one trained policy (the interval is over episodes alone: "
            "one training seed says nothing of the spread between trainings)")
    lines = [f"Interquartile mean (IQM) of J over {over}, 95 % percentile intervals from "
             f"{iv['reps']} bootstrap resamples (seed {iv['bootstrap_seed']}); policy IQM "
             f"{_ci(iv['iqm'])}.", "",
             "| policy vs | IQM J baseline | P(policy J < baseline J) | IQM improvement | verdict |",
             "|---|---:|---:|---:|---|"]
    for label, v in iv["vs"].items():
        verdict = "within noise" if v["within_noise"] else ("better" if v["iqm"]["point"] > iv["iqm"]["point"]
                                                           else "worse")
        lines.append(f"| {label} | {_ci(v['iqm'])} | {_ci(v['probability_of_improvement'])} | "
                     f"{_ci(v['relative_improvement'], pct=True)} | {verdict} |")
    return lines


def runs_markdown(result: dict) -> str:
    """The report of ``exo-gym evaluate`` over several runs: each run's mean J, then the intervals."""
    s = result["seeds"]
    lines = [f"# Evaluation of {len(result['runs'])} runs: {result['mode']} policy, {result['controller']}, "
             f"scenario {result['scenario']}", "",
             f"{s['episodes']} {s['pool']} scenario seeds {s['first']}..{s['last']} (`--seed {s['seed']}`) "
             "for every run; deterministic policies.", "",
             "| run | mean J | CVaR90 J | failure rate | report |", "|---|---:|---:|---:|---|"]
    for r in result["runs"]:
        lines.append(f"| `{r['model']}` | {_f(r['J_mean'])} | {_f(r['J_cvar90'])} | "
                     f"{r['failure_rate']:.3f} | `{r['report']}` |")
    lines += ["", *interval_lines(result["intervals"]), ""]
    return "\n".join(lines)


# --- figures ------------------------------------------------------------------------

def j_figure(results: list[Episodes], path) -> Path:
    """J per held-out seed for each controller (sorted by the first baseline's J), and box plots."""
    from exo_gym.io import atomic_savefig

    fig, (a1, a2) = new_figure(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [3, 1]})
    order = np.argsort(results[-1].J)
    for ep in results:
        a1.plot(np.arange(len(order)), ep.J[order], ".-" if len(order) < 30 else "-", lw=1, label=ep.label)
    a1.set_xlabel(f"held-out episode, ranked by {results[-1].label}'s J (best left)")
    a1.set_ylabel("J")
    a1.legend()
    a1.grid(alpha=0.3)
    a2.boxplot([ep.J for ep in results], tick_labels=[ep.label for ep in results])
    a2.set_ylabel("J")
    a2.tick_params(axis="x", labelrotation=20)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    return Path(path)


def _plain_log_ticks(ax) -> None:
    """Log axis with plain-number labels at 1..9 x 10^k (a narrow range gets labelled ticks
    instead of matplotlib's unlabelled minor ticks or crowded 6x10^1 labels)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    ax.yaxis.set_major_locator(LogLocator(base=10, subs=tuple(range(1, 10)), numticks=12))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.yaxis.set_minor_formatter(NullFormatter())


def gain_schedule_figure(results: list[Episodes], controller: str, decision_dt: float, gait_period: float,
                         path, bins: int = 50) -> Path:
    """The policy's gains over the gait cycle (median and 10-90% band over episodes and cycles),
    with the fixed baselines' gains as horizontal lines."""
    from exo_gym.io import atomic_savefig

    pol = results[0]
    names = get_controller(controller).gain_names
    allg = np.concatenate(pol.trajectories)                     # (sum T, NGAIN, 3)
    varies = [n for i, n in enumerate(names) if np.ptp(allg[:, i, :]) > 0] or list(names)
    fig, axes = new_figure(len(varies), 3, figsize=(12, 2.4 * len(varies)), squeeze=False, sharex=True)
    phase = np.concatenate([(np.arange(len(t)) * decision_dt % gait_period) / gait_period
                            for t in pol.trajectories])
    idx = np.minimum((phase * bins).astype(int), bins - 1)
    centres = (np.arange(bins) + 0.5) / bins
    for r, n in enumerate(varies):
        row = names.index(n)
        for j, joint in enumerate(JOINTS):
            ax = axes[r, j]
            v = allg[:, row, j]
            q = np.array([np.percentile(v[idx == b], [10, 50, 90]) if np.any(idx == b) else [np.nan] * 3
                          for b in range(bins)])
            ax.fill_between(centres, q[:, 0], q[:, 2], alpha=0.3, label="policy 10-90%")
            ax.plot(centres, q[:, 1], lw=1.5, label="policy median")
            for ep in results[1:]:
                ax.axhline(ep.gains[0, row, j], ls="--", lw=1, color="k" if ep.label == "table3" else "C3",
                           label=ep.label)
            ax.set_yscale("log")
            _plain_log_ticks(ax)
            ax.grid(alpha=0.3, which="both")
            if r == 0:
                ax.set_title(joint)
            if j == 0:
                ax.set_ylabel(n)
            if r == len(varies) - 1:
                ax.set_xlabel("gait phase")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{controller}: gains of the schedule policy over the gait cycle "
                 f"({len(pol.trajectories)} held-out episodes)")
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    return Path(path)
