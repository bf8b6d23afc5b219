"""Hardening, second round: sizes derived from inputs (spasm events, pulse widths, encoder counts,
sweep grids and resources, evaluation episodes, zip members, YAML aliases) are bounded before any
allocation or work, refused in one line naming the field, option or file and exit status 2, and
``--no-limits`` lifts the documented limits (``exo_gym.sim.limits.LIMITS``).

Same contract as tests/cli/test_fault_injection.py: no traceback, one ``exo-gym CMD: error:`` line,
nothing written; a watchdog alarm turns a case that starts its work into a failure.
"""

from __future__ import annotations

import json
import signal
from pathlib import Path

import pytest

from exo_gym.cli import main
from exo_gym.sim import limits
from tests.cli.faults import refused

pytestmark = pytest.mark.filterwarnings("ignore")


@pytest.fixture(autouse=True)
def _watchdog():
    """A refused case takes well under a second; one that started its work runs for minutes."""
    def fire(signum, frame):
        raise TimeoutError("case still running after 120 s: a bound did not stop it up front")

    old = signal.signal(signal.SIGALRM, fire)
    signal.alarm(120)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


@pytest.fixture(autouse=True)
def _limits_on():
    old = limits.limits_enabled()
    limits.set_enabled(True)
    yield
    limits.set_enabled(old)


def _scenario(tmp: Path, name: str, **fields) -> str:
    p = tmp / name
    p.write_text(json.dumps(fields))
    return str(p)


# --- scenario sizes ------------------------------------------------------------------------------

@pytest.mark.parametrize("fields,words", [
    ({"spasm_rate_hz": 1e9}, ["spasm_rate_hz", "limits.spasm_events"]),
    ({"spasm_rate_hz": 10.0, "spasm_duration_s": 1e300}, ["spasm_duration_s", "limits.spasm_samples"]),
], ids=["rate-1e9", "long-pulses"])
def test_spasm_sizes_are_refused_before_any_draw(fields, words, tmp_path, capsys):
    sc = _scenario(tmp_path, "s.json", **fields)
    refused(["simulate", "--scenario", sc, "--duration", "10000"], words, capsys, tmp_path)


def test_spasm_limits_are_lifted_by_no_limits(tmp_path):
    from exo_gym.sim.config import SimConfig
    from exo_gym.sim.scenario import Scenario

    sc = Scenario(spasm_rate_hz=1e9)
    with pytest.raises(ValueError, match="spasm_rate_hz"):
        SimConfig(scenario=sc, duration=10.0)
    with limits.unlimited():
        SimConfig(scenario=sc, duration=10.0)     # built, nothing drawn


def test_a_pulse_longer_than_the_episode_allocates_only_the_episode(tmp_path, capsys):
    """``spasm_duration_s`` 1e300 was ``Maximum allowed size exceeded``: the pulse is cut at the
    episode's end before its shape is computed."""
    sc = _scenario(tmp_path, "s.json", spasm_rate_hz=0.5, spasm_duration_s=1e300)
    assert main(["simulate", "--scenario", sc, "--duration", "1", "--json"]) == 0
    assert "Traceback" not in capsys.readouterr().err


def test_spasm_draws_unchanged_by_the_cut():
    """A pulse shorter than the episode is drawn exactly as before the cut."""
    from exo_gym.sim.config import SimConfig

    cfg = SimConfig(scenario="stress", duration=20.0)
    d = cfg.draw(3)
    width = int(round(cfg.scenario.spasm_duration_s / cfg.dt))
    import numpy as np

    from exo_gym import _libm as libm

    shape = libm.sin(np.pi * (np.arange(width) + 0.5) / width)
    new = libm.sin(np.pi * (np.arange(cfg.scenario._spasm_width(cfg.n_steps, cfg.dt)[1]) + 0.5)
                   / cfg.scenario._spasm_width(cfg.n_steps, cfg.dt)[0])
    assert np.array_equal(shape, new)
    assert d.exo is not None and np.all(np.isfinite(d.exo))




@pytest.mark.parametrize("counts", [1e30, 2**32 + 1, -1], ids=["1e30", "2**32+1", "negative"])
def test_encoder_counts_beyond_any_encoder_are_refused(counts, tmp_path, capsys):
    sc = _scenario(tmp_path, "s.json", encoder_counts=counts)
    line = refused(["simulate", "--scenario", sc, "--duration", "1"], ["encoder_counts", "2**32"], capsys,
                   tmp_path)
    assert "[0, 2**32]" in line


# --- sweep configs ----------------------------------------------------------------------------------

_LAUGHS = "\n".join(["a: &a [x, x, x, x, x, x, x, x, x, x]"]
                    + [f"{c}: &{c} [{', '.join(['*' + p] * 10)}]"
                       for p, c in zip("abcdefgh", "bcdefghi", strict=True)])


@pytest.mark.parametrize("text", [
    "name: laughs\n" + _LAUGHS + "\n",
    "train: &t {timesteps: 512}\nevaluation:\n  <<: *t\n",
], ids=["billion-laughs", "merge-key"])
def test_a_sweep_config_with_yaml_aliases_is_refused_before_expanding(text, tmp_path, capsys):
    pytest.importorskip("yaml")
    cfg = tmp_path / "laughs.yaml"
    cfg.write_text(text)
    line = refused(["sweep", "--config", str(cfg), "--out", str(tmp_path / "out"), "--quiet"],
                   [str(cfg), "alias"], capsys, tmp_path)
    assert "line " in line


_SWEEP = ("name: big\n"
          "train: {mode: episodic, controller: smc_irc, scenario: nominal, timesteps: 512, n_envs: 4,\n"
          "        set: {env_kwargs.duration: 0.3, n_steps: 16, batch_size: 32, n_epochs: 2}}\n")


def test_a_sweep_grid_of_1e8_trials_is_refused_before_any_trial(tmp_path, capsys):
    pytest.importorskip("yaml")
    grid = "[" + ", ".join(str(0.5 + i / 1000) for i in range(100)) + "]"
    cfg = tmp_path / "grid.yaml"
    cfg.write_text(_SWEEP + f"search:\n  gamma: {{grid: {grid}}}\n  gae_lambda: {{grid: {grid}}}\n"
                   "  seed: {grid: [" + ", ".join(map(str, range(100))) + "]}\nnum_samples: 100\n")
    line = refused(["sweep", "--config", str(cfg), "--out", str(tmp_path / "out"), "--quiet"],
                   [str(cfg), "trials", "num_samples", "search.gamma", "limits.trials"], capsys, tmp_path)
    assert "1e+08" in line


def test_the_trials_limit_is_lifted_by_no_limits():
    from agents.sweep_config import _check_trial_count

    search = {"gamma": ("grid", list(range(1000))), "seed": ("grid", list(range(1000)))}
    with pytest.raises(ValueError, match="limits.trials"):
        _check_trial_count(100, search, "s.yaml")
    with limits.unlimited():
        _check_trial_count(100, search, "s.yaml")


def _tiny_sweep(tmp: Path, extra: str = "") -> Path:
    cfg = tmp / "tiny.yaml"
    cfg.write_text(_SWEEP + "search: {seed: {grid: [0, 1]}}\n" + extra)
    return cfg


@pytest.mark.parametrize("argv,extra,words", [
    (["--workers", "1000000000"], "", ["--workers", "this machine's CPUs"]),
    ([], "resources: {cpu: 256}\n", ["resources.cpu", "256", "--workers"]),
    (["--workers", "1"], "resources: {cpu: 2}\n", ["resources.cpu", "--workers"]),
], ids=["workers-1e9", "cpu-256", "cpu-above-workers"])
def test_sweep_cpus_beyond_the_machine_are_refused_before_ray_starts(argv, extra, words, tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("ray.tune")
    import os

    if "256" in extra and (os.cpu_count() or 1) >= 256:
        pytest.skip("a machine of 256 CPUs")
    cfg = _tiny_sweep(tmp_path, extra)
    refused(["sweep", "--config", str(cfg), "--out", str(tmp_path / "out"), "--quiet", *argv], words,
            capsys, tmp_path)


@pytest.mark.parametrize("extra,words", [
    ("evaluation: {episodes: 1000000000000}\n", ["evaluation.episodes", "limits.episodes"]),
    ("evaluation: {episodes: 5000000, top_k: 3}\n", ["evaluation.episodes", "top_k 3", "limits."]),
    ("evaluation: {scenario: no-such-scenario}\n", ["evaluation.scenario", "no-such-scenario"]),
], ids=["episodes-1e12", "evaluation-work", "bad-scenario"])
def test_the_held_out_evaluation_is_checked_before_any_trial(extra, words, tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("ray.tune")
    cfg = _tiny_sweep(tmp_path, extra)
    refused(["sweep", "--config", str(cfg), "--out", str(tmp_path / "out"), "--quiet"], [str(cfg), *words],
            capsys, tmp_path)


# --- model zips ---------------------------------------------------------------------------------------

def _model_folder(tmp: Path, member_bytes: int) -> Path:
    import zipfile

    m = tmp / "model"
    m.mkdir()
    with zipfile.ZipFile(m / "model.zip", "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("data", "{}")
        z.writestr("policy.pth", b"\0" * member_bytes)
    (m / "config.json").write_text(json.dumps({
        "mode": "episodic", "controller": "smc_irc",
        "env_kwargs": {"mode": "episodic", "controller": "smc_irc", "duration": 1.0}}))
    return m


@pytest.mark.parametrize("cmd", [["evaluate"], ["export", "--target", "onnx"]], ids=["evaluate", "export"])
def test_a_huge_zip_member_is_refused_before_it_is_read(cmd, tmp_path, capsys, monkeypatch):
    """A 2 GiB member took ``evaluate`` to 4.6 GB: the declared sizes are checked first (the limit
    lowered to 1 MiB here, so that the test writes 2 MiB, not 2 GiB)."""
    pytest.importorskip("stable_baselines3")
    monkeypatch.setitem(limits.LIMITS, "model_mib", 1)
    m = _model_folder(tmp_path, 2 << 20)
    refused([*cmd, "--model", str(m), "--out", str(tmp_path / "out")],
            ["model.zip", "policy.pth", "limits.model_mib"], capsys, tmp_path)


def test_the_zip_limit_is_lifted_by_no_limits(tmp_path, monkeypatch):
    pytest.importorskip("stable_baselines3")
    from agents.files import _read_zip

    monkeypatch.setitem(limits.LIMITS, "model_mib", 1)
    m = _model_folder(tmp_path, 2 << 20)
    with pytest.raises(ValueError, match="limits.model_mib"):
        _read_zip(m / "model.zip")
    with limits.unlimited():
        _data, members = _read_zip(m / "model.zip")
    assert len(members["policy.pth"]) == 2 << 20


def test_no_limits_on_the_command_line_lifts_the_zip_limit(tmp_path, capsys, monkeypatch):
    """With ``--no-limits`` the 2 MiB member is read: the command fails later, on what the member
    holds (zeros, not torch weights), not on its size."""
    pytest.importorskip("stable_baselines3")
    monkeypatch.setitem(limits.LIMITS, "model_mib", 1)
    m = _model_folder(tmp_path, 2 << 20)
    rc = main(["export", "--target", "onnx", "--no-limits", "--model", str(m),
               "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and "limits.model_mib" not in err and "Traceback" not in err, err


def test_a_train_config_with_yaml_aliases_is_refused(tmp_path, capsys):
    """A train config (and a --set value) may not use YAML aliases: a few lines of them expand
    beyond memory (the "billion laughs"); refused naming the file and the line, nothing written."""
    bomb = "\n".join(["a: &a [x, x, x, x, x, x, x, x, x]"] +
                     [f"{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]"
                      for p, c in zip("abcdefgh", "bcdefghi", strict=True)])
    cfg = tmp_path / "bomb.yaml"
    cfg.write_text(f"ExoLeg-v0:\n  n_steps: 64\n  n_envs: 1\nexo_gym:\n  timesteps: 64\n{bomb}\n")
    refused(["train", "--config", str(cfg), "--out", str(tmp_path / "out"), "--timesteps", "64"],
            [str(cfg), "line 7", "YAML aliases", "train config"], capsys, tmp_path, no_new_paths=True)
    refused(["train", "--set", "learning_rate=&x 0.001", "--set", "gamma=*x",
             "--out", str(tmp_path / "out"), "--timesteps", "64"],
            ["--set gamma", "YAML aliases"], capsys, tmp_path, no_new_paths=True)


def test_a_reference_csv_is_bounded_before_it_is_read_and_named_when_unreadable(tmp_path, capsys,
                                                                                 monkeypatch):
    """``limits.reference_mib`` (here lowered to 1e-5 MiB, 10 bytes) is checked on the file's size,
    and a reference that is not UTF-8, missing or a folder is one line naming the file."""
    ok = tmp_path / "ok.csv"
    ok.write_text("t,hip,knee,ankle\n0,1,2,3\n0.1,1,2,3\n0.2,1,2,3\n0.3,1,2,3\n")
    monkeypatch.setitem(limits.LIMITS, "reference_mib", 1e-5)
    refused(["simulate", "--duration", "0.1", "--reference", str(ok)],
            [str(ok), "reference_mib", "--no-limits"], capsys)
    monkeypatch.undo()
    binary = tmp_path / "b.csv"
    binary.write_bytes(b"\xff\xfe\x00t,hip\n")
    (tmp_path / "dir.csv").mkdir()
    for path, word in ((binary, "UTF-8"), (tmp_path / "none.csv", "does not exist"),
                       (tmp_path / "dir.csv", "folder")):
        refused(["simulate", "--duration", "0.1", "--reference", str(path)], [str(path), word], capsys)


def test_a_short_time_series_names_its_file(tmp_path, capsys):
    ts = tmp_path / "short.csv"
    ts.write_text("t,hip,knee,ankle\n0,1,2,3\n0.1,1,2,3\n0.2,1,2,3\n0.3,1,2,4\n0.4,1,2,5\n")
    refused(["simulate", "--duration", "1", "--reference", str(ts)], [str(ts), "covers 0.4 s"], capsys)
