"""The Ray backend under faults and across nodes.

* A worker process killed in the middle of a run: Ray runs its task again and the result is the
  undisturbed run's, byte for byte (and without retries the same kill is an error: the retry is
  what saves the run).
* Two single-CPU nodes started with ``ray start`` on this machine (what docs/cluster.md tells
  users to do on two machines): ``exo-gym robustness --backend ray --address`` writes the
  ``results.json`` of ``--backend local``, with tasks on both nodes.

Each test starts its own Ray: a private one (``address="local"``) or nodes on a free port with
their own temp dir and token, stopped by their process groups (never ``ray stop``, which would
stop every Ray on the machine).
"""

from __future__ import annotations

import dataclasses
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from exo_gym.sim.config import SimConfig
from exo_gym.sim.metrics import Metrics
from tests.timing import baseline

#: Ray clusters (a private one, and two nodes started here): the slow tier
pytestmark = pytest.mark.slow


def _guard(idle_s: float) -> float:
    """A hang guard: ``idle_s`` on an idle machine, stretched on a loaded one (tests/timing.py)."""
    return baseline().guard(idle_s)


def _same(a: Metrics, b: Metrics) -> None:
    for f in dataclasses.fields(Metrics):
        x, y = getattr(a, f.name), getattr(b, f.name)
        assert (x == y) if isinstance(x, list) else (x.tobytes() == y.tobytes()), f.name


def _processes() -> dict[int, tuple[int, int, str]]:
    """pid -> (parent pid, session id, command line) of every process (Linux /proc)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()       # after "pid (comm) "
        out[int(d.name)] = (int(fields[1]), int(fields[3]), cmd)
    return out


def _running_tasks(title: str) -> list[int]:
    """Worker processes of this test's private cluster (descendants of this process) that are
    running a task called ``title`` (Ray names a busy worker ``ray::<task>``)."""
    procs = _processes()

    def mine(pid: int) -> bool:
        for _ in range(64):
            pid = procs.get(pid, (0,))[0]
            if pid == os.getpid():
                return True
            if pid <= 1:
                return False
        return False

    return [p for p, (_, _, cmd) in procs.items() if cmd.startswith(f"ray::{title}") and mine(p)]


def _kill_a_running_worker(deadline_s: float | None = None) -> int:
    deadline_s = _guard(30) if deadline_s is None else deadline_s
    t0 = time.monotonic()
    while time.monotonic() - t0 < deadline_s:
        busy = _running_tasks("_run_block")
        if busy:
            os.kill(busy[0], signal.SIGKILL)
            return busy[0]
        time.sleep(0.05)
    raise AssertionError("no Ray worker was running a block to kill")


def _gone(pid: int) -> bool:
    """The process has exited (a zombie its parent has not reaped yet counts)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat[stat.rindex(")") + 2:].split()[0] in ("Z", "X")


@pytest.fixture(scope="module")
def private_ray(ray_session):
    from exo_gym.sim.ray_backend import RayBackend

    be = RayBackend(workers=2)
    yield be
    be.close()


def test_a_killed_worker_changes_no_byte(private_ray):
    """SIGKILL a worker in the middle of its block: Ray retries the block on a new worker."""
    from exo_gym.sim.ray_backend import RayBackend

    cfg = SimConfig(controller="smc_irc", scenario="realistic", duration=4.0)
    _, g = cfg.gains_array()
    seeds = list(range(300))
    want = cfg.run_batch(np.broadcast_to(g, (len(seeds), *g.shape)), seeds).metrics
    parts, killed = [], None
    for start, m in private_ray.map_batches(cfg, g, seeds, 10):
        parts.append((start, m))
        if killed is None:
            killed = _kill_a_running_worker()     # after the first block: the workers are busy
    assert _gone(killed)
    assert [s for s, _ in parts] == list(range(0, len(seeds), 10))
    _same(Metrics.concat(m for _, m in parts), want)

    # the control: without retries the same kill loses the block, and says so
    fragile = RayBackend(workers=2, max_retries=0)
    with pytest.raises(RuntimeError, match="Ray task failed"):
        for i, _ in enumerate(fragile.map_batches(cfg, g, seeds[:120], 10)):
            if i == 0:
                _kill_a_running_worker()


# --- two nodes on this machine ---------------------------------------------------------------------

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ray_start(args: list[str], env: dict, log: Path) -> subprocess.Popen:
    """``ray start ... --block`` in a session of its own (so that its process group, and every
    process of that session, can be stopped without touching any other Ray on the machine)."""
    exe = Path(sys.executable).with_name("ray")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "ray.scripts.scripts"]
    fh = log.open("w")
    return subprocess.Popen([*cmd, "start", *args, "--num-cpus", "1", "--disable-usage-stats", "--block"],
                            env=env, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)


def _stop(procs: list[subprocess.Popen]) -> None:
    """SIGTERM to each node's process group (ray start shuts its processes down), then SIGKILL to
    whatever is left in their sessions (workers run in process groups of their own)."""
    sessions = {p.pid for p in procs}
    for p in procs:
        if p.poll() is None:
            _quietly(os.killpg, p.pid, signal.SIGTERM)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 15 and any(p.poll() is None for p in procs):
        time.sleep(0.2)
    for pid, (_, sid, _) in _processes().items():
        if sid in sessions:
            _quietly(os.kill, pid, signal.SIGKILL)
    for p in procs:
        _quietly(p.wait, 10)


def _quietly(fn, *args) -> None:
    try:
        fn(*args)
    except (OSError, subprocess.TimeoutExpired):
        pass


def _wait_started(proc: subprocess.Popen, log: Path, timeout_s: float | None = None) -> None:
    """Until ``ray start`` says the node runs (it prints "Ray runtime started.")."""
    timeout_s = _guard(120) if timeout_s is None else timeout_s
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        text = log.read_text()
        if "Ray runtime started" in text:
            return
        assert proc.poll() is None, f"ray start exited: {text[-2000:]}"
        time.sleep(0.2)
    raise AssertionError(f"ray start did not start in {timeout_s} s: {log.read_text()[-2000:]}")


def _nodes(address: str, env: dict) -> list[float]:
    """CPUs of the cluster's alive nodes (asked from a subprocess: this process stays unconnected)."""
    code = ("import ray, logging\n"
            f"ray.init(address={address!r}, log_to_driver=False, logging_level=logging.ERROR)\n"
            "print(sorted(n['Resources'].get('CPU', 0) for n in ray.nodes() if n['Alive']))\n")
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=_guard(120))
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_two_nodes_give_the_local_result(tmp_path):
    """A head and a worker node of one CPU each, started the way docs/cluster.md says; the
    robustness study across them writes the bytes of the local one, and both nodes ran tasks."""
    port = _free_port()
    address = f"127.0.0.1:{port}"
    env = {k: v for k, v in os.environ.items() if k not in ("RAY_ADDRESS", "RAY_AUTH_TOKEN_PATH")}
    # a token of this test's own: Ray's token authentication without touching ~/.ray
    env.update(RAY_AUTH_TOKEN=secrets.token_hex(32), EXO_GYM_QUIET_COMPILE="1")
    logs = [tmp_path / "head.log", tmp_path / "worker.log"]
    # Ray's socket paths must stay under 107 bytes: a short temp dir, not pytest's long tmp_path
    temp = Path(tempfile.mkdtemp(prefix="exo-ray-"))
    procs = []
    try:
        procs.append(_ray_start(["--head", "--port", str(port), "--include-dashboard=false",
                                 "--ray-client-server-port", str(_free_port()),
                                 "--temp-dir", str(temp / "head")], env, logs[0]))
        _wait_started(procs[0], logs[0])
        procs.append(_ray_start(["--address", address, "--temp-dir", str(temp / "worker")],
                                env, logs[1]))
        _wait_started(procs[1], logs[1])
        assert _nodes(address, env) == [1.0, 1.0]

        study = ["robustness", "--controller", "smc_irc", "--scenario", "realistic", "--episodes", "80",
                 "--duration", "2", "--chunk", "5", "--seed", "3", "--no-figures", "--quiet"]
        runs = {}
        # local first: it compiles the kernel into the cache the nodes' workers load it from
        for backend in ("local", "ray"):
            extra = ["--backend", "ray", "--address", address] if backend == "ray" else []
            out = tmp_path / backend
            p = subprocess.run([sys.executable, "-m", "exo_gym.cli", *study, *extra, "--out", str(out)],
                               env=env, cwd=tmp_path, capture_output=True, text=True, timeout=_guard(300))
            assert p.returncode == 0, p.stderr[-3000:]
            runs[backend] = out
        assert (runs["ray"] / "results.json").read_bytes() == (runs["local"] / "results.json").read_bytes()
        where = json.loads((runs["ray"] / "timing.json").read_text())["backend"]
        assert where["backend"] == "ray" and where["nodes"] == 2 and where["cluster_cpus"] == 2
        tasks = where["tasks_by_node"]
        assert len(tasks) == 2 and min(tasks.values()) >= 1 and sum(tasks.values()) == 80 // 5, tasks
    finally:
        _stop(procs)
        shutil.rmtree(temp, ignore_errors=True)
