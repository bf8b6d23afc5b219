"""Fault injection across every command: malformed files, extreme numbers, bad output folders and
interrupts.  Every case must end in ONE line ``exo-gym CMD: error: ...`` naming what is wrong and
exit status 2 (130 for Ctrl-C): no traceback, no "internal error" (exit 1), no hang, no work
started and nothing written.

The cases are grouped by class, as in the hardening issue; ``CASES`` lists them so that a new
command or option gets its row here.  Commands run in this process (fast, no torch import for
the simulator commands); a watchdog alarm turns a hang into a failure.  The interrupt cases run
a child process and send it SIGINT.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

from exo_gym.cli import main
from tests.timing import (
    run_cpu,
    startup_fixture,  # noqa: F401 (the `startup` fixture)
    wait_for_cpu,
)

pytestmark = pytest.mark.filterwarnings("ignore")


@pytest.fixture(autouse=True)
def _watchdog(startup):
    """A case that starts the work it should refuse would run for minutes: fail it after 60 s on
    an idle machine (a refused case takes well under a second), stretched on a loaded one
    (tests/timing.py)."""
    limit = math.ceil(startup.guard(60))

    def fire(signum, frame):
        raise TimeoutError(f"case still running after {limit} s: a limit did not stop it up front")

    old = signal.signal(signal.SIGALRM, fire)
    signal.alarm(limit)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


@pytest.fixture()
def files(tmp_path: Path) -> dict[str, str]:
    """Malformed inputs of every kind, by name."""
    f = {}

    def put(name: str, text: str) -> None:
        p = tmp_path / name
        p.write_text(text)
        f[name] = str(p)

    put("list.json", "[1, 2, 3]")
    put("null.json", "null")
    put("gains_list.json", json.dumps({"controller": "smc", "gains": [1, 2]}))
    put("foo.json", json.dumps({"foo": 1}))
    put("unknown_gain.json", json.dumps({"controller": "smc", "gains": {"lam": 10, "zzz": 1}}))
    put("truncated.json", '{"controller": "smc", "gains": {"lam": ')
    put("nan.json", '{"controller": "smc", "gains": {"lam": NaN}}')
    put("empty.json", "")
    put("binary.json", "\x00\x01\x02")
    put("scenario_list.json", "[]")
    put("scenario_bogus.json", json.dumps({"bogus_field": 1}))
    put("file", "not a folder")
    put("config_list.json", "[]")
    d = tmp_path / "a_dir.json"
    d.mkdir()
    f["dir"] = str(d)
    f["missing"] = str(tmp_path / "does_not_exist.json")
    f["under_file"] = str(tmp_path / "file" / "out")
    full = tmp_path / "full"
    full.mkdir()
    (full / "keep.txt").write_text("precious")
    f["full"] = str(full)
    # model folders: an empty and a truncated model.zip, a config.json of []
    for name, content in (("empty_zip", b""), ("truncated_zip", b"PK\x03\x04 truncated")):
        m = tmp_path / name
        m.mkdir()
        (m / "model.zip").write_bytes(content)
        (m / "config.json").write_text(json.dumps({
            "mode": "episodic", "controller": "smc_irc",
            "env_kwargs": {"mode": "episodic", "controller": "smc_irc", "duration": 1.0}}))
        f[name] = str(m)
    m = tmp_path / "bad_config"
    m.mkdir()
    with zipfile.ZipFile(m / "model.zip", "w") as z:
        z.writestr("data", "{}")
    (m / "config.json").write_text("[]")
    f["bad_config"] = str(m)
    f["tmp"] = str(tmp_path)
    return f


BAD_GAINS = ["list.json", "null.json", "gains_list.json", "foo.json", "unknown_gain.json", "truncated.json",
             "nan.json", "empty.json", "binary.json", "dir", "missing"]



def _each_bad_gains(argv: list[str], out: str | None, words: list[str], flag: str = "--gains") -> list:
    """One case per malformed gains file, each with its own ``--out`` (if the command has one)."""
    cases = []
    for i, g in enumerate(BAD_GAINS):
        tail = ["--out", f"{{tmp}}/{out}_{i}"] if out else []
        cases.append(("files", [*argv, flag, f"{{{g}}}", *tail], words))
    return cases


# commands with --backend/--address/--workers, small enough that a case the refusal missed would
# finish quickly; evaluate's --workers 99 and --address need a trained model (tests/agents)
_BACKEND_CMDS = [
    ("tu", ["tune", "--controller", "smc", "--budget", "20", "--duration", "0.2"]),
    ("pa", ["pareto", "--controller", "smc", "--budget", "20", "--duration", "0.2", "--eps", "2"]),
    ("be", ["benchmark", "--controllers", "smc", "--budget", "20", "--duration", "0.2", "--no-figures"]),
    ("ev", ["evaluate", "--model", "{missing}"]),
]

# (class, argv with {name} placeholders for `files`, words the error line must contain)
CASES = [
    # --- malformed files where a gains file is expected -------------------------------------
    *_each_bad_gains(["simulate", "--controller", "smc"], None, ["gains"]),
    *_each_bad_gains(["robustness", "--controller", "smc", "--episodes", "2", "--duration", "1"], "r",
                     ["gains"]),
    *_each_bad_gains(["export", "--target", "c", "--controller", "smc"], "x", ["gains"]),
    *_each_bad_gains(["pareto", "--controller", "smc", "--budget", "20", "--duration", "1"], "p", [],
                     flag="--tuned"),
    ("files", ["simulate", "--scenario", "{scenario_list.json}"], ["scenario"]),
    ("files", ["simulate", "--scenario", "{scenario_bogus.json}"], ["bogus_field"]),
    ("files", ["simulate", "--scenario", "{dir}"], ["scenario"]),
    ("files", ["simulate", "--reference", "{missing}"], ["reference"]),
    ("files", ["simulate", "--reference", "{file}"], ["reference"]),
    ("files", ["export", "--target", "c", "--nominal", "{list.json}", "--out", "{tmp}/n1"], ["nominal"]),
    ("files", ["export", "--target", "c", "--nominal", "{foo.json}", "--out", "{tmp}/n2"], ["nominal"]),
    # --- output folders ----------------------------------------------------------------------------
    ("out", ["compare", "--reference", "sine", "--duration", "1", "--no-figures", "--out", "{file}"],
     ["--out"]),
    ("out", ["compare", "--reference", "sine", "--duration", "1", "--no-figures", "--out", "{under_file}"],
     ["--out"]),
    ("out", ["compare", "--reference", "sine", "--duration", "1", "--no-figures", "--out", "{full}"],
     ["--overwrite"]),
    ("out", ["robustness", "--episodes", "2", "--duration", "1", "--out", "{file}"], ["--out"]),
    ("out", ["robustness", "--episodes", "2", "--duration", "1", "--out", "{full}"], ["--overwrite"]),
    ("out", ["tune", "--controller", "smc", "--budget", "20", "--duration", "1", "--out", "{full}"],
     ["--overwrite"]),
    ("out", ["tune", "--controller", "smc", "--budget", "20", "--duration", "1", "--out", "{under_file}"],
     ["--out"]),
    ("out", ["pareto", "--controller", "smc", "--budget", "20", "--duration", "1", "--out", "{full}"],
     ["--overwrite"]),
    ("out", ["export", "--target", "c", "--out", "{full}"], ["--overwrite"]),
    ("out", ["export", "--target", "c", "--out", "{file}"], ["--out"]),
    ("out", ["simulate", "--duration", "1", "--trace", "{dir}"], ["trace"]),
    ("out", ["simulate", "--duration", "1", "--trace", "{under_file}"], ["trace"]),
    # --- extreme but finite numbers --------------------------------------------------------------
    ("numbers", ["simulate", "--wn", "1e200", "--zeta", "1e200"], ["wn"]),
    ("numbers", ["simulate", "--duration", "1e9"], ["duration"]),
    ("numbers", ["simulate", "--dt", "1e-12"], ["dt"]),
    ("numbers", ["simulate", "--dt", "1e308"], ["duration"]),
    ("numbers", ["simulate", "--substeps", "1000000000"], ["substeps"]),
    ("numbers", ["simulate", "--substeps", "9223372036854775808"], ["substeps"]),
    ("numbers", ["simulate", "--seed", "-1"], ["--seed"]),
    ("numbers", ["simulate", "--seed", "99999999999999999999999"], ["--seed"]),
    ("numbers", ["simulate", "--initial-offset", "inf"], ["--initial-offset"]),
    ("numbers", ["simulate", "--duration", "nan"], ["--duration"]),
    ("numbers", ["simulate", "--dt", "0.05"], ["--hf-cutoff"]),
    ("numbers", ["simulate", "--duration", "1e7", "--scenario", "realistic", "--trace", "{tmp}/t.csv"],
     ["duration"]),
    ("numbers", ["robustness", "--episodes", "100000000", "--out", "{tmp}/big"], ["episodes"]),
    ("numbers", ["robustness", "--duration", "1000", "--episodes", "100000", "--out", "{tmp}/big2"],
     ["RK4 steps"]),
    ("numbers", ["robustness", "--seed", "-5", "--out", "{tmp}/neg"], ["--seed"]),
    ("numbers", ["tune", "--controller", "smc", "--seeds", "100000000", "--out", "{tmp}/ts"], ["seeds"]),
    ("numbers", ["tune", "--controller", "smc_irc", "--bounds", "wn=1:1e308", "--budget", "4",
                 "--out", "{tmp}/tb"], ["wn"]),
    ("numbers", ["tune", "--controller", "smc", "--budget", "1000000000000", "--out", "{tmp}/tbud"],
     ["episodes"]),
    ("numbers", ["convergence", "--substeps", "1,1000000000"], ["substeps"]),
    ("numbers", ["export", "--target", "c", "--dt", "1e-300", "--out", "{tmp}/e1"], []),
    ("numbers", ["compare", "--duration", "1e9", "--out", "{tmp}/c1"], ["duration"]),
    ("numbers", ["bench", "--repeats", "100000000"], ["--repeats"]),
    ("numbers", ["bench", "--skip", "nonsense"], ["--skip"]),
    # --- model folders (no training needed: they are broken before anything loads) -----------------
    ("model", ["evaluate", "--model", "{empty_zip}", "--out", "{tmp}/ev1"], ["model.zip"]),
    ("model", ["evaluate", "--model", "{truncated_zip}", "--out", "{tmp}/ev2"], ["model.zip"]),
    ("model", ["evaluate", "--model", "{bad_config}", "--out", "{tmp}/ev3"], ["config.json"]),
    ("model", ["evaluate", "--model", "{missing}", "--out", "{tmp}/ev4"], []),
    ("model", ["export", "--target", "onnx", "--model", "{empty_zip}", "--out", "{tmp}/o1"], ["model.zip"]),
    ("model", ["export", "--target", "onnx", "--model", "{bad_config}", "--out", "{tmp}/o2"], []),
    # --- where the episodes run: --backend, --workers, --address ------------------------------------
    *[("backend", [*argv, "--backend", "bogus", "--out", f"{{tmp}}/{tag}b1"], ["--backend"])
      for tag, argv in _BACKEND_CMDS],
    *[("backend", [*argv, "--workers", "0", "--out", f"{{tmp}}/{tag}b2"], ["--workers"])
      for tag, argv in _BACKEND_CMDS],
    *[("backend", [*argv, "--workers", "99", "--out", f"{{tmp}}/{tag}b3"], ["--workers", "NUMBA_NUM_THREADS"])
      for tag, argv in _BACKEND_CMDS if tag != "ev"],
    *[("backend", [*argv, "--address", "127.0.0.1:6379", "--out", f"{{tmp}}/{tag}b4"], ["--address"])
      for tag, argv in _BACKEND_CMDS if tag != "ev"],
    # nothing listens on port 1: refused within the connect timeout, no cluster started
    *[("backend", [*argv, "--backend", "ray", "--address", "127.0.0.1:1", "--out", f"{{tmp}}/{tag}b5"],
       ["--address"]) for tag, argv in _BACKEND_CMDS if tag != "ev"],
    *[("backend", [*argv, "--backend", "ray", "--workers", "99", "--out", f"{{tmp}}/{tag}b6"], ["--workers"])
      for tag, argv in _BACKEND_CMDS if tag != "ev"],
    # --- train's configuration, refused before a run folder exists --------------------------------
    ("train", ["train", "--set", "learning_rate=abc", "--out", "{tmp}/tr1"], ["learning_rate"]),
    ("train", ["train", "--set", "ent_coef=[1,2]", "--out", "{tmp}/tr2"], ["ent_coef"]),
    ("train", ["train", "--set", "env_kwargs.bogus=1", "--out", "{tmp}/tr3"], ["bogus"]),
    ("train", ["train", "--set", "n_epochs=1000000000", "--out", "{tmp}/tr4"], ["n_epochs"]),
    ("train", ["train", "--set", "noequals", "--out", "{tmp}/tr5"], ["--set"]),
    ("train", ["train", "--set", "env_kwargs.gains={foo.json}", "--out", "{tmp}/tr6"], ["gains"]),
    ("train", ["train", "--config", "{list.json}", "--out", "{tmp}/tr7"], ["config"]),
    ("train", ["train", "--timesteps", "-5", "--out", "{tmp}/tr8"], ["--timesteps"]),
    ("train", ["train", "--resume", "{full}"], ["--resume"]),
    ("train", ["train", "--out", "{full}"], ["--overwrite"]),
]


def _ids():
    seen: dict[str, int] = {}
    out = []
    for cls, argv, _ in CASES:
        key = f"{cls}-{argv[0]}"
        seen[key] = seen.get(key, 0) + 1
        out.append(f"{key}-{seen[key]}")
    return out


@pytest.mark.parametrize("cls,argv,words", CASES, ids=_ids())
def test_bad_input_is_one_line_and_exit_2(cls, argv, words, files, capsys):
    if argv[0] in ("train", "evaluate") or (argv[0] == "export" and "onnx" in argv):
        pytest.importorskip("stable_baselines3")
    args = [re.sub(r"\{([^{}]+)\}", lambda m: files[m.group(1)], a) for a in argv]
    before = {p: p.stat().st_mtime_ns for p in Path(files["tmp"]).rglob("*") if p.is_file()}
    rc = main(args)
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert "Traceback" not in cap.err and "Traceback" not in cap.out
    assert rc == 2, f"exit {rc}, stderr:\n{cap.err}"
    errors = [ln for ln in lines if ln.startswith(f"exo-gym {argv[0]}: error: ")]
    assert len(errors) == 1, f"expected one error line, got:\n{cap.err}"
    for w in words:
        assert w.lower() in errors[0].lower(), f"{w!r} not named in: {errors[0]}"
    # nothing that was there is changed (the `full` folder keeps its file), no results appeared
    after = {p: p.stat().st_mtime_ns for p in Path(files["tmp"]).rglob("*") if p.is_file()}
    assert all(after.get(p) == t for p, t in before.items()), "an existing file was modified"
    new = [p for p in after if p not in before and not p.name.startswith(".")]
    assert not new, f"files written by a refused command: {new}"


@pytest.mark.parametrize("gains", [["--lam", "1e308"], ["--K", "1e300", "--phi", "1e-300"]],
                         ids=["lam-1e308", "K-1e300"])
def test_a_blow_up_is_a_failed_episode_in_strict_json(gains, capsys):
    """Extreme but valid gains: the episode fails as a numerical blow-up (not a success carrying
    1e303 Nm), and the JSON is strict (no Infinity/NaN), with the reason beside the nulls."""
    assert main(["simulate", "--controller", "smc", *gains, "--duration", "1", "--json"]) == 0
    text = capsys.readouterr().out

    def refuse(name):
        raise AssertionError(f"non-strict JSON constant {name}")

    d = json.loads(text, parse_constant=refuse)
    assert d["failed"] is True and "blow-up" in d["fail_reason"]
    assert all(v is None or 0 <= v <= 1 for v in d["hf_share"])


# --- interrupts ------------------------------------------------------------------------------------

def _interrupt(argv: list[str], ready_cpu_s: float, hang_s: float, tmp_path: Path) -> tuple[int, float, str]:
    """Start ``exo-gym ARGV``, wait until it has used ``ready_cpu_s`` of CPU (it is working), send
    SIGINT: (exit status, seconds from the signal to the exit, stderr)."""
    env = {**os.environ, "EXO_GYM_QUIET_COMPILE": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "exo_gym.cli", *argv], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_cpu(proc, ready_cpu_s, hang_s)
        assert proc.poll() is None, f"finished before the interrupt: {proc.communicate()}"
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=hang_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"exo-gym {argv[0]} ignored Ctrl-C for {hang_s:.0f} s") from None
        return proc.returncode, time.monotonic() - t0, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.slow
@pytest.mark.parametrize(("argv", "tiny"), [
    # 19000 s at 40 substeps: about 2 minutes of CPU uninterrupted (the limit on steps allows no
    # longer episode); a kernel call still does 500,000 RK4 steps (limits.KERNEL_CHUNK_RK4), a tenth
    # of a second
    (["simulate", "--controller", "smc", "--duration", "19000", "--substeps", "40"],
     ["simulate", "--controller", "smc", "--duration", "0.1"]),
    # 400 x 400 s episodes: about 3 CPU minutes uninterrupted (1.5 minutes on two threads)
    (["robustness", "--controller", "smc", "--episodes", "400", "--duration", "400", "--quiet", "--out", "r"],
     ["robustness", "--controller", "smc", "--episodes", "50", "--duration", "0.1", "--quiet", "--no-figures",
      "--overwrite", "--out", "tiny"]),
], ids=["simulate-long-episode", "robustness"])
def test_ctrl_c_stops_within_seconds_with_exit_130(argv, tiny, tmp_path, startup, monkeypatch):
    signal.alarm(0)              # the child has its own timeout
    hang_s = startup.guard(150)  # hang guards only, never reached by a passing run (tests/timing.py)
    # warm the kernel cache so the interrupt lands in the kernel, not in numba's compiler
    monkeypatch.chdir(tmp_path)
    assert main(tiny) == 0
    # Working, not starting: a tiny run of the same command (start, imports, the cached kernel
    # loaded, a tenth of a second simulated, exit) uses C CPU seconds in all; once the long child
    # has used 1.5 C (C is about 2 s) it is past all of that and inside its long loop, with over
    # 100 CPU seconds of work left.  Counted in the child's CPU time, which a busy machine does not
    # shorten the way it shortens a sleep.
    cpu, done = run_cpu([sys.executable, "-m", "exo_gym.cli", *tiny], timeout=hang_s, cwd=tmp_path,
                        env={**os.environ, "EXO_GYM_QUIET_COMPILE": "1"})
    assert done.returncode == 0, done.stderr
    rc, took, err = _interrupt(argv, 1.5 * cpu, hang_s, tmp_path)
    assert rc == 130, f"exit {rc}: {err}"
    assert "Traceback" not in err
    # Stopping means finishing the kernel call under way (a tenth of a second), unwinding and
    # exiting: measured 0.3-0.6 s idle and 4-5.5 s under ten CPU hogs, 0.45-0.95 baselines both
    # ways.  4 baselines leave room for noise and are over 25x less than the work left, at any
    # load; the 2 s floor covers a machine whose start-up is very fast.
    startup.assert_within(took, k=4, floor=2.0, what=f"exo-gym {argv[0]} stopping after Ctrl-C")


def test_the_fault_audit_script_finds_no_crash_on_a_sample(tmp_path):
    """scripts/fault_audit.py (the audit behind docs/safety.md's promises), on a sample small enough
    for the fast tier: every option of simulate and export given three hostile values, and its
    classifier on a crash it must report."""
    import importlib.util

    root = Path(__file__).resolve().parents[2]
    script = root / "scripts" / "fault_audit.py"
    log = tmp_path / "audit.jsonl"
    proc = subprocess.run([sys.executable, str(script), "--commands", "simulate,export", "--value", "nan",
                           "--value", "abc", "--value", "1e308", "--out", str(log)],
                          capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    cases = [json.loads(line) for line in log.read_text().splitlines()]
    assert len(cases) > 50 and {c["class"] for c in cases} <= {"REFUSED", "RC0"}
    before = dict(os.environ)
    spec = importlib.util.spec_from_file_location("fault_audit", script)
    audit = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(audit)
    assert dict(os.environ) == before          # importing it sets nothing (NUMBA_NUM_THREADS above all)
    assert audit.classify({"rc": 1, "err": "exo-gym x: error: internal error (KeyError: 'a')"}) == "CRASH"
    assert audit.classify({"rc": 2, "err": "exo-gym x: error: --dt must be > 0\n"}) == "REFUSED"
    assert audit.classify({"rc": "timeout", "err": ""}) == "TIMEOUT"
