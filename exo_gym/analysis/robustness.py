"""Monte Carlo robustness report of the controllers over a scenario (``exo-gym robustness``,
whose command line is :mod:`exo_gym.cli.robustness`).

Runs ``--episodes`` seeded episodes of a :class:`~exo_gym.sim.scenario.Scenario` per controller
on the current backend (:func:`exo_gym.sim.backend.current_backend`: this machine's cores or a
Ray cluster), in blocks of ``--chunk`` episodes, and one episode of the ``nominal`` scenario per
controller (nominal is deterministic) so that the report shows how RMSE and CI change from
nominal to the scenario.

Streaming
    The blocks are merged as they arrive, in index order, into one
    :class:`~exo_gym.sim.stats.RunningSummary` per controller; no per-episode array is kept, so
    a million episodes need a few tens of MB (the CVaR tail).  ``episodes.csv`` (one row per
    controller and episode) is written only when asked (``save_episodes``), streamed to disk.
    One progress bar on stderr counts the episodes of every controller as the blocks arrive.

Seeds
    Episode ``i`` uses seed ``numpy.random.SeedSequence(S).generate_state(N)[i]``
    (a uint32; :func:`exo_gym.sim.stats.episode_seeds`).  The first ``k`` seeds do
    not depend on ``N``, and every controller sees the same ``N`` episodes (common
    random numbers: a paired comparison).  ``episodes.csv`` lists them.

Statistics
    Per controller and joint: mean and std (Welford's update, episode by episode), worst
    (max: larger is worse for all four metrics) and CVaR at 90% of RMSE, CI, EN and the
    high-frequency torque share, over the episodes that completed.  Failed episodes stop early,
    so their metrics cover a shorter time; they are counted in the failure rate instead, with an
    exact (Clopper-Pearson) 95 % interval, and per reason with its interval.  The numbers do not
    depend on the block size, the backend or the number of workers.

Checkpoints
    With a ``checkpoint_dir``, the partial summaries are saved there (``checkpoint.npz`` and
    ``checkpoint.json``: arrays and JSON, no pickle) every ``checkpoint_every`` seconds and when
    the run stops early (Ctrl-C, an error); ``resume=True`` continues from them, and the result
    is byte-identical to an uninterrupted run's.  The checkpoint records every option that
    changes the results (:func:`study_options`) and is refused for others.  It is removed when
    the study completes.

Outputs (under ``runs/robustness-<scenario>-<seed>/`` or ``--out``)
    ``results.json`` (the object ``--json`` prints), ``report.md``, ``summary.csv``,
    ``episodes.csv`` (``--save-episodes``) and ``box_<metric>.png`` (:func:`write_report`; the
    boxes show the first :data:`~exo_gym.sim.stats.PREFIX_SAMPLE` episodes, as their titles say
    when there are more).  These depend only on the options: the same options give the same
    files, byte for byte.  Wall time and the backend are kept out of them: the command puts them
    on stderr and in ``timing.json``, the one file outside that guarantee.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import time
from pathlib import Path

import numpy as np

from exo_gym.analysis.checkpoint import (
    CHECKPOINT_JSON,
    CHECKPOINT_NPZ,
    Checkpoint,
    canonical,
    interrupt_deferred,
)
from exo_gym.analysis.figures import new_figure
from exo_gym.io import (
    atomic_savefig,
    atomic_write_text,
)
from exo_gym.physics.model import JOINTS
from exo_gym.sim.stats import CVAR_ALPHA, PREFIX_SAMPLE, RunningSummary, clopper_pearson, episode_seeds

__all__ = ["robustness", "study_options", "Checkpoint", "results_json", "markdown", "summary_csv",
           "box_figures", "write_report", "report_files", "STAT_METRICS", "SEED_RULE", "CONFIDENCE",
           "INTERVAL", "CHECKPOINT_JSON", "CHECKPOINT_NPZ", "EPISODES_CSV"]

#: Metrics summarised, with their labels and units.
STAT_METRICS = {"rmse_deg": ("RMSE", "deg"), "chattering_index": ("CI", "Nm"),
                "control_energy": ("EN", "Nm s"), "hf_share": ("HF share", "-")}
SEED_RULE = "numpy.random.SeedSequence(seed).generate_state(episodes)[i] (uint32)"
#: Confidence of the failure-rate intervals, and how they are computed.
CONFIDENCE = 0.95
INTERVAL = "Clopper-Pearson (exact binomial)"
EPISODES_CSV = "episodes.csv"
_CHECKPOINT_FORMAT = 1
_EPISODE_KEYS = (*STAT_METRICS, "max_torque")


def _floats(a) -> list:
    return [float(v) for v in np.asarray(a, dtype=float)]


def _ratio(a, b) -> list:
    """a / b per joint (None where b is 0)."""
    return [None if bv == 0 else float(av / bv) for av, bv in zip(a, b, strict=True)]


def _columns(key: str) -> slice:
    """The summary's columns of metric ``key`` (three joints per metric, in STAT_METRICS order)."""
    i = list(STAT_METRICS).index(key)
    return slice(3 * i, 3 * i + 3)


def _summary_sizes(episodes: int) -> dict:
    """The sizes of a study's summary of ``episodes`` episodes (what a resumed checkpoint must declare)."""
    return {"columns": 3 * len(STAT_METRICS), "total": int(episodes), "worst_columns": 3,
            "alpha": CVAR_ALPHA, "sample": min(PREFIX_SAMPLE, int(episodes))}


def _new_summary(episodes: int) -> RunningSummary:
    return RunningSummary(3 * len(STAT_METRICS), episodes, worst_columns=3, alpha=CVAR_ALPHA)


# --- options, checkpoints -------------------------------------------------------------


def _inputs_digest(cfg) -> str:
    """sha256 of the numbers a config hands the kernel (catches e.g. a changed reference CSV)."""
    h = hashlib.sha256()
    for a in (cfg.cfg, cfg.nom_vec, *cfg.ref_args()):
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _plan(controllers, scenario, sim_kwargs, gains):
    """(scenario, settings, per controller (gains object, kernel array), inputs digest)."""
    from exo_gym.sim.config import SimConfig
    from exo_gym.sim.scenario import get_scenario

    sc = get_scenario(scenario)
    settings, per, h = None, {}, hashlib.sha256()
    for name in controllers:
        cfg = SimConfig(controller=name, scenario=sc, **sim_kwargs)
        per[name] = cfg.gains_array(gains)
        if settings is None:
            settings = {k: v for k, v in cfg.settings().items() if k not in ("controller", "scenario")}
        h.update(_inputs_digest(cfg).encode())
    return sc, settings, per, h.hexdigest()


def study_options(controllers, scenario, episodes: int, seed: int, sim_kwargs: dict | None = None,
                  gains=None, save_episodes: bool = False) -> dict:
    """Every option that changes a study's results, as strict-JSON data: what a checkpoint
    records and :meth:`Checkpoint.read` compares.  The block size, the backend and its workers
    are not among them (the results do not depend on them)."""
    import exo_gym

    sc, settings, per, digest = _plan(controllers, scenario, dict(sim_kwargs or {}), gains)
    return canonical({"format": _CHECKPOINT_FORMAT, "exo_gym": exo_gym.__version__,
                       "controllers": list(controllers), "scenario": sc.to_dict(), "episodes": int(episodes),
                       "seed": int(seed), "settings": settings,
                       "gains": {n: g.to_dict() for n, (g, _) in per.items()},
                       "kernel_inputs_sha256": digest, "save_episodes": bool(save_episodes)})


def _close(it) -> None:
    close = getattr(it, "close", None)
    if close is not None:
        close()


class _EpisodeRows:
    """``episodes.csv`` streamed to ``<name>.partial`` block by block and renamed at the end."""

    def __init__(self, path: Path, resume_bytes: int | None):
        self.path = Path(path)
        self.partial = self.path.with_name(self.path.name + ".partial")
        if resume_bytes is None:
            self.fh = open(self.partial, "wb")
            self.fh.write(self._text([["controller", "episode", "seed",
                                       *[f"{k}_{j}" for k in _EPISODE_KEYS for j in JOINTS],
                                       "failed", "fail_reason", "fail_time"]]))
        else:
            size = self.partial.stat().st_size if self.partial.is_file() else -1
            if size < resume_bytes:
                raise ValueError(f"--resume: {self.partial} is missing or shorter than the checkpoint "
                                 "says; start again with --overwrite")
            self.fh = open(self.partial, "r+b")
            self.fh.truncate(resume_bytes)
            self.fh.seek(resume_bytes)

    @staticmethod
    def _text(rows) -> bytes:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerows(rows)
        return buf.getvalue().encode("utf-8")

    def write(self, name: str, start: int, seeds, m) -> None:
        failed = np.asarray(m.failed, dtype=bool)
        cols = [np.asarray(getattr(m, k), dtype=float) for k in _EPISODE_KEYS]
        rows = []
        for i in range(failed.size):
            vals = [repr(float(c[i, j])) for c in cols for j in range(3)]
            rows.append([name, start + i, seeds[start + i], *vals, int(failed[i]), m.fail_reason[i],
                         repr(float(m.fail_time[i])) if failed[i] else ""])
        self.fh.write(self._text(rows))

    def sync(self) -> int:
        """Flush to disk; the bytes written so far."""
        self.fh.flush()
        os.fsync(self.fh.fileno())
        return self.fh.tell()

    def finish(self) -> Path:
        self.sync()
        self.fh.close()
        os.replace(self.partial, self.path)
        return self.path

    def close(self) -> None:
        if not self.fh.closed:
            self.fh.close()


def _merge(s: RunningSummary, start: int, m) -> None:
    values = np.concatenate([np.asarray(getattr(m, k), dtype=float) for k in STAT_METRICS], axis=1)
    s.update(values, m.failed, m.fail_reason, m.fail_time, m.max_torque, start=start)


# --- the study ------------------------------------------------------------------------


def robustness(controllers, scenario, episodes: int, seed: int, sim_kwargs: dict | None = None,
               gains=None, chunk: int = 50, progress: bool = True, *, save_episodes=None,
               checkpoint_dir=None, checkpoint_every: float = 30.0,
               resume: bool = False) -> tuple[dict, dict]:
    """Run the Monte Carlo study on the current backend (this machine's cores without one).

    Parameters
    ----------
    controllers : sequence of controller names
    scenario : Scenario, preset name or JSON path
    episodes, seed : int
        Number of episodes and the seed they are derived from (:func:`episode_seeds`).
    sim_kwargs : dict, optional
        Further :class:`~exo_gym.sim.config.SimConfig` settings (duration, dt, ...).
    gains : optional
        Gains for a single controller (Table 3 by default).
    chunk : int
        Episodes per block: one batch-kernel call locally, one task on Ray.  The results do
        not depend on it.
    progress : bool
        A progress bar on stderr.
    save_episodes : path, optional
        Write ``episodes.csv`` there (streamed; renamed into place at the end).
    checkpoint_dir : path, optional
        Save a :class:`Checkpoint` there every ``checkpoint_every`` seconds (0: after every
        block) and when the study stops early; removed when it completes.
    resume : bool
        Continue from the checkpoint in ``checkpoint_dir`` (made with the same options).

    Returns
    -------
    result : dict
        The JSON-ready report (deterministic for fixed arguments).
    raw : dict
        Per controller its :class:`~exo_gym.sim.stats.RunningSummary` (``"summary"``) and the
        nominal metrics (``"nominal"``), for tables and figures.
    """
    from exo_gym.progress import bar as progress_bar
    from exo_gym.sim.backend import LocalBackend, current_backend

    _check_arguments(controllers, episodes, seed, chunk, gains, checkpoint_dir, resume)
    controllers = list(controllers)
    sim_kwargs = dict(sim_kwargs or {})
    sc, settings, per, _ = _plan(controllers, scenario, sim_kwargs, gains)
    ckpt = None
    if checkpoint_dir is not None:
        ckpt = Checkpoint(checkpoint_dir, study_options(controllers, sc, episodes, seed, sim_kwargs, gains,
                                                        save_episodes=save_episodes is not None))
    summaries, csv_bytes = _resumed(ckpt, controllers, save_episodes, episodes) if resume else ({}, None)
    seeds = episode_seeds(seed, episodes)     # once for every controller (prefix-stable in N)
    rows = _EpisodeRows(Path(save_episodes), csv_bytes) if save_episodes is not None else None
    backend = current_backend()
    own = backend is None
    if own:
        backend = LocalBackend()
    bar = progress_bar(episodes * len(controllers), f"robustness {sc.name}", unit="ep", disable=not progress,
                       initial=sum(s.count for s in summaries.values()))
    study = _Study(summaries, ckpt, rows, bar, checkpoint_every)
    nominals = {}
    try:
        for name in controllers:
            nominals[name] = _run_controller(study, backend, name, sc, per[name], seeds, episodes, chunk,
                                             sim_kwargs)
    except BaseException:
        study.save_stopped()
        raise
    finally:
        bar.close()
        if own:
            backend.close()
    out = {name: _summarise(summaries[name], nominals[name], per[name][0]) for name in controllers}
    result = {"command": "robustness", "scenario": sc.to_dict(),
              "episodes": episodes, "seed": seed, "seed_rule": SEED_RULE, "cvar_alpha": CVAR_ALPHA,
              "statistics_over": "completed episodes",
              "failure_interval": {"method": INTERVAL, "confidence": CONFIDENCE},
              "settings": settings, "controllers": out}
    study.finish()
    raw = {name: {"summary": summaries[name], "nominal": nominals[name]} for name in controllers}
    return result, raw


# --- the steps of the study -----------------------------------------------------------


def _check_arguments(controllers, episodes, seed, chunk, gains, checkpoint_dir, resume) -> None:
    """Refuse options that cannot make a study, before any work."""
    if episodes <= 0:
        raise ValueError(f"episodes must be > 0, got {episodes}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    if chunk <= 0:
        raise ValueError(f"--chunk must be > 0, got {chunk}")
    if gains is not None and len(controllers) != 1:
        raise ValueError("gains need a single controller (not 'all')")
    if resume and checkpoint_dir is None:
        raise ValueError("resume needs a checkpoint_dir")


def _resumed(ckpt: Checkpoint, controllers, save_episodes, episodes: int) -> tuple[dict, int | None]:
    """The summaries a checkpoint holds, per controller, and the bytes of ``episodes.csv`` it covers."""
    meta, arrays = ckpt.load()
    summaries = {}
    for name in controllers:
        if name in meta["summaries"]:
            pre = f"c{list(meta['summaries']).index(name)}."
            part = {k[len(pre):]: v for k, v in arrays.items() if k.startswith(pre)}
            try:
                summaries[name] = RunningSummary.from_state(part, meta["summaries"][name],
                                                            like=_summary_sizes(episodes))
            except ValueError as exc:
                raise ValueError(f"--resume: {ckpt.json_path}: summaries.{name}: {exc}") from None
    csv_bytes = meta.get("episodes_csv_bytes")
    if (save_episodes is not None) != (csv_bytes is not None):
        raise ValueError("--resume: the checkpoint does not match --save-episodes")
    return summaries, csv_bytes


class _Study:
    """What a running study has merged so far: the summaries, ``episodes.csv``, the checkpoint and
    the progress bar, and whether the merged blocks are saved."""

    def __init__(self, summaries: dict, ckpt, rows, bar, checkpoint_every: float):
        self.summaries, self.ckpt, self.rows, self.bar = summaries, ckpt, rows, bar
        self.checkpoint_every = checkpoint_every
        self.unsaved = self.merging = False
        self.last = time.monotonic()

    def save(self) -> None:
        with interrupt_deferred():
            self.ckpt.save(self.summaries, self.rows.sync() if self.rows is not None else None)
            self.unsaved, self.last = False, time.monotonic()

    def merge(self, name: str, s: RunningSummary, start: int, seeds, m) -> None:
        """Merge one block (episodes ``start`` on) and save a checkpoint when one is due."""
        with interrupt_deferred():
            self.merging = True
            _merge(s, start, m)
            if self.rows is not None:
                self.rows.write(name, start, seeds, m)
            self.merging, self.unsaved = False, True
            self.bar.update(len(m))
        if self.ckpt is not None and time.monotonic() - self.last >= self.checkpoint_every:
            self.save()

    def save_stopped(self) -> None:
        """The study stopped early: a stop between blocks leaves whole blocks merged, save them
        (not a half-merged one)."""
        try:
            if self.ckpt is not None and self.unsaved and not self.merging:
                self.save()
        finally:
            if self.rows is not None:
                self.rows.close()

    def finish(self) -> None:
        """The study completed: ``episodes.csv`` into place, the checkpoint removed."""
        if self.rows is not None:
            self.rows.finish()
        if self.ckpt is not None:
            self.ckpt.remove()


def _run_controller(study: _Study, backend, name: str, sc, plan, seeds, episodes: int, chunk: int,
                    sim_kwargs: dict):
    """One controller's nominal episode and its missing scenario episodes, merged block by block;
    the nominal metrics."""
    from exo_gym.sim.config import SimConfig

    g, garr = plan
    nominal = SimConfig(controller=name, scenario="nominal", **sim_kwargs).run(
        g, seed=None, record=False).metrics
    s = study.summaries.setdefault(name, _new_summary(episodes))
    if s.count >= episodes:
        return nominal
    # a local config: its draw cache goes when this returns, before the next controller
    cfg = SimConfig(controller=name, scenario=sc, **sim_kwargs)
    first = s.count
    blocks = backend.map_batches(cfg, garr, seeds[first:], chunk)
    try:
        for start, m in blocks:
            study.merge(name, s, first + start, seeds, m)
    finally:
        _close(blocks)
    return nominal


def _interval(k: int, n: int) -> list:
    return list(clopper_pearson(k, n, CONFIDENCE))


def _summarise(s: RunningSummary, nom, gains) -> dict:
    n = s.count
    reasons = dict(sorted(s.fail_reasons.items()))
    stats = {k: s.summary(_columns(k)) for k in STAT_METRICS}
    nominal = {k: _floats(getattr(nom, k)) for k in STAT_METRICS}
    nominal["max_torque"] = _floats(nom.max_torque)
    nominal["failed"] = bool(nom.failed)
    nominal["fail_reason"] = nom.fail_reason
    change = {k: (None if stats[k] is None else _ratio(stats[k]["mean"], nominal[k]))
              for k in ("rmse_deg", "chattering_index")}
    return {"gains": gains.to_dict(), "nominal": nominal, "episodes": n, "completed": s.completed,
            "failed": s.failed, "failure_rate": s.failed / n, "failure_rate_ci95": _interval(s.failed, n),
            "fail_reasons": reasons,
            "fail_reasons_ci95": {r: _interval(c, n) for r, c in reasons.items()},
            "fail_time_median": s.fail_time_median(),
            "stats": stats, "mean_over_nominal": change,
            "max_torque_worst": _floats(s.worst_values())}


# --- reports ------------------------------------------------------------------


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.4g}"


def _ci(v) -> str:
    return f"[{v[0]:.3g}, {v[1]:.3g}]"


def markdown(result: dict) -> str:
    """The report's Markdown tables."""
    sc = result["scenario"]["name"]
    st = result["settings"]
    lines = [f"# Robustness: scenario `{sc}`, {result['episodes']} episodes, seed {result['seed']}", "",
             f"Reference {st['reference']['kind']}, {st['duration']:g} s per episode, dt {st['dt']:g} s, "
             f"{st['substeps']} RK4 substeps. Episode seeds: {result['seed_rule']}. "
             f"Statistics over {result['statistics_over']}; CVaR at {result['cvar_alpha']:g}. "
             f"Failure rates with {result['failure_interval']['confidence']:.0%} "
             f"{result['failure_interval']['method']} intervals.", "",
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
    conf = f"{result['failure_interval']['confidence']:.0%}"
    lines += ["", "## Failures", "",
              f"| controller | failed | rate | rate {conf} CI | median time (s) "
              f"| reasons (count, {conf} CI) |",
              "|---|---|---|---|---|---|"]
    for name, c in result["controllers"].items():
        reasons = "; ".join(f"{k}: {v} {_ci(c['fail_reasons_ci95'][k])}"
                            for k, v in c["fail_reasons"].items()) or "-"
        lines.append(f"| {name} | {c['failed']}/{c['episodes']} | {c['failure_rate']:.3g} | "
                     f"{_ci(c['failure_rate_ci95'])} | {_fmt(c['fail_time_median'])} | {reasons} |")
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


def box_figures(result: dict, raw: dict, out: Path) -> list[Path]:
    """One PNG per metric: a panel per joint, a box per controller, nominal as a cross.  The boxes
    show the completed episodes among the first :data:`~exo_gym.sim.stats.PREFIX_SAMPLE` (every
    episode of a smaller study; the title says which)."""
    paths = []
    names = list(raw)
    samples = {n: raw[n]["summary"].sample() for n in names}
    shown = min(len(samples[n][1]) for n in names) if names else 0
    what = (f"{result['episodes']} episodes" if shown >= result["episodes"]
            else f"first {shown} of {result['episodes']} episodes")
    for key, (label, unit) in STAT_METRICS.items():
        fig, axes = new_figure(1, 3, figsize=(3.2 * 3, 3.6))
        fig.subplots_adjust(left=0.08, right=0.98, bottom=0.1, top=0.84, wspace=0.3)  # fixed: fast
        cols = _columns(key)
        for j, ax in enumerate(axes):
            data = []
            for n in names:
                values, failed = samples[n]
                data.append(values[~failed, cols.start + j])
            ax.boxplot(data, tick_labels=names, showfliers=True)
            ax.plot(range(1, len(names) + 1), [result["controllers"][n]["nominal"][key][j] for n in names],
                    "rx", label="nominal")
            ax.set_title(JOINTS[j])
            if key == "chattering_index":
                ax.set_yscale("log")
            if j == 0:
                ax.set_ylabel(f"{label} ({unit})")
                ax.legend(loc="best", fontsize="small")
        fig.suptitle(f"{label}: scenario {result['scenario']['name']}, {what} "
                     f"(completed), seed {result['seed']}")
        paths.append(atomic_savefig(fig, out / f"box_{key}.png", dpi=110, metadata={"Software": None}))
    return paths


def results_json(result: dict) -> str:
    """``results.json``: the result as indented JSON (NaN refused), one trailing newline."""
    return json.dumps(result, indent=2, allow_nan=False) + "\n"


def report_files(out) -> list[Path]:
    """The files of a finished study in ``out`` (:func:`write_report`'s, ``episodes.csv`` and
    ``timing.json``): what ``--overwrite`` removes before the new study saves anything."""
    out = Path(out)
    names = ["results.json", "report.md", "summary.csv", EPISODES_CSV, "timing.json",
             *(f"box_{key}.png" for key in STAT_METRICS)]
    return [out / n for n in names]


def write_report(result: dict, raw: dict, out, figures: bool = True) -> list[Path]:
    """Write ``results.json``, ``report.md``, ``summary.csv`` and the box plots (``episodes.csv``
    is streamed by :func:`robustness` itself).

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
             atomic_write_text(out / "summary.csv", summary_csv(result))]
    if figures:
        paths += box_figures(result, raw, out)
    return paths
