"""Fault injection for ``--address``: a Ray address that is malformed, unreachable or not Ray is
refused in ONE line naming ``--address`` (exit 2) within about ``--connect-timeout`` seconds,
before any folder is made, by every command that takes ``--address``.

No Ray cluster is started here (fast tier): the addresses are loopback ones where nothing
listens, or a plain TCP listener opened by the test (something that is not Ray).
"""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest

from exo_gym.cli import main
from tests.cli.faults import refused
from tests.timing import startup_fixture  # noqa: F401 (the `startup` fixture)

pytestmark = pytest.mark.filterwarnings("ignore")

ROOT = Path(__file__).resolve().parents[2]
SWEEP_CONFIG = str(ROOT / "agents" / "configs" / "sweep_episodic_nominal.yaml")

# every command with --address, small enough that a case the check missed would finish (or fail
# for another reason) quickly; each writes under --out DIR, which must not appear
COMMANDS = {
    "robustness": ["robustness", "--controller", "smc", "--episodes", "2", "--duration", "0.2",
                   "--no-figures", "--backend", "ray"],
    "tune": ["tune", "--controller", "smc", "--budget", "20", "--duration", "0.2", "--backend", "ray"],
    "pareto": ["pareto", "--controller", "smc", "--budget", "20", "--duration", "0.2", "--eps", "2",
               "--backend", "ray"],
    "benchmark": ["benchmark", "--controllers", "smc", "--budget", "20", "--duration", "0.2",
                  "--no-figures", "--backend", "ray"],
    "evaluate": ["evaluate", "--model", "{tmp}/no_model", "--backend", "ray"],
    "sweep": ["sweep", "--config", SWEEP_CONFIG],
}


@pytest.fixture()
def not_ray():
    """A plain TCP listener on loopback that accepts connections and never answers."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    s.listen(16)
    try:
        yield f"127.0.0.1:{s.getsockname()[1]}"
    finally:
        s.close()


def _refused(argv: list[str], tmp_path: Path, capsys, words: list[str]) -> tuple[str, float]:
    """Run ``exo-gym ARGV --out tmp/out``: one error line naming ``words``, exit 2, nothing made
    under ``tmp_path`` (not even an empty folder).  (The line, seconds taken.)"""
    args = [a.replace("{tmp}", str(tmp_path)) for a in argv] + ["--out", str(tmp_path / "out")]
    t0 = time.monotonic()
    line = refused(args, words, capsys, tmp_path, no_new_paths=True, whole_stderr=True)
    return line, time.monotonic() - t0


@pytest.mark.parametrize("cmd", list(COMMANDS))
@pytest.mark.parametrize("address,words", [
    ("127.0.0.1:1", ["--address", "127.0.0.1:1", "no Ray cluster answers"]),   # nothing listens
    ("127.0.0.1:99999", ["--address", "65535"]),
    ("127.0.0.1:0", ["--address", "65535"]),
    ("", ["--address", "empty"]),
    ("  ", ["--address", "empty"]),
    ("foo", ["--address", "host:port"]),
    ("127.0.0.1:", ["--address", "host:port"]),
    ("ray://127.0.0.1:10001", ["--address", "Ray Client"]),
], ids=["nothing-listens", "port-99999", "port-0", "empty", "blank", "no-port", "empty-port", "ray-client"])
def test_bad_address_is_refused_before_any_folder(cmd, address, words, tmp_path, capsys, startup):
    _, took = _refused([*COMMANDS[cmd], "--address", address], tmp_path, capsys, words)
    # no network wait at all here (a refused connection is immediate): seconds, not Ray's minutes
    startup.assert_within(took, k=3, floor=5.0, what=f"exo-gym {cmd} refusing --address {address!r}")


@pytest.mark.parametrize("cmd", list(COMMANDS))
def test_a_listener_that_is_not_ray_is_refused_within_the_connect_timeout(cmd, not_ray, tmp_path, capsys,
                                                                          startup):
    line, took = _refused([*COMMANDS[cmd], "--address", not_ray, "--connect-timeout", "1"], tmp_path,
                          capsys, ["--address", not_ray, "not a Ray cluster", "--connect-timeout"])
    # the GCS probe waits 1 s (the timeout), plus the command's start (imports, a few baselines)
    assert took >= 0.9, f"refused in {took:.2f} s: the probe did not wait for an answer"
    startup.assert_within(took, k=4, floor=6.0, what=f"exo-gym {cmd} refusing a non-Ray listener")


@pytest.mark.parametrize("value,words", [
    ("0", ["--connect-timeout", "> 0"]),
    ("-1", ["--connect-timeout"]),
    ("nan", ["--connect-timeout"]),
    ("inf", ["--connect-timeout"]),
    ("1e9", ["--connect-timeout", "at most"]),
    ("ten", ["--connect-timeout", "not a number"]),
])
@pytest.mark.parametrize("cmd", ["tune", "sweep"])
def test_bad_connect_timeout_is_refused(cmd, value, words, tmp_path, capsys):
    _refused([*COMMANDS[cmd], "--address", "127.0.0.1:1", "--connect-timeout", value], tmp_path, capsys,
             words)


@pytest.mark.parametrize("cmd", list(COMMANDS))
def test_connect_timeout_without_address_is_refused(cmd, tmp_path, capsys):
    _refused([*COMMANDS[cmd], "--connect-timeout", "5"], tmp_path, capsys, ["--connect-timeout", "--address"])


@pytest.mark.parametrize("cmd", ["robustness", "tune", "pareto", "benchmark", "evaluate"])
def test_address_with_the_local_backend_is_refused_before_connecting(cmd, not_ray, tmp_path, capsys):
    argv = [a for a in COMMANDS[cmd] if a not in ("--backend", "ray")]
    line, took = _refused([*argv, "--address", not_ray], tmp_path, capsys, ["--address", "--backend ray"])
    assert took < 0.9 or "not a Ray" not in line      # it did not probe the listener first


def test_check_address_library_calls():
    """The one check the CLI, the ray backend and sweep() share."""
    from exo_gym.sim.backend import check_address, parse_address

    assert parse_address(" 10.0.0.5:6379 ") == ("10.0.0.5", 6379)
    assert parse_address("[::1]:6379") == ("::1", 6379)
    assert parse_address("auto") is None
    for bad in ("", None, "x", "h:65536", "h:-1"):
        with pytest.raises(ValueError, match="--address"):
            parse_address(bad)
    for t in (0, -1, float("nan"), 1e9, True, "5"):
        with pytest.raises(ValueError, match="--connect-timeout"):
            check_address("127.0.0.1:1", t)
    with pytest.raises(ValueError, match="no Ray cluster answers"):
        check_address("127.0.0.1:1", 1.0)


def _task_error(cause: Exception, dual: bool = True):
    """What ``ray.get`` raises for a task that raised ``cause`` (no cluster needed to build it):
    ``RayTaskError(ValueError)`` and the like, or a plain ``RayTaskError`` (``dual=False``, as Ray
    raises when it cannot subclass the cause's class)."""
    exceptions = pytest.importorskip("ray.exceptions")
    tb = f"Traceback (most recent call last):\n  File \"x.py\", line 1\n{type(cause).__name__}: {cause}"
    exc = exceptions.RayTaskError("_held_out", tb, cause, proctitle="ray::_held_out()", pid=4242,
                                  ip="127.0.0.1")
    return exc.as_instanceof_cause() if dual else exc


@pytest.mark.parametrize("cause,rc,words", [
    (ValueError("--model run/x: model.zip is truncated"), 2, ["model.zip is truncated"]),
    (OSError(28, "No space left on device"), 2, ["No space left on device"]),
    (RuntimeError("kernel blew up"), 1, ["internal error", "RuntimeError", "kernel blew up"]),
], ids=["value-error", "os-error", "bug"])
def test_a_ray_task_error_is_one_line_naming_the_tasks_error(cause, rc, words, monkeypatch, capsys):
    import exo_gym.cli.core as core

    def run(name, args):
        raise _task_error(cause)

    monkeypatch.setattr(core, "run", run)
    assert main(["simulate"]) == rc
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("exo-gym simulate: error: "), err
    assert "ray::" not in err and "pid=" not in err and "Traceback" not in err, err
    for w in words:
        assert w in lines[0], f"{w!r} not in {lines[0]}"


def test_a_nested_ray_task_error_is_unwrapped(monkeypatch, capsys):
    import exo_gym.cli.core as core

    inner = _task_error(ValueError("--scenario x.json: bogus_field is not a scenario field"))

    def run(name, args):
        raise _task_error(inner, dual=False)

    monkeypatch.setattr(core, "run", run)
    assert main(["simulate"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == ("exo-gym simulate: error: --scenario x.json: bogus_field is not a scenario "
                           "field"), err


def test_sweep_library_call_checks_the_address_before_its_folder(tmp_path):
    """agents.sweep.sweep(address=...) refuses as the command does, before the sweep folder."""
    pytest.importorskip("ray")
    from agents.sweep import sweep

    for address in ("127.0.0.1:1", "", "foo"):
        with pytest.raises(ValueError, match="--address"):
            sweep(config=SWEEP_CONFIG, out=str(tmp_path / "s"), address=address, progress=False)
    assert not list(tmp_path.iterdir())


def test_a_real_ray_address_passes_the_check(ray_session, tmp_path, capsys):
    """The other side (slow tier: the session's Ray): the GCS of a running cluster passes the check
    in well under the timeout, and a command given that --address runs."""
    import ray

    address = ray.get_runtime_context().gcs_address
    from exo_gym.sim.backend import check_address

    t0 = time.monotonic()
    assert check_address(address, 5.0) == address
    assert time.monotonic() - t0 < 5.0
    out = tmp_path / "r"
    rc = main(["robustness", "--controller", "smc", "--episodes", "2", "--duration", "0.2", "--no-figures",
               "--quiet", "--backend", "ray", "--address", address, "--connect-timeout", "5",
               "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    assert (out / "timing.json").exists()


@pytest.mark.parametrize("cmd", ["tune", "sweep"])
def test_address_auto_is_checked_too(cmd, not_ray, tmp_path, capsys, monkeypatch):
    """``--address auto`` names RAY_ADDRESS (else the cluster ray start recorded here): that address
    is checked like a given one, before any folder."""
    pytest.importorskip("ray")
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:1")
    _refused([*COMMANDS[cmd], "--address", "auto"], tmp_path, capsys,
             ["--address auto", "127.0.0.1:1", "no Ray cluster answers"])
    monkeypatch.setenv("RAY_ADDRESS", not_ray)
    _refused([*COMMANDS[cmd], "--address", "auto", "--connect-timeout", "1"], tmp_path, capsys,
             ["--address auto", "not a Ray cluster"])


def _config_with(tmp_path: Path, cpu: int) -> str:
    """The shipped episodic sweep config asking ``cpu`` CPUs per trial."""
    text = Path(SWEEP_CONFIG).read_text().replace("resources: {cpu: 1}", f"resources: {{cpu: {cpu}}}")
    assert f"cpu: {cpu}" in text
    path = tmp_path / "cfg" / "sweep.yaml"
    path.parent.mkdir()
    path.write_text(text)
    return str(path)


def test_a_trial_larger_than_every_cluster_node_is_refused_before_the_folder(ray_session, tmp_path, capsys):
    """With --address, ``resources.cpu`` is checked against the cluster's largest node once joined
    (slow tier: the session's 2-CPU Ray), before the sweep folder is made."""
    import ray

    address = ray.get_runtime_context().gcs_address
    config = _config_with(tmp_path, 64)
    refused(["sweep", "--config", config, "--address", address, "--out", str(tmp_path / "out")],
            ["resources.cpu", "64", "the largest node", "--address"], capsys, tmp_path, no_new_paths=True)


def test_ray_failing_to_start_after_the_check_leaves_no_folder(tmp_path, capsys, monkeypatch):
    """``ray.init`` failing after the address check passed (a version mismatch, a cluster gone in
    between) is one line, and the sweep folder is not made (nor is a resumed sweep's file touched)."""
    ray = pytest.importorskip("ray")

    def broken_init(*args, **kwargs):
        raise RuntimeError("Version mismatch: the cluster runs Ray 2.0.0\nmore detail")

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", broken_init)
    line = refused(["sweep", "--config", SWEEP_CONFIG, "--out", str(tmp_path / "out")],
                   ["Ray did not start", "Version mismatch"], capsys, tmp_path, no_new_paths=True)
    assert "more detail" not in line
