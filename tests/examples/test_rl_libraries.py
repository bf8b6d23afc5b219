"""ExoLeg-v0 in other RL libraries: the rl-zoo3, TorchRL and RLlib examples and docs/rl-libraries.md.

* Each example trains in its ``--smoke`` mode from a clean process (the slow tier: tens of seconds
  each, most of it the libraries' start-up and worker processes), and its episodes have the length
  the env's own ``episode_steps`` gives for 0.2 s episodes.
* The RLlib example joins a two-node cluster started with ``ray start`` (what docs/cluster.md tells
  users to do on two machines) and places its env runners on both nodes; a cluster address where
  nothing answers is refused in one line with exit status 2.
* The shipped rl-zoo3 file agrees with ``agents/configs/schedule.yaml``, and the docs page shows
  the examples' own commands, code and pins.

The libraries come with the ``rl-libs`` extra, which ``dev`` includes: without one, its tests skip
(saying which extra to install), except under CI (``CI`` set), where a missing library fails them.
"""

from __future__ import annotations

import importlib.util
import os
import re
import secrets
import shlex
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import yaml

from exo_gym.envs import DEFAULT_DECISION_STEPS, DEFAULT_DT, episode_steps
from tests.sim.test_ray_cluster import _free_port, _ray_start, _stop, _wait_started
from tests.timing import baseline

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"
PAGE = ROOT / "docs" / "rl-libraries.md"
#: example -> the modules it needs (test_examples.py leaves these to this file's slow tier); RLlib's
#: code comes with any ray, its own dependencies (dm-tree's ``tree``, lz4, ormsgpack) with rl-libs only
LIBRARY_EXAMPLES = {"rlzoo3_ppo": ("rl_zoo3",), "torchrl_ppo": ("torchrl",),
                    "rllib_ppo": ("ray.rllib", "tree", "lz4", "ormsgpack")}
#: decisions of a --smoke episode: 0.2 s of 2 ms control steps, a decision every 10 of them
SMOKE_DECISIONS = episode_steps("schedule", round(0.2 / DEFAULT_DT), DEFAULT_DECISION_STEPS)


def _found(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:          # its parent package is missing
        return False


def _needs(example: str) -> None:
    """Skip without the example's library (fail under CI, which installs dev and so rl-libs)."""
    missing = [m for m in LIBRARY_EXAMPLES[example] if not _found(m)]
    if missing:
        if os.environ.get("CI"):
            pytest.fail(f"{', '.join(missing)} missing: CI installs the dev extra, which includes rl-libs")
        pytest.skip(f"{example} needs {', '.join(missing)}: pip install -e '.[rl-libs]'")


def _run(example: str, *args: str, cwd: Path, env: dict | None = None,
         idle_s: float = 600) -> subprocess.CompletedProcess:
    env = {**(env or os.environ), "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, str(EXAMPLES / f"{example}.py"), *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=baseline().guard(idle_s))


def _ok(p: subprocess.CompletedProcess, example: str) -> str:
    assert p.returncode == 0, f"{example} failed:\n{p.stdout[-3000:]}\n{p.stderr[-4000:]}"
    assert "Traceback" not in p.stderr, p.stderr[-4000:]
    return p.stdout


# --- the examples train -------------------------------------------------------------------------

@pytest.mark.slow
def test_rlzoo3_trains_and_enjoys(tmp_path):
    """rl_zoo3.train from the shipped file, then rl_zoo3.enjoy on its result: 500 steps of enjoy are
    whole 10-decision episodes, and the trained model and its statistics are where enjoy found them."""
    _needs("rlzoo3_ppo")
    out = _ok(_run("rlzoo3_ppo", "--smoke", "--logs", str(tmp_path / "logs"), cwd=tmp_path), "rlzoo3_ppo")
    assert "$ python -m rl_zoo3.train " in out and "$ python -m rl_zoo3.enjoy " in out
    assert f"{500 // SMOKE_DECISIONS} Episodes" in out, out
    length = re.search(r"Mean episode length: ([0-9.]+) \+/- ([0-9.]+)", out)
    assert length and float(length[1]) == SMOKE_DECISIONS and float(length[2]) == 0.0, out
    reward = re.search(r"Mean reward: (-?[0-9.]+) \+/-", out)
    assert reward and float(reward[1]) < 0, out          # the reward is -J's share per decision: < 0
    run = tmp_path / "logs" / "ppo" / "ExoLeg-v0_1"
    assert (run / "ExoLeg-v0.zip").is_file() and (run / "ExoLeg-v0" / "vecnormalize.pkl").is_file()


@pytest.mark.slow
def test_torchrl_trains_on_a_parallel_env(tmp_path):
    """check_env_specs passes for GymEnv and its ParallelEnv (the script stops on a failed check),
    PPO runs its two updates, and the deterministic episode has the env's length."""
    _needs("torchrl_ppo")
    out = _ok(_run("torchrl_ppo", "--smoke", cwd=tmp_path), "torchrl_ppo")
    assert "check_env_specs: GymEnv and ParallelEnv(2) pass" in out, out
    assert "update 2/2: 128 decisions" in out, out
    episode = re.search(r"deterministic episode: (\d+) decisions, return (-?[0-9.]+)", out)
    assert episode and int(episode[1]) == SMOKE_DECISIONS and float(episode[2]) < 0, out


@pytest.mark.slow
def test_rllib_trains_on_a_private_ray(tmp_path):
    """PPO's two iterations on the env runner, then the RLModule's held-out episode ends normally."""
    _needs("rllib_ppo")
    out = _ok(_run("rllib_ppo", "--smoke", cwd=tmp_path), "rllib_ppo")
    assert "1 env runner(s) on 1 node(s)" in out, out
    steps = [int(s) for s in re.findall(r"iteration \d/2: (\d+) decisions", out)]
    assert len(steps) == 2 and 0 < steps[0] < steps[1], out
    held_out = re.search(r"held-out seed \d+: J ([0-9.]+), RMSE \(deg\) \[[^]]+\], failed False", out)
    assert held_out and float(held_out[1]) > 0, out


@pytest.mark.slow
def test_rllib_refuses_an_address_without_a_cluster(tmp_path):
    _needs("rllib_ppo")
    p = _run("rllib_ppo", "--smoke", "--address", f"127.0.0.1:{_free_port()}", cwd=tmp_path, idle_s=120)
    assert p.returncode == 2, p.stderr[-3000:]
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --address 127.0.0.1:"), p.stderr[-3000:]
    assert "no Ray cluster answers there" in lines[0] and not list(tmp_path.iterdir())


@pytest.mark.slow
def test_rllib_env_runners_on_two_nodes(tmp_path):
    """A head and a worker node of one CPU each (docs/cluster.md's commands); two env runners of one
    CPU each can only be placed one per node, and the example says it found them on both."""
    _needs("rllib_ppo")
    port = _free_port()
    address = f"127.0.0.1:{port}"
    env = {k: v for k, v in os.environ.items() if k not in ("RAY_ADDRESS", "RAY_AUTH_TOKEN_PATH")}
    env.update(RAY_AUTH_TOKEN=secrets.token_hex(32), EXO_GYM_QUIET_COMPILE="1")
    logs = [tmp_path / "head.log", tmp_path / "worker.log"]
    temp = Path(tempfile.mkdtemp(prefix="exo-ray-"))     # Ray's socket paths stay under 107 bytes
    procs = []
    try:
        procs.append(_ray_start(["--head", "--port", str(port), "--include-dashboard=false",
                                 "--ray-client-server-port", str(_free_port()),
                                 "--temp-dir", str(temp / "head")], env, logs[0]))
        _wait_started(procs[0], logs[0])
        procs.append(_ray_start(["--address", address, "--temp-dir", str(temp / "worker")], env, logs[1]))
        _wait_started(procs[1], logs[1])
        p = _run("rllib_ppo", "--smoke", "--address", address, "--env-runners", "2", cwd=tmp_path, env=env)
        out = _ok(p, "rllib_ppo")
        assert "2 env runner(s) on 2 node(s) of a Ray cluster of 2 CPUs" in out, out
        assert "iteration 2/2" in out and "failed False" in out, out
    finally:
        _stop(procs)
        shutil.rmtree(temp, ignore_errors=True)


# --- the shipped file and the docs page ------------------------------------------------------------

def test_zoo_file_is_schedule_yaml():
    """agents/configs/rlzoo3/ppo.yml: schedule.yaml's hyperparameters, its env arguments as env_kwargs."""
    zoo = yaml.safe_load((ROOT / "agents" / "configs" / "rlzoo3" / "ppo.yml").read_text())["ExoLeg-v0"]
    ours = yaml.safe_load((ROOT / "agents" / "configs" / "schedule.yaml").read_text())
    assert zoo.pop("env_kwargs") == ours["exo_gym"]["env_kwargs"]
    assert zoo == ours["ExoLeg-v0"]


def _commands(text: str, program: str) -> list[list[str]]:
    """Every ``python -m PROGRAM ...`` command of the page's bash blocks, continuation lines joined."""
    blocks = re.findall(r"```bash\n(.*?)```", text, flags=re.S)
    joined = "\n".join(blocks).replace("\\\n", " ")
    return [shlex.split(line.split("#")[0]) for line in joined.splitlines()
            if line.strip().startswith(f"python -m {program}")]


def test_page_shows_the_examples():
    """The page's rl-zoo3 commands are the example's; its TorchRL and RLlib code are the examples'
    own sections (pymdownx.snippets includes them; ``mkdocs build --strict`` fails on a missing one)."""
    text = PAGE.read_text()
    sys.path.insert(0, str(EXAMPLES))
    try:
        import rlzoo3_ppo
    finally:
        sys.path.remove(str(EXAMPLES))
    assert _commands(text, "rl_zoo3.train") == [["python", *rlzoo3_ppo.TRAIN]]
    assert _commands(text, "rl_zoo3.enjoy") == [["python", *rlzoo3_ppo.ENJOY]]
    for example in ("torchrl_ppo", "rllib_ppo"):
        source = (EXAMPLES / f"{example}.py").read_text()
        sections = re.findall(rf'--8<-- "examples/{example}\.py:(\w+)"', text)
        assert sections, example
        for name in sections:
            assert f"# --8<-- [start:{name}]" in source and f"# --8<-- [end:{name}]" in source, name


def test_page_pins_are_the_extras():
    """The page's table of pins is the rl-libs extra's pins, all of them."""
    try:
        import tomllib
    except ModuleNotFoundError:                  # Python 3.10
        tomllib = pytest.importorskip("tomli")
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    extra = extras["rl-libs"]
    pins = dict(re.match(r"([\w\-\[\]]+)==(\S+)", r).groups() for r in extra if "==" in r)
    table = "\n".join(line for line in PAGE.read_text().splitlines() if line.startswith("| "))
    shown = dict(re.findall(r"`([\w\-\[\]]+)==([\w.]+)`", table))
    assert shown == pins
    assert 'pip install -e ".[rl-libs]"' in PAGE.read_text()
