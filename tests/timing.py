"""Wall-clock bounds that hold on a loaded machine.

A test that bounds how long something takes (a child that must stop soon after Ctrl-C, a guard
that turns a hang into a failure) states its bound relative to a baseline measured in this test
session on this machine, never as a bare number of seconds: the baseline is how long a fresh
interpreter takes to ``import exo_gym`` right now (the median of three child processes, measured
once per session: 0.6-0.9 s on an idle 2-core machine, 5.8 s under ten CPU hogs).  On a loaded
machine every process gets a fraction of a core, so the baseline and the time being bounded
stretch alike: ``max(k * baseline, floor)`` holds there as it does on an idle machine.  A test
that bounds how promptly something happens states and justifies its own ``k`` and ``floor``
(:meth:`Baseline.assert_within`); a hang guard, which a passing run never reaches, is the
number of seconds that suffices on an idle machine, stretched by how much slower this one is now
(:meth:`Baseline.guard`).

Waiting for a child to be *working* is counted in the child's own CPU time
(:func:`wait_for_cpu`), which a loaded machine does not shorten the way it shortens a
``time.sleep``: a child that has used more CPU than a tiny run of the same command needs in all
(:func:`run_cpu`) is past its start-up and into the long work.

Tests take the ``startup`` fixture (a test module imports ``startup_fixture``, which pytest knows
as ``startup``), or call :func:`baseline` where no fixture reaches (a module-level helper).
"""

from __future__ import annotations

import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest

__all__ = ["Baseline", "baseline", "startup_fixture", "cpu_seconds", "wait_for_cpu", "run_cpu"]

#: what the baseline times: a fresh interpreter importing the package (numba, numpy, gymnasium)
BASELINE_CMD = [sys.executable, "-c", "import exo_gym"]

#: the baseline on an idle 2-core machine (measured 0.57-0.94 s while these bounds were set)
IDLE_S = 0.8


def _time_once() -> float:
    t0 = time.perf_counter()
    subprocess.run(BASELINE_CMD, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   timeout=600)
    return time.perf_counter() - t0


class Baseline:
    """The session's start-up time of ``python -c "import exo_gym"``, in seconds."""

    def __init__(self, runs: int = 3):
        self.runs = runs
        self.samples: list[float] = []
        self._seconds: float | None = None

    def measure(self) -> float:
        """Time ``runs`` fresh interpreters now; keep the larger of this and any earlier median
        (a machine that got busier since is slower now)."""
        got = [_time_once() for _ in range(self.runs)]
        self.samples += got
        med = statistics.median(got)
        self._seconds = med if self._seconds is None else max(self._seconds, med)
        return self._seconds

    @property
    def seconds(self) -> float:
        return self.measure() if self._seconds is None else self._seconds

    def bound(self, k: float, floor: float) -> float:
        """``max(k * baseline, floor)`` seconds."""
        return max(k * self.seconds, floor)

    def guard(self, idle_s: float) -> float:
        """A hang guard: ``idle_s`` seconds (what suffices on an idle machine), or as many
        baselines as that is there, if more: ``max(idle_s / IDLE_S * baseline, idle_s)``."""
        return self.bound(k=idle_s / IDLE_S, floor=idle_s)

    def assert_within(self, took: float, k: float, floor: float, what: str) -> None:
        """``took <= max(k * baseline, floor)``.  Before failing, the baseline is measured once
        more: a load that began after the first measurement slows both alike."""
        # on the process's own stderr, past capsys (a test may compare what it captured): pytest
        # shows it for a failed test, and with -rP for a passed one
        print(f"timing: {what} took {took:.2f} s; bound max({k:g} x {self.seconds:.2f} s, {floor:g} s) = "
              f"{self.bound(k, floor):.2f} s", file=sys.__stderr__ or sys.stderr, flush=True)
        if took <= self.bound(k, floor):
            return
        self.measure()
        limit = self.bound(k, floor)
        assert took <= limit, (f"{what} took {took:.2f} s, over max({k:g} x baseline, {floor:g} s) = "
                               f"{limit:.2f} s (baseline: `import exo_gym` in a fresh interpreter, "
                               f"{self.seconds:.2f} s; samples {[round(s, 2) for s in self.samples]})")

    def __repr__(self) -> str:
        return f"Baseline({self.seconds:.3f} s)"


_BASELINE = Baseline()


def baseline() -> Baseline:
    """The session's :class:`Baseline` (measured on first use)."""
    return _BASELINE


@pytest.fixture(scope="session", name="startup")
def startup_fixture() -> Baseline:
    """The session's :class:`Baseline`, measured when the first test asks for it."""
    _BASELINE.seconds  # noqa: B018  (measure now, not inside the test's own timing)
    return _BASELINE


_TICK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds used so far by the live process ``pid`` (all its threads), or
    None once it has exited (Linux ``/proc``)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()      # after "pid (comm) "
    if fields[0] in ("Z", "X"):
        return None
    return (int(fields[11]) + int(fields[12])) / _TICK


def wait_for_cpu(proc: subprocess.Popen, cpu_s: float, hang_s: float) -> bool:
    """Wait until ``proc`` has used ``cpu_s`` seconds of CPU: True, or False if it exited first.
    ``hang_s`` of wall time is a guard against a child that never gets there."""
    t0 = time.monotonic()
    while True:
        used = cpu_seconds(proc.pid)
        if used is None or proc.poll() is not None:
            return False
        if used >= cpu_s:
            return True
        assert time.monotonic() - t0 < hang_s, (f"the child used {used:.2f} of {cpu_s:.2f} CPU seconds "
                                                f"in {hang_s:.0f} s of wall time")
        time.sleep(0.02)


def run_cpu(argv: list[str], timeout: float, **kwargs) -> tuple[float, subprocess.CompletedProcess]:
    """Run ``argv`` to completion: (its CPU seconds, user + system, with its children; the
    completed process, output captured as text)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    done = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, **kwargs)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), done
