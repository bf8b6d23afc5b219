"""``README.md`` of a run folder: what was trained, how the held-out evaluations went, its files."""

from __future__ import annotations

from pathlib import Path

from exo_gym.io import atomic_write_text

from .files import STATS_FILE

__all__ = ["write_readme"]


def _evaluations(conf: dict, history: list) -> list[str]:
    """The table of the held-out evaluations during training: untrained, best and last."""
    best_row = min(history, key=lambda h: h["J_mean"])
    first, last = history[0], history[-1]
    lines = ["## Held-out evaluation during training (callback seeds)", "",
             f"{len(history)} evaluations on {conf['exo_gym']['eval_episodes']} callback seeds: "
             f"at step 0, every {conf.get('eval_every')} steps and at the end. "
             "`best/` holds the best of them.", "",
             "| | steps | mean J | CVaR90 J | failure rate |", "|---|---:|---:|---:|---:|"]
    for label, h in (("untrained", first), ("best", best_row), ("last", last)):
        lines.append(f"| {label} | {h['timesteps']} | {h['J_mean']:.4f} | {h['J_cvar90']:.4f} | "
                     f"{h['failure_rate']:.3f} |")
    return [*lines, ""]


def write_readme(run_dir: Path, conf: dict, history: list, figures: list, interrupted: bool,
                 best: dict | None = None) -> None:
    """Write ``run_dir/README.md``.

    Parameters
    ----------
    run_dir : Path
        The run folder.
    conf : dict
        Its configuration, with the status, steps and wall time of the run's end.
    history : list of dict
        The held-out evaluations during training (:attr:`HeldOutEvalCallback.history`).
    figures : list of str
        The figures exported from TensorBoard.
    interrupted : bool
        Whether Ctrl-C or SIGTERM stopped the run (then there is no final model).
    best : dict, optional
        ``best/model.json``.
    """
    best = best or {}
    lines = [f"# Training run `{run_dir.name}`", "",
             f"- mode `{conf['mode']}`, controller `{conf['controller']}`, scenario `{conf['scenario']}`, "
             f"seed {conf['seed']}",
             f"- steps {conf.get('num_timesteps')} of {conf['timesteps']} requested ({conf['n_envs']} envs; "
             "PPO trains whole rollouts of n_steps x n_envs), "
             f"wall time {conf.get('wall_time_s')} s, status {conf.get('status')}",
             "- commands: " + "; ".join(f"`{c}`" for c in conf.get("commands", [])) if conf.get("commands")
             else "- commands: (API call)", ""]
    if history:
        lines += _evaluations(conf, history)
    known = best.get("timesteps") is not None and best.get("eval_J_mean") is not None
    best_line = (f"- `best/`: the best held-out model, saved at step {best['timesteps']} "
                 f"(J {best['eval_J_mean']:.4g}); `exo-gym evaluate --model RUN` loads it" if known
                 else "- `best/`: best held-out model")
    lines += ["## Files", "", f"- `model.zip`, `model.json`, `{STATS_FILE}`: final model, step "
              f"{conf.get('num_timesteps')}" if not interrupted
              else "- interrupted: resume with `exo-gym train --resume " + str(run_dir) + "`",
              best_line, "- `checkpoint/`: last checkpoint",
              "- `tb/`: TensorBoard (`tensorboard --logdir " + str(run_dir / "tb") + "`)",
              "- `eval_history.csv`", ""]
    if figures:
        lines += ["## Figures", ""] + [f"- `{f}`" for f in figures] + [""]
    lines += ["Evaluate: `exo-gym evaluate --model " + str(run_dir) + " --episodes 100 --seed 0`", ""]
    atomic_write_text(run_dir / "README.md", "\n".join(lines))
