"""Every script under examples/ runs, in its few-second ``--smoke`` mode, from a clean process."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.examples.test_rl_libraries import LIBRARY_EXAMPLES
from tests.timing import baseline

# the RL-library examples run in test_rl_libraries.py (the slow tier, with their checks)
EXAMPLES = sorted(p for p in (Path(__file__).resolve().parents[2] / "examples").glob("*.py")
                  if p.stem not in LIBRARY_EXAMPLES)


def test_examples_found():
    names = {p.stem for p in EXAMPLES}
    assert {"custom_controller", "plain_gym_loop", "sb3_ppo_schedule", "sb3_sac_schedule",
            "cleanrl_ppo"} <= names


@pytest.mark.parametrize("script", EXAMPLES, ids=lambda p: p.stem)
def test_example_runs(script, tmp_path):
    env = {**os.environ, "MPLBACKEND": "Agg"}
    p = subprocess.run([sys.executable, str(script), "--smoke"], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=_hang_guard())
    assert p.returncode == 0, f"{script.name} failed:\n{p.stdout[-2000:]}\n{p.stderr[-4000:]}"
    assert "Traceback" not in p.stderr
    assert p.stdout.strip(), f"{script.name} printed nothing"


def _run(*args: str, cwd) -> subprocess.CompletedProcess:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=_hang_guard())


def _hang_guard() -> float:
    """900 s on an idle machine, stretched on a loaded one (tests/timing.py)."""
    return baseline().guard(900)


def test_cleanrl_ppo_stores_no_reset_steps(tmp_path):
    """Same-step autoreset in episodic mode: every step of every sub-environment is one real
    episode, 64 in 64 steps (next-step autoreset would give 32 and 32 reset steps), as counted by
    Gymnasium's RecordEpisodeStatistics from the autoreset mode the env declares."""
    script = EXAMPLES[0].parent / "cleanrl_ppo.py"
    p = _run(str(script), "--smoke", "--mode", "episodic", cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-4000:]
    last = [line for line in p.stderr.splitlines() if "update 2/2" in line][-1]
    assert "64 steps, 64 episodes" in last, last
    assert "J " in p.stdout
