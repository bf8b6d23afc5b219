"""The README's tour works as written: its commands, in order, in a fresh folder (issue 27 §3).

The set-up command's ``exo-gym compare`` runs first (the tour starts from its output), then
every command of the tour's code block, each as a child process in one temporary folder that
holds what a clone has there (``agents/configs/``), each with tiny sizes: the options the
README names for them (``--duration``, ``--episodes``, ``--budget``, ``--timesteps``, train's
``--set``), set to small values, and the sweep's config (where a sweep's sizes live) shrunk in
its copy.  A command that exits non-zero fails the test with its stderr.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"

#: per command, the options set to tiny values (replaced where the README gives them, else added)
TINY = {
    "compare": {"--duration": "0.5"},
    "simulate": {"--duration": "0.5"},
    "robustness": {"--episodes": "4", "--duration": "0.3", "--no-figures": None},
    "tune": {"--budget": "40", "--duration": "0.3"},
    "benchmark": {"--budget": "40", "--seeds": "1", "--held-out": "1", "--duration": "0.3",
                  "--no-figures": None},
    "train": {"--timesteps": "64", "--n-envs": "2"},
    "evaluate": {"--episodes": "2", "--no-figures": None},
    "sweep": {},
    "bench": {"--repeats": "1", "--skip": "compile,python,simd,env,tuning,export,agents,ray"},
}
#: options shrunk only where the README gives them (tune's --seeds: the nominal scenario takes one)
SHRUNK = {"--seeds": "2"}
#: train's tiny run: short episodes, small rollouts, one held-out evaluation of two episodes
TRAIN_SET = ["env_kwargs.duration=0.3", "n_steps=16", "batch_size=32", "n_epochs=1", "eval_freq=64",
             "eval_episodes=2", "checkpoint_freq=64"]


def _blocks(section: str) -> list[str]:
    """The ```bash blocks of the README section whose heading starts with ``section``."""
    text = README.read_text()
    m = re.search(rf"^## {re.escape(section)}.*?$(.*?)(?=^## )", text, re.M | re.S)
    assert m, f"README has no section {section!r}"
    return re.findall(r"```bash\n(.*?)```", m.group(1), re.S)


def tour_commands() -> list[list[str]]:
    """The set-up command's ``exo-gym`` part, then the tour block's commands, as argv lists."""
    setup = [part.strip() for b in _blocks("The two commands") for part in b.split("&&")
             if part.strip().startswith("exo-gym")]
    assert setup == ["exo-gym compare"], setup
    (tour,) = _blocks("A tour")
    lines = [shlex.split(line, comments=True) for line in tour.splitlines()]
    return [shlex.split(setup[0])] + [argv for argv in lines if argv]


def tiny(argv: list[str]) -> list[str]:
    """``argv`` with :data:`TINY`'s options of its command set, :data:`SHRUNK`'s where given (and
    train's ``--set`` items)."""
    assert argv[0] == "exo-gym" and argv[1] in TINY, argv
    out = list(argv)
    for flag, value in TINY[argv[1]].items():
        if flag in out:
            if value is not None:
                out[out.index(flag) + 1] = value
        else:
            out += [flag] if value is None else [flag, value]
    for flag, value in SHRUNK.items():
        if flag in out:
            out[out.index(flag) + 1] = value
    if argv[1] == "train":
        out += [x for item in TRAIN_SET for x in ("--set", item)]
    return out


def _tiny_sweep_config(path: Path) -> None:
    """The copied sweep config at tiny size: what it trains and searches kept, its sizes shrunk."""
    spec = yaml.safe_load(path.read_text())
    spec["train"].update(timesteps=64, n_envs=2)
    spec["train"]["set"].update({"env_kwargs.duration": 0.3, "n_steps": 16, "batch_size": 32,
                                 "eval_freq": 64, "eval_episodes": 2, "checkpoint_freq": 64})
    spec.update(num_samples=1, max_concurrent=1, resources={"cpu": 1})
    spec["scheduler"].update(grace_period=64)
    spec["evaluation"].update(top_k=1, episodes=2)
    path.write_text(yaml.safe_dump(spec))


def test_the_tour_block_is_the_commands_the_readme_shows():
    cmds = tour_commands()
    assert [c[1] for c in cmds[:2]] == ["compare", "simulate"]
    assert all(c[1] in TINY for c in cmds), [c[1] for c in cmds if c[1] not in TINY]
    # the sweep's baseline is made by an earlier command of the tour, at the path its config reads
    sweep = next(i for i, c in enumerate(cmds) if c[1] == "sweep")
    config = yaml.safe_load((ROOT / cmds[sweep][cmds[sweep].index("--config") + 1]).read_text())
    baseline = Path(config["train"]["set"]["env_kwargs.gains"])
    makers = [c for c in cmds[:sweep] if "--out" in c and Path(c[c.index("--out") + 1]) == baseline.parent]
    assert makers and makers[0][1] == "tune"
    # and evaluate reads what train wrote
    train = next(c for c in cmds if c[1] == "train")
    evaluate = next(c for c in cmds if c[1] == "evaluate")
    assert evaluate[evaluate.index("--model") + 1] == train[train.index("--out") + 1]


@pytest.mark.slow
def test_the_tour_runs_in_order_in_a_fresh_folder(tmp_path):
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("ray")
    shutil.copytree(ROOT / "agents" / "configs", tmp_path / "agents" / "configs")
    for f in (tmp_path / "agents" / "configs").glob("sweep_*.yaml"):
        _tiny_sweep_config(f)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    for argv in tour_commands():
        cmd = tiny(argv)
        proc = subprocess.run([sys.executable, "-m", "exo_gym.cli", *cmd[1:]], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=1800)
        assert proc.returncode == 0, f"{shlex.join(cmd)} exited {proc.returncode}:\n{proc.stderr[-3000:]}"
    assert (tmp_path / "runs" / "compare" / "comparison.md").is_file()
    assert (tmp_path / "runs" / "ppo-schedule" / "model.zip").is_file()
    assert (tmp_path / "runs" / "sweep-schedule-realistic" / "sweep.json").is_file()
