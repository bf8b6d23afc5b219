"""Fault-injection audit: every option of every command, and every scenario field, given hostile values.

Each case runs ``exo_gym.cli.main`` in a forked child of a process that has compiled every kernel
once (so a case costs a fraction of a second), in a fresh temporary folder, with its address space
capped (``--memory-gib``) and a wall-clock timeout. A case is classified by what it ended with:

* ``REFUSED``: exit 2 and exactly one ``exo-gym COMMAND: error: ...`` line (a refusal);
* ``RC0``: it ran (legitimate for values that are valid, if extreme: read them);
* ``CRASH``: a traceback, an ``internal error``, an uncaught exception or a signal;
* ``TIMEOUT``: it ran past ``--timeout`` seconds (for inputs this small, a hang);
* ``REFUSED-MULTI``: exit 2 but not one error line.

Usage (a source checkout; POSIX, since it forks)::

    python scripts/fault_audit.py                         # every command but train and bench
    python scripts/fault_audit.py --commands simulate,tune --value nan --value abc
    python scripts/fault_audit.py --scenario-fields       # each scenario field, simulate and robustness

Exit status 1 if any case is CRASH, TIMEOUT or REFUSED-MULTI; every case goes to ``--out`` (JSON lines).
``NUMBA_NUM_THREADS=1`` is set so that no thread pool exists when the children fork.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import importlib
import io
import json
import os
import resource
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the smallest work of each command: the option under test replaces its own entry here
BASE = {
    "simulate": ["--duration", "0.1"],
    "compare": ["--duration", "0.1", "--no-figures"],
    "convergence": ["--duration", "0.1", "--substeps-list", "1,2"],
    "robustness": ["--controller", "smc", "--episodes", "2", "--duration", "0.1", "--no-figures"],
    "tune": ["--controller", "smc", "--budget", "10", "--duration", "0.1"],
    "pareto": ["--controller", "smc", "--budget", "10", "--duration", "0.1", "--eps", "2"],
    "benchmark": ["--controllers", "smc", "--budget", "10", "--duration", "0.1", "--no-figures"],
    "evaluate": ["--model", "no-such-run"],
    "sweep": ["--config", str(ROOT / "agents" / "configs" / "sweep_episodic_nominal.yaml")],
    "export": ["--target", "c"],
    "train": ["--timesteps", "64"],
}
DEFAULT_COMMANDS = [c for c in BASE if c != "train"]
VALUES = ["nan", "inf", "-inf", "-1", "0", "1e308", "1e-320", "abc", "", "1e20", "99999999999999999999",
          "schwartz:bogus", "winter,", "x.csv", "/dev/null", ",", "a b"]
#: options whose hostile values are tested elsewhere (tests/cli/test_fault_*.py): network, folders
SKIP = {"-h", "--help", "--overwrite", "--no-limits", "--resume", "--out", "--address", "--connect-timeout",
        "--backend", "--workers", "--plugin"}
SCENARIO_VALUES = [float("nan"), float("inf"), -1.0, 0.0, 1e308, 1e-320, "abc", True, None, [1, 2],
                   [1e308, 0, 0], {"a": 1}, 10**30]


def options(name: str) -> list[tuple[str, bool]]:
    """(longest option string, has choices) of each option of command ``name``."""
    from exo_gym import cli

    module = importlib.import_module(cli.COMMANDS[name][0])
    parser = cli._Parser(prog=name)
    module.add_arguments(name, parser)
    out = []
    for a in parser._actions:
        if not a.option_strings or a.nargs == 0:
            continue
        opt = max(a.option_strings, key=len)
        if opt not in SKIP:
            out.append((opt, a.choices is not None))
    return out


def prewarm() -> None:
    """Compile (or load) every controller's kernels in this process: the children inherit them."""
    import numpy as np

    from exo_gym.control.registry import controller_names
    from exo_gym.sim.config import SimConfig

    for c in controller_names():
        cfg = SimConfig(controller=c, duration=0.02)
        cfg.run(None)
        g = cfg.gains_array(None)[1]
        cfg.run_batch(np.stack([g, g]), [0, 1])


def run_case(argv: list[str], timeout: float, memory_gib: float) -> dict:
    """``exo-gym ARGV`` in a forked child: its exit status, stderr, seconds and what it left."""
    from exo_gym import cli

    tmp = tempfile.mkdtemp(prefix="fault-audit-")
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:                                      # the child: never returns
        os.close(r)
        os.chdir(tmp)
        cap = int(memory_gib * 2**30)
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
        err, out = io.StringIO(), io.StringIO()
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
                rc = cli.main(argv)
        except SystemExit as exc:
            rc = exc.code if isinstance(exc.code, int) else 1
        except BaseException as exc:                  # noqa: BLE001 (what escapes main is the finding)
            rc = 99
            err.write(f"UNCAUGHT {type(exc).__name__}: {exc}")
        os.write(w, json.dumps({"rc": rc, "err": err.getvalue()[-2000:]}).encode())
        os._exit(0)
    os.close(w)
    t0 = time.monotonic()
    status = 0
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        if time.monotonic() - t0 > timeout:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            os.close(r)
            shutil.rmtree(tmp, ignore_errors=True)
            return {"rc": "timeout", "err": "", "s": timeout, "left": []}
        time.sleep(0.02)
    chunks = []
    while chunk := os.read(r, 65536):
        chunks.append(chunk)
    os.close(r)
    left = sorted(str(p.relative_to(tmp)) for p in Path(tmp).rglob("*"))[:5]
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        res = json.loads(b"".join(chunks))
    except ValueError:
        res = {"rc": f"died (status {status})", "err": ""}
    return {**res, "s": round(time.monotonic() - t0, 2), "left": left}


def classify(res: dict) -> str:
    err = res.get("err", "")
    if res["rc"] == "timeout":
        return "TIMEOUT"
    died = str(res["rc"]).startswith("died")
    if died or any(w in err for w in ("Traceback", "internal error", "UNCAUGHT")):
        return "CRASH"
    if res["rc"] == 2:
        errors = [ln for ln in err.splitlines() if ": error: " in ln]
        return "REFUSED" if len(errors) == 1 else "REFUSED-MULTI"
    return f"RC{res['rc']}"


def option_cases(commands: list[str], values: list[str]):
    for name in commands:
        for opt, has_choices in options(name):
            for v in (["bogus", ""] if has_choices else values):
                base = list(BASE[name])
                if opt in base:
                    i = base.index(opt)
                    del base[i:i + 2]
                yield f"{name} {opt}={v!r}", [name, *base, opt, v]


def scenario_cases(folder: Path):
    from exo_gym.sim.scenario import PRESETS

    realistic = PRESETS["realistic"]
    for f in dataclasses.fields(realistic):
        if f.name == "name":
            continue
        for v in SCENARIO_VALUES:
            data = {**realistic.to_dict(), "name": "audit", f.name: v}
            if f.name.startswith("rom_"):
                data["joint_limits"] = True
            path = folder / f"{f.name}-{len(list(folder.iterdir()))}.json"
            path.write_text(json.dumps(data, allow_nan=True))
            yield f"scenario {f.name}={v!r}", ["simulate", "--duration", "0.2", "--scenario", str(path)]
            yield f"scenario {f.name}={v!r}", ["robustness", "--controller", "smc", "--episodes", "3",
                                               "--duration", "0.2", "--no-figures", "--scenario", str(path)]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--commands", default=",".join(DEFAULT_COMMANDS),
                   help=f"comma-separated commands (default {','.join(DEFAULT_COMMANDS)}; train is slow)")
    p.add_argument("--value", dest="values", action="append", default=None,
                   help="a value to give every option; repeat it for several (default: the built-in list)")
    p.add_argument("--scenario-fields", action="store_true", help="audit the scenario file's fields instead")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds a case may take (default 60)")
    p.add_argument("--memory-gib", type=float, default=4.0, help="address space of a case (default 4)")
    p.add_argument("--out", default="runs/fault-audit.jsonl", help="every case, JSON lines")
    args = p.parse_args(argv)
    # before numba is imported (prewarm imports it): no thread pool to fork, quiet children.  Set
    # here, not at import, so that importing this module (its test does) changes nothing
    os.environ["NUMBA_NUM_THREADS"] = "1"
    os.environ.setdefault("MPLBACKEND", "Agg")
    os.environ.setdefault("EXO_GYM_QUIET_COMPILE", "1")
    os.environ.setdefault("EXO_GYM_NO_PROGRESS", "1")
    prewarm()
    scratch = Path(tempfile.mkdtemp(prefix="fault-audit-files-"))
    cases = (scenario_cases(scratch) if args.scenario_fields
             else option_cases(args.commands.split(","), args.values or VALUES))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    counts: dict[str, int] = {}
    bad = 0
    with open(args.out, "w") as log:
        for what, case_argv in cases:
            res = run_case(case_argv, args.timeout, args.memory_gib)
            kind = classify(res)
            counts[kind] = counts.get(kind, 0) + 1
            log.write(json.dumps({"case": what, "argv": case_argv, "class": kind, **res}) + "\n")
            if kind in ("CRASH", "TIMEOUT", "REFUSED-MULTI"):
                bad += 1
                last = res.get("err", "").strip().splitlines()[-1:] or [""]
                print(f"{kind}: {' '.join(case_argv)} :: {last[0][:200]}", flush=True)
    shutil.rmtree(scratch, ignore_errors=True)
    print("cases: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) + f"; log {args.out}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
