"""TensorBoard scalars of a run exported to PNG with matplotlib (the README's "screenshots").

``python -m agents.tbexport RUN_DIR [--out DIR]`` reads every event file under
``RUN_DIR/tb`` (a resumed run has several; steps are merged, the later file
wins on a repeated step) with TensorBoard's ``EventAccumulator`` and writes
``training.png`` (SB3's scalars), ``exo_metrics.png`` (per-joint RMSE, CI,
EN, J and failure rate of the training episodes), ``gains.png`` (the gains
the policy puts out) and ``eval.png`` (the held-out evaluations).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

__all__ = ["load_scalars", "export_run", "FIGURES"]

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


def _panel_tags(scalars: dict, prefix: str) -> list[str]:
    order = {"hip": 0, "knee": 1, "ankle": 2}
    tags = [t for t in scalars if t == prefix or t.startswith(prefix + "/")]
    return sorted(tags, key=lambda t: (order.get(t.rsplit("/", 1)[-1], 3), t))


def export_run(run_dir, out=None, title: str | None = None) -> list[str]:
    """Write the PNGs of :data:`FIGURES` for a run; returns their paths (figures with no data skipped)."""
    from exo_gym.analysis.figures import new_figure
    from exo_gym.io import atomic_savefig

    run_dir = Path(run_dir)
    logdir = run_dir / "tb" if (run_dir / "tb").is_dir() else run_dir
    scalars = load_scalars(logdir)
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
    p.add_argument("run_dir", help="run folder (or a folder with event files)")
    p.add_argument("--out", default=None, help="output folder (default RUN_DIR/figures)")
    args = p.parse_args(argv)
    try:
        for f in export_run(args.run_dir, args.out):
            print(f)
    except ValueError as exc:
        print(f"tbexport: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
