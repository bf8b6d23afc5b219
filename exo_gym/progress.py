"""Signs of life for long commands: tqdm bars, one-line stages and the closing wall time.

The one home of the command line's progress: every helper writes to stderr and only when it
is a terminal, so pipes, logs and tests see none of it (stdout stays the command's result).
``EXO_GYM_NO_PROGRESS=1`` turns it off on a terminal too.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["on_terminal", "bar", "ticking", "stage", "wall_time"]


def on_terminal() -> bool:
    """True when progress should show: stderr is a terminal and ``EXO_GYM_NO_PROGRESS`` is unset."""
    if os.environ.get("EXO_GYM_NO_PROGRESS"):
        return False
    isatty = getattr(sys.stderr, "isatty", None)
    return bool(isatty and isatty())


def bar(total: int, desc: str, unit: str = "it", disable: bool = False, **kwargs):
    """A tqdm bar on stderr, shown only :func:`on_terminal` (and not ``disable``); it clears its
    line when closed (``leave=False``) so that a finished command ends clean."""
    from tqdm import tqdm

    opts = {"leave": False, "mininterval": 0.5, "dynamic_ncols": True, **kwargs}
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr,
                disable=disable or not on_terminal(), **opts)


@contextmanager
def ticking(progress, every_s: float = 1.0) -> Iterator[None]:
    """Redraw ``progress`` (a :func:`bar`) every ``every_s`` seconds inside the block, so that its
    elapsed time moves while one long step (a compile, an evaluation) gives it no update."""
    if progress.disable:
        yield
        return
    stop = threading.Event()

    def redraw() -> None:
        while not stop.wait(every_s):
            progress.refresh()

    thread = threading.Thread(target=redraw, name="exo-gym-progress", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


def stage(message: str) -> None:
    """One line saying what starts now (e.g. a compile that takes minutes), on a terminal only."""
    if on_terminal():
        print(message, file=sys.stderr, flush=True)


@contextmanager
def wall_time(what: str) -> Iterator[None]:
    """Print ``<what>: <s> s wall time`` on stderr when the block ends normally, on a terminal."""
    t0 = time.perf_counter()
    yield
    if on_terminal():
        print(f"{what}: {time.perf_counter() - t0:.1f} s wall time", file=sys.stderr, flush=True)
