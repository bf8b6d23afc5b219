"""Figures like the paper's Figures 5-12, from recorded :class:`SimResult` s, and
:func:`new_figure`, the one way the project's figure code makes a figure.

matplotlib is imported inside the functions, so importing ``exo_gym`` never pays
for it.  Library code never selects a backend: :func:`new_figure` draws with Agg
through a canvas of its own, outside pyplot, so it works whatever backend the user
or the environment chose (and leaves no figure open in pyplot).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from exo_gym.control.registry import colour, label
from exo_gym.io import atomic_savefig
from exo_gym.physics.model import JOINT_LABELS

__all__ = ["new_figure", "tracking_figure", "signal_figure", "comparison_figures"]


def new_figure(nrows: int = 1, ncols: int = 1, *, figsize=None, **subplots) -> tuple[Any, Any]:
    """A figure with an Agg canvas of its own and its axes, without pyplot or a global backend.

    Parameters
    ----------
    nrows, ncols : int
        Axes grid, as :meth:`matplotlib.figure.Figure.subplots`.
    figsize : (float, float), optional
        Size in inches (matplotlib's default if None).
    **subplots
        Further :meth:`~matplotlib.figure.Figure.subplots` arguments (``sharex``,
        ``squeeze``, ``gridspec_kw``, ...).

    Returns
    -------
    fig : matplotlib.figure.Figure
        Save it with ``fig.savefig`` (or :func:`exo_gym.io.atomic_savefig`); nothing to close.
    axes : matplotlib.axes.Axes or numpy.ndarray of them
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, **subplots)


def tracking_figure(results: dict, title: str):
    """Desired and actual joint angles (top) and tracking errors (bottom)."""
    fig, axes = new_figure(2, 3, figsize=(14, 6.5), sharex=True)
    first = next(iter(results.values()))
    for j in range(3):
        ax = axes[0, j]
        ax.plot(first.t, np.degrees(first.q_d[:, j]), "k--", lw=1.2, label="reference")
        for c, r in results.items():
            ax.plot(r.t, np.degrees(r.q[:, j]), color=colour(c), lw=0.8, label=label(c))
            axes[1, j].plot(r.t, np.degrees(r.q_d[:, j] - r.q[:, j]), color=colour(c), lw=0.6,
                            label=label(c))
        ax.set_title(f"{JOINT_LABELS[j]}")
        ax.set_ylabel("angle (deg)")
        axes[1, j].set_ylabel("error q_d - q (deg)")
        axes[1, j].set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def signal_figure(results: dict, signal: str, ylabel: str, title: str, last: float | None = None):
    """Sliding variables or torques per joint; ``last`` zooms on the final seconds."""
    fig, axes = new_figure(3, 1, figsize=(11, 8), sharex=True)
    for j in range(3):
        for c, r in results.items():
            t = r.t
            y = getattr(r, signal)[:, j]
            if last is not None:
                keep = t >= t[-1] - last
                t, y = t[keep], y[keep]
            axes[j].plot(t, y, color=colour(c), lw=0.6, label=label(c))
        axes[j].set_ylabel(f"{JOINT_LABELS[j]} {ylabel}")
    axes[-1].set_xlabel("time (s)")
    axes[0].legend(fontsize=8, loc="upper right")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def comparison_figures(results: dict, reference: str, out: Path) -> list[Path]:
    """Write the tracking, sliding and torque figures of one reference; return the paths."""
    out = Path(out)
    name = "Fourier" if reference == "fourier" else reference.capitalize()
    specs = [
        ("tracking", lambda: tracking_figure(results, f"Tracking, {name} reference")),
        ("sliding", lambda: signal_figure(results, "s", "s (rad/s)", f"Sliding variables, {name} reference")),
        ("torque", lambda: signal_figure(results, "tau", "torque (Nm)",
                                         f"Control torques, {name} reference")),
        ("torque-zoom", lambda: signal_figure(results, "tau", "torque (Nm)",
                                              f"Control torques, last 1 s, {name} reference", last=1.0)),
        ("sliding-zoom", lambda: signal_figure(results, "s", "s (rad/s)",
                                               f"Sliding variables, last 1 s, {name} reference", last=1.0)),
    ]
    paths = []
    for kind, make in specs:
        p = out / f"{reference.replace(':', '-')}-{kind}.png"   # schwartz:free: no ':' in file names
        atomic_savefig(make(), p, dpi=110)
        paths.append(p)
    return paths
