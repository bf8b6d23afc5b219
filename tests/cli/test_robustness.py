"""``exo-gym robustness``: CLI runs, JSON output, byte-for-byte reproducibility, bad options,
Ctrl-C and --resume, the size checks of a streaming study."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from exo_gym.analysis.robustness import STAT_METRICS, episode_seeds
from exo_gym.cli import main
from exo_gym.cli.robustness import check_size
from exo_gym.sim.config import SimConfig
from exo_gym.sim.limits import LimitError
from exo_gym.sim.scenario import PRESETS
from tests.timing import startup_fixture  # noqa: F401 (the `startup` fixture)

FAST = ["--duration", "1", "--no-progress", "--no-figures"]


def _run_json(capsys, args):
    assert main(["robustness", *args, "--json"]) == 0
    out = capsys.readouterr().out
    return out, json.loads(out)


def test_json_output_has_the_documented_keys(capsys, tmp_path):
    out, d = _run_json(capsys, ["--controller", "all", "--scenario", "realistic", "--episodes", "4",
                                "--seed", "3", "--out", str(tmp_path / "r"), *FAST])
    assert out.count("\n") == out.rstrip("\n").count("\n") + 1  # one object, then one newline
    for k in ("scenario", "episodes", "seed", "seed_rule", "cvar_alpha", "failure_interval", "settings",
              "controllers"):
        assert k in d
    assert "episode_seeds" not in d                  # 1e6 of them would swamp the file: episodes.csv has them
    assert d["episodes"] == 4 and d["seed"] == 3 and d["settings"]["duration"] == 1.0
    assert d["failure_interval"] == {"method": "Clopper-Pearson (exact binomial)", "confidence": 0.95}
    assert set(d["controllers"]) == {"smc", "stsmc", "smc_irc"}
    for c in d["controllers"].values():
        assert c["episodes"] == 4 and c["completed"] + c["failed"] == 4
        assert 0 <= c["failure_rate"] <= 1 and sum(c["fail_reasons"].values()) == c["failed"]
        low, high = c["failure_rate_ci95"]
        assert 0 <= low <= c["failure_rate"] <= high <= 1 and high == pytest.approx(1 - 0.025 ** 0.25)
        assert set(c["fail_reasons_ci95"]) == set(c["fail_reasons"])
        for key in STAT_METRICS:
            assert len(c["nominal"][key]) == 3
            s = c["stats"][key]
            assert set(s) == {"mean", "std", "worst", "cvar90"}
            assert all(len(v) == 3 for v in s.values())
            assert np.all(np.array(s["worst"]) >= np.array(s["cvar90"]))
            assert np.all(np.array(s["cvar90"]) >= np.array(s["mean"]))
        assert len(c["mean_over_nominal"]["rmse_deg"]) == 3
    written = json.loads((tmp_path / "r" / "results.json").read_text())
    assert written == d
    for f in ("report.md", "summary.csv", "timing.json"):
        assert (tmp_path / "r" / f).is_file()
    assert not (tmp_path / "r" / "episodes.csv").exists()      # only with --save-episodes
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == ["report.md", "results.json", "summary.csv",
                                                                  "timing.json"]   # no checkpoint left
    md = (tmp_path / "r" / "report.md").read_text()
    assert "RMSE nominal" in md and "CI nominal" in md and "| smc_irc | ankle |" in md
    assert "| smc | 0/4 | 0 | [0, 0.602] |" in md                 # the failure rate's 95 % interval
    timing = json.loads((tmp_path / "r" / "timing.json").read_text())
    assert timing["backend"] == {"backend": "local", "workers": timing["backend"]["workers"]}
    assert "local" not in out and "workers" not in out         # where it ran is not a result


def test_same_seed_gives_byte_identical_outputs(capsys, tmp_path):
    args = ["--controller", "smc", "--scenario", "stress", "--episodes", "3", "--duration", "1",
            "--no-progress", "--save-episodes"]
    out1, _ = _run_json(capsys, [*args, "--seed", "7", "--out", str(tmp_path / "a")])
    out2, _ = _run_json(capsys, [*args, "--seed", "7", "--out", str(tmp_path / "b")])
    assert out1 == out2
    for f in ("results.json", "report.md", "summary.csv", "episodes.csv", "box_rmse_deg.png"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes()
    out3, _ = _run_json(capsys, [*args, "--seed", "8", "--out", str(tmp_path / "c")])
    assert out3 != out1
    with (tmp_path / "a" / "episodes.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["seed"]) for r in rows] == episode_seeds(7, 3)    # the seeds live here now


def test_block_size_and_workers_do_not_change_a_byte(capsys, tmp_path):
    args = ["--controller", "smc", "--scenario", str(_tight(tmp_path)), "--episodes", "30", "--seed", "2",
            "--duration", "0.3", "--no-progress", "--no-figures", "--save-episodes"]
    runs = [["--chunk", "1"], ["--chunk", "7", "--workers", "1"], ["--chunk", "50"]]
    for i, extra in enumerate(runs):
        _run_json(capsys, [*args, *extra, "--out", str(tmp_path / str(i))])
    for f in ("results.json", "report.md", "summary.csv", "episodes.csv"):
        first = (tmp_path / "0" / f).read_bytes()
        assert all((tmp_path / str(i) / f).read_bytes() == first for i in range(1, len(runs))), f
    assert json.loads((tmp_path / "0" / "results.json").read_text())["controllers"]["smc"]["failed"] > 0


def test_failures_are_counted_with_reasons(capsys, tmp_path):
    path = tmp_path / "heavy.json"
    PRESETS["nominal"].replace(name="heavy", payload_max=100.0).to_json(path)
    _, d = _run_json(capsys, ["--controller", "smc", "--scenario", str(path), "--episodes", "3",
                              "--out", str(tmp_path / "h"), *FAST])
    c = d["controllers"]["smc"]
    assert c["failed"] == 3 and c["failure_rate"] == 1.0
    assert c["fail_reasons"] == {"tracking error bound exceeded": 3}
    assert all(v is None for v in c["stats"].values())
    assert d["scenario"]["name"] == "heavy"


def test_markdown_goes_to_stdout_without_json(capsys, tmp_path):
    assert main(["robustness", "--controller", "smc_irc", "--scenario", "nominal", "--episodes", "2",
                 "--out", str(tmp_path / "m"), *FAST]) == 0
    cap = capsys.readouterr()
    assert cap.out == (tmp_path / "m" / "report.md").read_text()
    assert "wrote" in cap.err


def test_default_output_folder(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["robustness", "--controller", "smc", "--scenario", "realistic", "--episodes", "1",
                 "--seed", "4", *FAST]) == 0
    assert (tmp_path / "runs" / "robustness-realistic-4" / "results.json").is_file()


def _tight(tmp_path) -> Path:
    """realistic with a 2 degree error bound: about a quarter of 0.3 s episodes fail."""
    path = tmp_path / "tight.json"
    if not path.exists():
        PRESETS["realistic"].replace(name="tight", error_bound_deg=2.0).to_json(path)
    return path


def _study(tmp_path, out, *extra):
    return ["robustness", "--controller", "all", "--scenario", str(_tight(tmp_path)), "--episodes", "600",
            "--seed", "1", "--duration", "0.3", "--chunk", "10", "--no-figures", "--no-progress",
            "--save-episodes", "--out", str(out), *extra]


@pytest.mark.slow
def test_ctrl_c_leaves_a_checkpoint_that_resumes_to_the_same_bytes(capsys, tmp_path, startup):
    """A real SIGINT to a real process: exit 130 within max(4 x baseline, 2 s) of the signal
    (tests/timing.py), a checkpoint, then --resume gives the bytes of a run that was never stopped."""
    # hang guards only, never reached by a passing run (tests/timing.py): a cold kernel cache
    # compiles for 1.5-2 minutes before the first block
    hang_s = startup.guard(240)
    run = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[2]),
                                                       os.environ.get("PYTHONPATH", "")])}
    cmd = [sys.executable, "-m", "exo_gym.cli", *_study(tmp_path, run, "--checkpoint-every", "0")]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + hang_s
        while not (run / "checkpoint.json").exists():         # the first block is in
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
            time.sleep(0.02)
        t_sig = time.monotonic()
        proc.send_signal(signal.SIGINT)
        err = proc.communicate(timeout=hang_s)[1]
        took = time.monotonic() - t_sig
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    # Stopping is the block under way (10 episodes of 0.3 s: milliseconds), the checkpoint written
    # and the exit: measured 0.3 s idle, about half a baseline.  4 baselines leave room for noise at
    # any load; the 2 s floor covers a machine whose start-up is very fast.
    startup.assert_within(took, k=4, floor=2.0, what="exo-gym robustness stopping after Ctrl-C")
    assert "--resume" in err and err.strip().endswith("interrupted")
    meta = json.loads((run / "checkpoint.json").read_text())
    done = sum(meta["done"].values())
    assert 0 < done < 1800 and done % 10 == 0 and not (run / "results.json").exists()
    assert main(_study(tmp_path, run, "--resume", "--json")) == 0
    resumed = capsys.readouterr().out
    assert main(_study(tmp_path, tmp_path / "straight", "--json")) == 0
    assert capsys.readouterr().out == resumed
    for f in ("results.json", "report.md", "summary.csv", "episodes.csv"):
        assert (run / f).read_bytes() == (tmp_path / "straight" / f).read_bytes(), f
    assert not any((run / f).exists() for f in ("checkpoint.json", "checkpoint.npz", "episodes.csv.partial"))


def test_resume_is_refused_in_one_line_without_a_matching_checkpoint(capsys, tmp_path, monkeypatch):
    run = tmp_path / "run"
    assert main(_study(tmp_path, run, "--resume")) == 2
    assert capsys.readouterr().err.startswith("exo-gym robustness: error: --resume: no checkpoint in")
    import exo_gym.sim.backend as backend

    real = backend.LocalBackend.map_batches

    def stop_after_two(self, cfg, gains, seeds, block):
        for i, item in enumerate(real(self, cfg, gains, seeds, block)):
            if i == 2:
                raise KeyboardInterrupt
            yield item

    monkeypatch.setattr(backend.LocalBackend, "map_batches", stop_after_two)
    assert main(_study(tmp_path, run)) == 130
    assert "stopped after 20 of 1800 episodes" in capsys.readouterr().err
    monkeypatch.undo()
    for args, needle in ([_study(tmp_path, run), "holds the checkpoint of an interrupted run: pass --resume"],
                         [[*_study(tmp_path, run, "--resume"), "--seed", "2"],
                          "--resume: the checkpoint in"],
                         [_study(tmp_path, run, "--resume", "--overwrite"), "--resume continues"]):
        assert main(args) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and needle in err, err
    assert (run / "checkpoint.json").is_file()                 # refusals leave it alone


def test_streaming_studies_are_sized_per_block_not_per_study():
    cfg = SimConfig("smc_irc", scenario="realistic", duration=1.0)
    check_size(cfg, 1, 1_000_000, 50)        # a million episodes fit: draws of one block, ~20 MB of tails
    assert 1_000_000 * cfg.episode_bytes() > 8 * 2**30   # what the old whole-study count refused
    with pytest.raises(LimitError, match="limits.work"):
        check_size(SimConfig("smc_irc", scenario="realistic"), 3, 1_000_000, 50)   # 6e10 RK4 steps
    with pytest.raises(LimitError, match="limits.memory_gib"):
        check_size(cfg, 1, 1_000_000, 10**6)  # a million-episode block would hold every draw at once


@pytest.mark.parametrize("args", [
    ["--controller", "pid"],
    ["--scenario", "windy"],
    ["--scenario", "missing.json"],
    ["--episodes", "0"],
    ["--episodes", "-3"],
    ["--seed", "-1"],
    ["--controller", "all", "--lam", "50"],
    ["--controller", "smc", "--wn", "50"],
    ["--checkpoint-every", "-1"],
    ["--chunk", "0"],
    ["--backend", "local", "--address", "127.0.0.1:6379"],
])
def test_bad_options_exit_2_with_one_line(args, capsys, tmp_path):
    assert main(["robustness", *args, "--out", str(tmp_path / "x"), *FAST]) == 2
    cap = capsys.readouterr()
    assert cap.out == ""
    assert cap.err.count("\n") == 1 and cap.err.startswith("exo-gym robustness: error:")


def test_ray_gives_the_bytes_of_local(capsys, tmp_path):
    """The issue's acceptance check, scaled down: a private two-worker Ray cluster and this
    machine's cores write the same results.json, report.md, summary.csv and episodes.csv."""
    args = ["robustness", "--controller", "all", "--scenario", "realistic", "--episodes", "200",
            "--duration", "1", "--no-figures", "--no-progress", "--save-episodes", "--json"]
    assert main([*args, "--backend", "local", "--out", str(tmp_path / "local")]) == 0
    assert main([*args, "--backend", "ray", "--workers", "2", "--out", str(tmp_path / "ray")]) == 0
    out = capsys.readouterr().out
    assert out.count('"command": "robustness"') == 2
    for f in ("results.json", "report.md", "summary.csv", "episodes.csv"):
        assert (tmp_path / "ray" / f).read_bytes() == (tmp_path / "local" / f).read_bytes(), f
    timing = json.loads((tmp_path / "ray" / "timing.json").read_text())["backend"]
    assert timing["backend"] == "ray" and timing["workers"] == 2
    assert sum(timing["tasks_by_node"].values()) == 3 * 200 // 50     # --chunk 50: a task per block
