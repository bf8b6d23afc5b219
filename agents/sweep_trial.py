"""A trial of ``exo-gym sweep``: one ``exo-gym train`` run in ``SWEEP/trials/trial-NNNNN``.

:func:`run_trial` is the Tune trainable.  It reports every held-out evaluation of the training
callback to Tune as ``eval_J``; a trial started again (``--resume``, a retried failure) resumes its
own run folder from its last checkpoint, and a PBT trial continues from the checkpoint Tune gives it
(another trial's run, with this trial's perturbed hyperparameters: :func:`_adopt`).
"""

from __future__ import annotations

import shlex
import shutil
import tempfile
from pathlib import Path

from exo_gym.io import atomic_write_json, read_json

from .sweep_config import METRIC, TIME_ATTR, _set_item

__all__ = ["trial_name", "run_trial"]


def trial_name(trial) -> str:
    """``trial-00003``: Tune's trial index, without the experiment's random prefix."""
    tid = trial if isinstance(trial, str) else trial.trial_id
    return "trial-" + tid.rsplit("_", 1)[-1]


def _trial_overrides(spec: dict, params: dict) -> list[str]:
    tr = spec["train"]
    items = {**tr["threads"], **tr["set"], **{k: v for k, v in params.items() if k != "seed"}}
    return [_set_item(k, v) for k, v in items.items()]


def _train_command(spec: dict, params: dict, folder: Path) -> str:
    """The ``exo-gym train`` command that runs this trial alone."""
    tr = spec["train"]
    plugins = [a for f in spec.get("plugins", []) for a in ("--plugin", f)]
    parts = ["exo-gym", *plugins, "train", "--mode", tr["mode"], "--controller", tr["controller"]]
    if tr["scenario"] is not None:
        parts += ["--scenario", tr["scenario"]]
    parts += ["--timesteps", str(tr["timesteps"])]
    if tr["n_envs"] is not None:
        parts += ["--n-envs", str(tr["n_envs"])]
    parts += ["--seed", str(params.get("seed", tr["seed"]))]
    if tr["config"]:
        parts += ["--config", tr["config"]]
    for item in _trial_overrides(spec, params):
        parts += ["--set", item]
    parts += ["--out", str(folder)]
    return " ".join(shlex.quote(p) for p in parts) + "  # a trial of exo-gym sweep"


def _status(folder: Path) -> str | None:
    try:
        return read_json(folder / "config.json", "run config").get("status")
    except (ValueError, OSError, AttributeError):
        return None


def run_trial(config: dict, sweep_dir: str) -> None:
    """The Tune trainable: one ``train`` run in ``SWEEP/trials/<trial>``, reporting every held-out
    evaluation; a trial started again (``--resume``, a retried failure) resumes its own run
    folder from its last checkpoint, a PBT trial continues from the checkpoint Tune gives it."""
    from ray import tune

    from .train import train

    sweep_dir = Path(sweep_dir)
    spec = read_json(sweep_dir / "sweep_config.json", "sweep config")
    from exo_gym.control.plugins import load_files

    load_files(spec.get("plugins", []))         # the driver's plug-in controllers, on this worker
    folder = sweep_dir / "trials" / trial_name(tune.get_context().get_trial_id())
    params = {k: config[k] for k in spec["search"]}
    pbt = spec["scheduler"]["type"] == "pbt"
    ck = tune.get_checkpoint()
    if ck is not None:
        with ck.as_directory() as d:
            _adopt(Path(d), folder, spec, params)

    tr = spec["train"]
    final = {}

    def report(row: dict, checkpoint_dir: Path) -> None:
        metrics = _metrics(row)
        if row["timesteps"] >= tr["timesteps"]:
            # the evaluation at the end of training: reported once train has written the final
            # model, since a scheduler answers a report at max_t by stopping the trial at once
            final["metrics"] = metrics
            return
        if not pbt:
            tune.report(metrics)
            return
        with tempfile.TemporaryDirectory(prefix="exo-gym-pbt-") as tmp:
            _snapshot(folder, checkpoint_dir, Path(tmp), int(row["timesteps"]))
            tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(tmp))

    status = _status(folder)
    if status is not None and status.startswith("completed"):
        # finished before the sweep was interrupted: report its last evaluation, train nothing again
        hist = read_json(folder / "eval_history.json", "evaluation history")
        if hist:
            tune.report(_metrics(hist[-1]))
        return
    kw = dict(progress=False, report=report)
    if status is not None and (folder / "checkpoint" / "model.zip").is_file():
        train(resume=str(folder), command=f"exo-gym train --resume {shlex.quote(str(folder))}  "
                                          "# exo-gym sweep --resume", **kw)
    else:
        train(mode=tr["mode"], controller=tr["controller"], scenario=tr["scenario"],
              timesteps=tr["timesteps"], n_envs=tr["n_envs"], seed=int(params.get("seed", tr["seed"])),
              config=tr["config"],
              overrides=_trial_overrides(spec, params), out=str(folder), overwrite=True,
              command=_train_command(spec, params, folder),
              time_limit_min=tr["time_limit_min"] or None, **kw)
    if final:
        tune.report(final["metrics"])


def _metrics(row: dict) -> dict:
    return {METRIC: row["J_mean"], TIME_ATTR: int(row["timesteps"]), "eval_J_cvar90": row["J_cvar90"],
            "eval_failure_rate": row["failure_rate"]}


def _snapshot(folder: Path, checkpoint_dir: Path, dest: Path, step: int) -> None:
    """A PBT checkpoint: the run's checkpoint/, best/, config.json, evaluation history, base gains."""
    shutil.copytree(checkpoint_dir, dest / "checkpoint")
    if (folder / "best").is_dir():
        shutil.copytree(folder / "best", dest / "best")
    for name in ("config.json", "eval_history.json", "base_gains.json"):
        if (folder / name).is_file():
            shutil.copy2(folder / name, dest / name)
    atomic_write_json(dest / "origin.json", {"trial": folder.name, "timesteps": step})


def _adopt(src: Path, folder: Path, spec: dict, params: dict) -> None:
    """Make ``folder`` the run of Tune's checkpoint ``src`` (PBT: another trial's, with this trial's
    perturbed hyperparameters), unless it already is that run or a later state of it."""
    origin = read_json(src / "origin.json", "sweep checkpoint origin")
    if origin.get("trial") == folder.name and _status(folder) is not None:
        try:
            own = read_json(folder / "checkpoint" / "state.json", "checkpoint state")["num_timesteps"]
        except (ValueError, OSError, KeyError, TypeError):
            own = -1
        if own >= int(origin.get("timesteps", 0)):
            return           # our own run, as far as or further than the checkpoint: resume it
    folder.mkdir(parents=True, exist_ok=True)
    for name in ("checkpoint", "best"):
        if (folder / name).is_dir():
            shutil.rmtree(folder / name)
        if (src / name).is_dir():
            shutil.copytree(src / name, folder / name)
    for name in ("model.zip", "model.json", "vecnormalize.json", "eval_history.csv"):
        (folder / name).unlink(missing_ok=True)
    for name in ("eval_history.json", "base_gains.json"):
        if (src / name).is_file():
            shutil.copy2(src / name, folder / name)
    conf = read_json(src / "config.json", "run config")
    for k in spec["scheduler"].get("mutate", ()):
        conf["hyperparams"][k] = params[k]
    conf["overrides"] = _trial_overrides(spec, {**params, "seed": conf.get("seed")})
    conf["run_dir"] = str(folder)
    conf.setdefault("pbt", []).append({"from": origin.get("trial"), "timesteps": origin.get("timesteps"),
                                       **{k: params[k] for k in spec["scheduler"].get("mutate", ())}})
    conf["status"] = "running"
    atomic_write_json(folder / "config.json", conf)
