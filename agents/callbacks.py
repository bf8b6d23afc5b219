"""stable-baselines3 callbacks of ``exo-gym train``: metrics, held-out evaluation, checkpoints, progress.

* :class:`ExoMetricsCallback` logs, per rollout, the mean per-joint RMSE, CI
  and EN of the episodes that ended, their J and failure rate, and the gains
  the policy put out (means per gain and joint, and histograms).
* :class:`HeldOutEvalCallback` evaluates the deterministic policy on fixed
  held-out scenario seeds every ``eval_freq`` steps, logs it, keeps an
  evaluation history (CSV and JSON) and saves the best model.
  It also evaluates when training ends, so the last model is always one of the candidates
  for ``best/``.
* :class:`CheckpointCallback` saves model, ``VecNormalize`` statistics and
  the step count every ``save_freq`` steps.
* :class:`ProgressBarCallback` is a tqdm bar on stderr (SB3's own needs ``rich``) over the
  requested steps: it shows a percentage and stops at 100 % (PPO trains in whole rollouts, so
  it may run a few steps past the request).

Every file is written atomically (a temporary name in the same folder, then
``os.replace``), so an interrupted run never leaves a half-written file.
"""

from __future__ import annotations

import contextlib
import csv
import io
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from exo_gym.control.gainspace import JOINTS
from exo_gym.io import atomic_write_json, atomic_write_text, read_json

# the run's file formats live in agents.files; re-exported here, where they used to be
from .files import FrozenObsNorm, load_vecnormalize_stats, save_model_atomic, save_vecnormalize_atomic

__all__ = ["ExoMetricsCallback", "HeldOutEvalCallback", "CheckpointCallback", "ProgressBarCallback",
           "TimeLimitCallback",
           "save_model_atomic", "save_vecnormalize_atomic", "load_vecnormalize_stats", "FrozenObsNorm",
           "METRIC_TAGS"]

#: info key -> short TensorBoard name
METRIC_TAGS = {"rmse_deg": "rmse_deg", "chattering_index": "ci", "control_energy": "en"}


def _per_joint(v) -> np.ndarray:
    return np.broadcast_to(np.asarray(v, dtype=float), (3,))


class ExoMetricsCallback(BaseCallback):
    """Per-rollout means of the episode metrics and of the gains the policy outputs.

    Parameters
    ----------
    to_gain_array : callable, optional
        Maps clipped actions (B, dim) to gain arrays (B, NGAIN, 3) (``GainSpace.to_array``);
        without it the gains are read from ``info["gains"]``.
    gain_names : sequence of str
        Free gains to log; ``gain_rows`` are their rows in the gain array (default 0, 1, ...).
    objective : callable, optional
        ``(rmse (n,3), ci (n,3), en (n,3), failed (n,)) -> J (n,)``, the shared
        objective; episodes' J are logged if given.
    histograms : bool
        Also log a histogram of each free gain's values over the rollout.
    """

    def __init__(self, gain_names=(), to_gain_array: Callable | None = None,
                 objective: Callable | None = None, histograms: bool = True, verbose: int = 0,
                 gain_rows=None) -> None:
        super().__init__(verbose)
        self.gain_names = tuple(gain_names)
        self._rows = list(range(len(self.gain_names)) if gain_rows is None else gain_rows)
        self.to_gain_array = to_gain_array
        self.objective = objective
        self.histograms = histograms
        self._reset()

    def _reset(self) -> None:
        self._ep = {k: [] for k in METRIC_TAGS}
        self._failed: list[bool] = []
        self._gains: list[np.ndarray] = []
        self._actions: list[np.ndarray] = []

    def _on_rollout_start(self) -> None:
        self._reset()

    def _on_step(self) -> bool:
        # per step only list appends: the actions are mapped to gains once per rollout (the map is
        # per row, so the numbers are those of a per-step map), and only the envs whose episode
        # ended are looked at (NativeVecEnv(infos="ended") gives the others empty dicts)
        loc = self.locals
        infos = loc.get("infos", ())
        dones = loc.get("dones")
        if self.gain_names:
            acts = loc.get("clipped_actions")
            if self.to_gain_array is not None and acts is not None:
                self._actions.append(acts)       # a new array every step (SB3 clips into a copy)
            else:
                for info in infos:
                    g = info.get("gains")
                    if g:
                        self._gains.append(np.stack([_per_joint(g[n]) for n in self.gain_names])[None])
        ended = () if dones is None else np.flatnonzero(dones)
        for i in ended:
            info = infos[i]
            if "rmse_deg" in info:
                for k in METRIC_TAGS:
                    self._ep[k].append(_per_joint(info[k]))
                self._failed.append(bool(info.get("failed", False)))
        return True

    def _rollout_gains(self) -> None:
        """The gains of the actions collected in this rollout (one batched map)."""
        if self._actions:
            u = np.clip(np.concatenate([np.asarray(a, dtype=float) for a in self._actions]), -1.0, 1.0)
            self._gains.append(self.to_gain_array(u)[:, self._rows, :])
            self._actions = []

    def _on_rollout_end(self) -> None:
        rec = self.logger.record
        self._rollout_gains()
        if self._failed:
            vals = {k: np.array(v) for k, v in self._ep.items()}
            failed = np.array(self._failed)
            ok = ~failed
            for k, tag in METRIC_TAGS.items():
                src = vals[k][ok] if ok.any() else vals[k]
                for j, joint in enumerate(JOINTS):
                    rec(f"exo/{tag}/{joint}", float(np.mean(src[:, j])))
            rec("exo/failure_rate", float(failed.mean()))
            rec("exo/episodes", len(failed))
            if self.objective is not None:
                jv = np.asarray(self.objective(vals["rmse_deg"], vals["chattering_index"],
                                               vals["control_energy"], failed))
                rec("exo/J", float(jv.mean()))
        if self._gains:
            g = np.concatenate(self._gains)            # (n, n_free, 3)
            for i, name in enumerate(self.gain_names):
                for j, joint in enumerate(JOINTS):
                    rec(f"gains/{name}/{joint}", float(g[:, i, j].mean()))
                if self.histograms:
                    rec(f"gains_hist/{name}", g[:, i, :].mean(axis=1).astype(np.float32),
                        exclude=("stdout", "log", "json", "csv"))


class HeldOutEvalCallback(BaseCallback):
    """Deterministic evaluation on fixed held-out seeds; keeps the best model.

    The policy is evaluated at step 0, every ``eval_freq`` steps and when training ends;
    ``best/`` is the best of all of these (the final model included).  Evaluations happen at
    the start of a rollout, after PPO's update of the rollout before: the model evaluated at
    step ``t`` is the one trained on the first ``t`` steps (mid-rollout, it would be the one of
    the rollout's start under a later step count).

    Parameters
    ----------
    evaluate : callable
        ``evaluate(model) -> dict`` with at least ``J_mean`` and per-joint
        ``rmse_deg``, ``chattering_index``, ``control_energy`` means (lists of 3),
        ``J_cvar90`` and ``failure_rate`` (see :func:`agents.evaluate.summary_row`).
    eval_freq : int
        Environment steps (all envs together) between evaluations.
    run_dir : path
        Where ``eval_history.csv/json`` go.
    save_best : callable
        ``save_best(model, row)`` stores the current model as the best one (``row``: its
        evaluation, with ``timesteps``).
    start_step : int, optional
        A resumed run's step: evaluations recorded after it (a run that crashed after its last
        checkpoint) are dropped from the history.
    best : float, optional
        The held-out J of the model in ``best/`` (a resumed run), if known.
    on_evaluation : callable, optional
        ``on_evaluation(model, row)`` after each evaluation is recorded (e.g. a sweep reporting it
        to Ray Tune, whose scheduler may then stop the run).
    """

    def __init__(self, evaluate: Callable, eval_freq: int, run_dir, save_best: Callable,
                 verbose: int = 0, start_step: int | None = None, best: float | None = None,
                 on_evaluation: Callable | None = None) -> None:
        super().__init__(verbose)
        self.evaluate = evaluate
        self.on_evaluation = on_evaluation
        self.eval_freq = int(eval_freq)
        self.run_dir = Path(run_dir)
        self.save_best = save_best
        self.history: list[dict] = []
        hist = self.run_dir / "eval_history.json"
        if hist.exists():   # resumed run: keep the history and the best value
            h = read_json(hist, "evaluation history")
            if not isinstance(h, list) or not all(isinstance(r, dict) and "J_mean" in r and "timesteps" in r
                                                  for r in h):
                raise ValueError(f"evaluation history {hist}: expected a list of evaluations")
            self.history = [r for r in h if start_step is None or r["timesteps"] <= start_step]
        known = [r["J_mean"] for r in self.history if r["J_mean"] is not None]
        self.best = min([*known, *([best] if best is not None else [])], default=np.inf)
        self._last = self.history[-1]["timesteps"] if self.history else None
        self._t0 = time.time()

    def _on_training_start(self) -> None:
        if self._last is None:   # evaluate the untrained policy first: the baseline of the curve
            self._evaluate()

    def _on_rollout_start(self) -> None:
        self.num_timesteps = self.model.num_timesteps
        if self.num_timesteps - (self._last or 0) >= self.eval_freq:
            self._evaluate()

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        # the final model is always evaluated: a short run is not judged by its untrained policy
        self.num_timesteps = self.model.num_timesteps
        if self._last != self.num_timesteps:
            self._evaluate()

    def _evaluate(self) -> None:
        self._last = self.num_timesteps
        row = self.evaluate(self.model)
        row = {"timesteps": int(self.num_timesteps), "wall_time_s": round(time.time() - self._t0, 2), **row}
        rec = self.logger.record
        rec("eval/J_mean", row["J_mean"])
        rec("eval/J_cvar90", row["J_cvar90"])
        rec("eval/failure_rate", row["failure_rate"])
        for k, tag in METRIC_TAGS.items():
            for j, joint in enumerate(JOINTS):
                rec(f"eval/{tag}/{joint}", row[k][j])
        row["best"] = bool(row["J_mean"] < self.best)
        if row["best"]:
            self.best = row["J_mean"]
            self.save_best(self.model, row)
        rec("eval/best_J_mean", self.best)
        self.history.append(row)
        self._write_history()
        self.logger.dump(self.num_timesteps)
        if self.on_evaluation is not None:
            self.on_evaluation(self.model, row)

    def _write_history(self) -> None:
        atomic_write_json(self.run_dir / "eval_history.json", self.history)
        buf = io.StringIO()
        flat = []
        for h in self.history:
            r = {k: v for k, v in h.items() if not isinstance(v, list)}
            for k, tag in METRIC_TAGS.items():
                for j, joint in enumerate(JOINTS):
                    r[f"{tag}_{joint}"] = h[k][j]
            flat.append(r)
        w = csv.DictWriter(buf, fieldnames=list(flat[0]))
        w.writeheader()
        w.writerows(flat)
        atomic_write_text(self.run_dir / "eval_history.csv", buf.getvalue())


class CheckpointCallback(BaseCallback):
    """Calls ``save(model)`` every ``save_freq`` environment steps (all envs together)."""

    def __init__(self, save: Callable, save_freq: int, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.save = save
        self.save_freq = int(save_freq)
        self._last = None

    def _on_training_start(self) -> None:
        self._last = self.num_timesteps

    def _on_step(self) -> bool:
        if self.num_timesteps - self._last >= self.save_freq:
            self._last = self.num_timesteps
            self.save(self.model)
        return True


class ProgressBarCallback(BaseCallback):
    """A tqdm progress bar over the run's requested steps, on stderr when it is a terminal
    (:func:`exo_gym.progress.bar`).

    It counts to ``total`` and no further: PPO collects whole rollouts of ``n_steps x n_envs``
    steps, so the last one may end past the request; the bar then stands at 100 %.  Every
    update is drawn (``miniters=1``: tqdm's adaptive skipping, tuned on fast early steps, would
    leave it at 0 % until the end) and its clock is redrawn every second, so it moves through
    the held-out evaluations that pause the steps."""

    def __init__(self, total: int, initial: int = 0, desc: str = "train") -> None:
        super().__init__(0)
        self.total, self.initial, self.desc = int(total), min(int(initial), int(total)), desc
        self.bar = None
        self._redraw = contextlib.ExitStack()

    def _on_training_start(self) -> None:
        from exo_gym.progress import bar, ticking

        # leave: the closed bar stays as the line of steps trained
        self.bar = bar(self.total, self.desc, unit="step", initial=self.initial, miniters=1, leave=True)
        self._redraw.enter_context(ticking(self.bar))

    def _advance(self) -> None:
        n = min(int(self.num_timesteps), self.total)
        if n > self.bar.n:
            self.bar.update(n - self.bar.n)

    def _on_step(self) -> bool:
        self._advance()
        return True

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self._advance()
            self.close()

    def close(self) -> None:
        """Close the bar (also after Ctrl-C); idempotent."""
        self._redraw.close()
        if self.bar is not None and not self.bar.disable:
            self.bar.close()


class TimeLimitCallback(BaseCallback):
    """Stops training (cleanly: the run is saved as completed) after ``seconds`` of wall time."""

    def __init__(self, seconds: float) -> None:
        super().__init__(0)
        self.seconds = float(seconds)
        self.t0 = time.time()
        self.hit = False

    def _on_training_start(self) -> None:
        self.t0 = time.time()

    def _on_step(self) -> bool:
        if time.time() - self.t0 >= self.seconds:
            self.hit = True
            return False
        return True
