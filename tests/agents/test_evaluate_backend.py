"""``exo-gym evaluate`` on every backend: the same report, byte for byte.

On a remote backend the policy's held-out episodes run as tasks of
:data:`agents.evaluate.ROLLOUT_BLOCK` seeds that each load the policy from the model's path;
:class:`~tests.tuning.test_backend.ShuffledBackend` runs them out of order, after a pickle round
trip, on one torch thread, and the real Ray backend on a private cluster.
"""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

from agents.evaluate import ROLLOUT_BLOCK  # noqa: E402
from agents.train import train  # noqa: E402
from exo_gym.cli import main  # noqa: E402
from tests.tuning.test_backend import install_shuffled, private_ray  # noqa: E402

REPORT = ["evaluation.json", "evaluation.md"]


@pytest.fixture()
def shuffled(monkeypatch):
    return install_shuffled(monkeypatch)


@pytest.fixture(scope="module")
def ray_cluster(ray_session):
    yield from private_ray()


@pytest.fixture(scope="module")
def schedule_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "sc"
    return train("schedule", "smc_irc", "realistic", timesteps=128, n_envs=2, seed=2, out=out,
                 overrides=["env_kwargs.duration=0.2", "n_steps=32", "batch_size=64", "n_epochs=1",
                            "eval_freq=128", "eval_episodes=2", "checkpoint_freq=128"],
                 progress=False).run_dir


def _evaluate(run: Path, out: Path, *extra) -> dict[str, bytes]:
    """Evaluate into ``out`` (the same folder for every backend: the report names it) and read it."""
    argv = ["evaluate", "--model", str(run), "--episodes", str(ROLLOUT_BLOCK + 4), "--seed", "1",
            "--out", str(out), "--overwrite", *extra]
    assert main(argv) == 0
    return {n: (out / n).read_bytes() for n in REPORT}


@pytest.mark.parametrize("which", ["episodic", "schedule"])
def test_evaluate_same_bytes_local_and_remote(which, norm_run, schedule_run, shuffled, tmp_path, capsys):
    run = norm_run if which == "episodic" else schedule_run
    out = tmp_path / "ev"
    local = _evaluate(run, out, "--no-figures")
    remote = _evaluate(run, out, "--no-figures", "--backend", "ray", "--workers", "2")
    capsys.readouterr()
    be = shuffled[-1]
    # the policy in 2 blocks (16 + 4 seeds), the Table 3 baseline's batch in blocks of its own
    assert be.calls == 1 and be.batches >= 1 and be.tasks >= 3
    assert remote == local
    assert b'"policy"' in local["evaluation.json"] and b"table3" in local["evaluation.md"]


def test_evaluate_same_bytes_local_and_ray(norm_run, schedule_run, ray_cluster, tmp_path, capsys,
                                          monkeypatch):
    """Episodic and schedule policies: the report of Ray tasks (each loading the policy from the
    model's path, torch on one thread) is the local one, byte for byte."""
    from exo_gym.sim.ray_backend import RayBackend

    tasks = []
    real = RayBackend.map

    def spy(self, fn, calls):
        calls = list(calls)
        tasks.append((fn.__name__, len(calls)))
        return real(self, fn, calls)

    monkeypatch.setattr(RayBackend, "map", spy)
    for run in (norm_run, schedule_run):
        out = tmp_path / run.name
        local = _evaluate(run, out, "--no-figures")
        ray = _evaluate(run, out, "--no-figures", "--backend", "ray")
        assert ray == local, run.name
    capsys.readouterr()
    assert tasks == [("rollout_block", 2)] * 2


def test_evaluate_remote_schedule_figure(schedule_run, shuffled, tmp_path, capsys):
    """The gain-schedule figure reads the trajectories the blocks brought back."""
    out = tmp_path / "fig"
    _evaluate(schedule_run, out, "--backend", "ray")
    capsys.readouterr()
    assert (out / "gain_schedule.png").stat().st_size > 0 and (out / "j_by_seed.png").is_file()


@pytest.mark.parametrize("extra, words", [
    (["--workers", "99"], ["--workers", "NUMBA_NUM_THREADS"]),
    (["--address", "127.0.0.1:6379"], ["--address"]),
    (["--backend", "ray", "--address", "127.0.0.1:1"], ["--address"]),
], ids=["workers-99", "address-local", "address-unreachable"])
def test_evaluate_refuses_a_bad_backend_in_one_line(norm_run, tmp_path, capsys, extra, words):
    out = tmp_path / "ev"
    rc = main(["evaluate", "--model", str(norm_run), "--episodes", "2", "--out", str(out), *extra])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("exo-gym evaluate: error: "), err
    assert all(w.lower() in lines[0].lower() for w in words), lines[0]
    assert not [p for p in out.rglob("*") if p.is_file()]          # nothing written
