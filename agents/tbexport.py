"""TensorBoard scalars of a run exported to PNG with matplotlib (the README's "screenshots").

``python -m agents.tbexport RUN_DIR [--out DIR]`` reads every event file under
``RUN_DIR/tb`` (a resumed run has several; steps are merged, the later file
wins on a repeated step) with TensorBoard's ``EventAccumulator`` and writes
``training.png`` (SB3's scalars), ``exo_metrics.png`` (per-joint RMSE, CI,
EN, J and failure rate of the training episodes), ``gains.png`` (the gains
the policy puts out) and ``eval.png`` (the held-out evaluations).

``python -m agents.tbexport --compare RUN_A RUN_B [...] --out curves.png`` draws the learning
curves of several runs against the step on one figure (held-out J, the training episodes' J,
``rollout/ep_rew_mean``) and prints, per curve, the largest difference of each run from the
first at the steps both logged: the check that two code versions learn the same per step.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

__all__ = ["load_scalars", "export_run", "compare_runs", "FIGURES", "CURVES"]

#: figure name -> panels; a panel draws every tag that equals or starts with its prefix + "/"
FIGURES = {
    "training": ["rollout/ep_rew_mean", "train/value_loss", "train/policy_gradient_loss", "train/std",
                 "train/approx_kl", "train/entropy_loss", "train/explained_variance", "time/fps"],
    "exo_metrics": ["exo/J", "exo/failure_rate", "exo/rmse_deg", "exo/ci", "exo/en"],
    "gains": ["gains"],
    "eval": ["eval/J_mean", "eval/J_cvar90", "eval/best_J_mean", "eval/failure_rate", "eval/rmse_deg",
             "eval/ci", "eval/en"],
}


def load_scalars(logdir) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{tag: (steps, values)}`` from all event files under ``logdir``."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = sorted(Path(logdir).rglob("events.out.tfevents.*"), key=lambda p: p.stat().st_mtime)
    if not files:
        raise ValueError(f"no TensorBoard event files under {logdir}")
    merged: dict[str, dict[int, float]] = {}
    for f in files:
        ea = EventAccumulator(str(f), size_guidance={"scalars": 0})
        ea.Reload()
        for tag in ea.Tags().get("scalars", []):
            d = merged.setdefault(tag, {})
            for ev in ea.Scalars(tag):
                d[int(ev.step)] = float(ev.value)
    out = {}
    for tag, d in merged.items():
        steps = np.array(sorted(d))
        out[tag] = (steps, np.array([d[s] for s in steps]))
    return out


#: the learning curves :func:`compare_runs` draws
CURVES = ("eval/J_mean", "exo/J", "rollout/ep_rew_mean")


def _logdir(run_dir: Path) -> Path:
    return run_dir / "tb" if (run_dir / "tb").is_dir() else run_dir


def compare_runs(run_dirs, out, tags=CURVES, labels=None) -> dict[str, list]:
    """Draw the learning curves ``tags`` of several runs against the step, one panel per tag.

    Parameters
    ----------
    run_dirs : sequence of path-like
        Run folders (or folders with event files); the first is the reference.
    out : path-like
        The PNG to write.
    tags : sequence of str
        TensorBoard scalar tags, one panel each (a tag no run logged is left out).
    labels : sequence of str, optional
        Legend entries (default: the folders' names).

    Returns
    -------
    dict
        ``{tag: [d_1, ..., d_n]}``: for each run after the first, the largest absolute
        difference from the first run's value at the steps both logged (``None`` if they
        share no step).  0.0 everywhere means the runs learned the same curve value for value.
    """
    from exo_gym.analysis.figures import new_figure
    from exo_gym.io import atomic_savefig

    run_dirs = [Path(r) for r in run_dirs]
    if len(run_dirs) < 2:
        raise ValueError("--compare needs at least two run folders")
    labels = list(labels) if labels is not None else [r.name for r in run_dirs]
    scalars = [load_scalars(_logdir(r)) for r in run_dirs]
    tags = [t for t in tags if any(t in s for s in scalars)]
    if not tags:
        raise ValueError(f"none of the runs logged {', '.join(CURVES)}")
    fig, axes = new_figure(1, len(tags), figsize=(4.6 * len(tags), 3.4), squeeze=False)
    diffs: dict[str, list] = {}
    for ax, tag in zip(axes.flat, tags, strict=True):
        for i, (sc, label) in enumerate(zip(scalars, labels, strict=True)):
            if tag in sc:
                st, v = sc[tag]
                # later runs dashed and thinner, so identical curves stay visible on top of each other
                ax.plot(st, v, "-" if i == 0 else "--", lw=2.0 if i == 0 else 1.2,
                        marker="o" if len(st) < 40 else None, ms=3, label=label)
        ax.set_title(tag, fontsize=9)
        ax.set_xlabel("step", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        ref = scalars[0].get(tag)
        diffs[tag] = []
        for sc in scalars[1:]:
            if ref is None or tag not in sc:
                diffs[tag].append(None)
                continue
            common, ia, ib = np.intersect1d(ref[0], sc[tag][0], return_indices=True)
            diffs[tag].append(float(np.max(np.abs(ref[1][ia] - sc[tag][1][ib]))) if common.size else None)
    fig.suptitle("learning curves: " + " vs ".join(labels), fontsize=10)
    fig.tight_layout()
    atomic_savefig(fig, Path(out), dpi=100)
    return diffs


def _panel_tags(scalars: dict, prefix: str) -> list[str]:
    order = {"hip": 0, "knee": 1, "ankle": 2}
    tags = [t for t in scalars if t == prefix or t.startswith(prefix + "/")]
    return sorted(tags, key=lambda t: (order.get(t.rsplit("/", 1)[-1], 3), t))


def export_run(run_dir, out=None, title: str | None = None) -> list[str]:
    """Write the PNGs of :data:`FIGURES` for a run; returns their paths (figures with no data skipped)."""
    from exo_gym.analysis.figures import new_figure
    from exo_gym.io import atomic_savefig

    run_dir = Path(run_dir)
    scalars = load_scalars(_logdir(run_dir))
    out = Path(out) if out else run_dir / "figures"
    title = title or run_dir.name
    written = []
    for name, prefixes in FIGURES.items():
        panels = [(p, _panel_tags(scalars, p)) for p in prefixes]
        if name == "gains":   # one panel per gain
            gains = sorted({t.split("/")[1] for t in scalars if t.startswith("gains/")})
            panels = [(f"gains/{g}", _panel_tags(scalars, f"gains/{g}")) for g in gains]
        panels = [(p, tags) for p, tags in panels if tags]
        if not panels:
            continue
        ncol = min(3, len(panels))
        nrow = -(-len(panels) // ncol)
        fig, axes = new_figure(nrow, ncol, figsize=(4.2 * ncol, 3.0 * nrow), squeeze=False)
        for ax, (prefix, tags) in zip(axes.flat, panels, strict=False):
            for t in tags:
                s, v = scalars[t]
                ax.plot(s, v, ".-" if len(s) < 40 else "-", lw=1.2, ms=3,
                        label=t[len(prefix) + 1:] if t != prefix else None)
            ax.set_title(prefix, fontsize=9)
            ax.set_xlabel("step", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
            if len(tags) > 1:
                ax.legend(fontsize=7)
        for ax in list(axes.flat)[len(panels):]:
            ax.set_visible(False)
        fig.suptitle(f"{title}: {name}", fontsize=10)
        fig.tight_layout()
        path = out / f"{name}.png"
        atomic_savefig(fig, path, dpi=100)
        written.append(str(path))
    return written


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m agents.tbexport", description=__doc__.splitlines()[0])
    p.add_argument("run_dir", nargs="+", help="run folder (or a folder with event files); with --compare, "
                   "two or more")
    p.add_argument("--out", default=None, help="output folder (default RUN_DIR/figures); with --compare, "
                   "the PNG (default curves.png)")
    p.add_argument("--compare", action="store_true", help="one figure of the learning curves of the runs, "
                   "and their largest differences from the first run")
    args = p.parse_args(argv)
    try:
        if args.compare:
            out = Path(args.out or "curves.png")
            diffs = compare_runs(args.run_dir, out)
            print(out)
            for tag, ds in diffs.items():
                print(f"{tag}: largest difference from {Path(args.run_dir[0]).name}: "
                      + ", ".join("no common step" if d is None else f"{d:.3g}" for d in ds))
            return 0
        if len(args.run_dir) != 1:
            p.error("give one run folder (or use --compare)")
        for f in export_run(args.run_dir[0], args.out):
            print(f)
    except ValueError as exc:
        print(f"tbexport: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
