"""Shared pieces of the command-line commands: options, value parsing, output folders."""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from exo_gym.control.registry import all_gain_names, controller_names, get_controller, make_gains
from exo_gym.io import dumps_strict
from exo_gym.runfiles import make_output_folder

__all__ = ["gain_value", "add_gain_options", "gains_from_args", "add_sim_options",
           "sim_config_kwargs", "run_dir", "add_out_option", "add_quiet_option", "to_json", "print_json",
           "positive_int", "nonnegative_int", "positive_float", "nonnegative_float", "finite_float",
           "seed_int", "finite_list", "output_file", "distinct_outputs", "add_backend_options",
           "backend_from_args", "add_address_options", "ray_address", "connect_timeout", "check_backend_args"]


def gain_value(text: str):
    """``"60"`` -> 60.0, ``"60,65,50"`` -> (60.0, 65.0, 50.0)."""
    parts = [p for p in text.replace(" ", "").split(",") if p]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number or 3 comma-separated numbers: {text!r}") from None
    if len(vals) == 1:
        return vals[0]
    if len(vals) == 3:
        return tuple(vals)
    raise argparse.ArgumentTypeError(f"give 1 value or 3 (hip,knee,ankle), got {len(vals)}: {text!r}")


def _int_at_least(text: str, low: int) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < low:
        raise argparse.ArgumentTypeError(f"must be {'> 0' if low == 1 else f'>= {low}'}, got {v}")
    return v


def positive_int(text: str) -> int:
    return _int_at_least(text, 1)


def nonnegative_int(text: str) -> int:
    return _int_at_least(text, 0)


def _float_bounded(text: str, positive: bool) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not np.isfinite(v) or v < 0 or (positive and v == 0):
        raise argparse.ArgumentTypeError(f"must be finite and {'> 0' if positive else '>= 0'}, got {text}")
    return v


def positive_float(text: str) -> float:
    return _float_bounded(text, positive=True)


def nonnegative_float(text: str) -> float:
    return _float_bounded(text, positive=False)


def gain_meaning(name: str) -> str:
    """What gain ``name`` is, with its unit, as the controllers that have it describe it."""
    for c in controller_names():
        spec = get_controller(c)
        if name in spec.gain_names and spec.c_code is not None:
            text = spec.c_code("zoh").get("gains", {}).get(name)
            if text:
                return text
    return f"gain {name}"


def finite_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not np.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text}")
    return v


def seed_int(text: str) -> int:
    """A seed: an integer in [0, 2**63)."""
    v = _int_at_least(text, 0)
    if v >= 2**63:
        raise argparse.ArgumentTypeError(f"must be below 2**63, got {v}")
    return v


def finite_list(text: str, option: str) -> list[float]:
    """``"1,2.5"`` -> [1.0, 2.5]: comma-separated finite numbers, none of them empty (``1,,2`` is
    refused, not read as 1,2).  Raises ValueError naming ``option``."""
    parts = [p.strip() for p in text.split(",")]
    if any(not p for p in parts):
        raise ValueError(f"{option} takes comma-separated numbers with none left empty, got {text!r}")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"{option} takes comma-separated numbers, got {text!r}") from None
    if not all(np.isfinite(v) for v in vals):
        raise ValueError(f"{option} takes finite numbers, got {text!r}")
    return vals


def plugin_args(args) -> list[str]:
    """``--plugin FILE`` for each plug-in file the command was given (its ``args.plugin``), to go
    right after ``exo-gym`` in the re-run commands the commands print and record."""
    out: list[str] = []
    for f in getattr(args, "plugin", None) or []:
        out += ["--plugin", str(f)]
    return out


def add_gain_options(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("gains (a value or hip,knee,ankle; Table 3 by default)")
    for name in all_gain_names():
        owners = [c for c in controller_names() if name in get_controller(c).gain_names]
        g.add_argument(f"--{name}", type=gain_value, default=None, metavar="V",
                       help=f"{gain_meaning(name)}; of {', '.join(owners)} (default: the --gains file's, "
                            "else Table 3)")
    g.add_argument("--gains", default=None, metavar="FILE",
                   help="JSON file with gains, e.g. a tuning result (default: Table 3)")


def gains_from_args(controller: str, args):
    """Gains object from ``--gains FILE`` plus single-gain options."""
    valid = set(get_controller(controller).gain_names)
    given = {n: getattr(args, n) for n in all_gain_names() if getattr(args, n, None) is not None}
    bad = set(given) - valid
    if bad:
        raise ValueError(f"--{sorted(bad)[0]} is not a gain of {controller} "
                         f"(its gains: {', '.join(sorted(valid))})")
    return make_gains(controller, getattr(args, "gains", None), **given)


def add_sim_options(parser: argparse.ArgumentParser, reference: bool = True) -> None:
    g = parser.add_argument_group("simulation")
    if reference:
        g.add_argument("--reference", default="fourier",
                       help="joint reference: fourier, sine or a CSV file (default fourier)")
    g.add_argument("--duration", type=positive_float, default=10.0,
                   help="simulated time of an episode, s (default 10)")
    g.add_argument("--dt", type=positive_float, default=0.002, help="control period, s (default 0.002)")
    g.add_argument("--substeps", type=positive_int, default=4,
                   help="RK4 steps of the plant per control period (default 4)")
    g.add_argument("--gait-period", type=positive_float, default=2.0,
                   help="duration of one gait cycle of the reference, s (default 2)")
    g.add_argument("--irc-method", choices=["zoh", "euler"], default="zoh",
                   help="discretisation of the IRC filter: zoh (exact) or euler (the paper's) (default zoh)")
    g.add_argument("--hf-cutoff", type=positive_float, default=25.0, metavar="HZ",
                   help="cut-off of the high-frequency torque share metric, Hz; below 1 / (2 dt) "
                        "(default 25)")


def sim_config_kwargs(args) -> dict:
    kw = dict(duration=args.duration, dt=args.dt, substeps=args.substeps,
              gait_period=args.gait_period, irc_method=args.irc_method, hf_cutoff_hz=args.hf_cutoff)
    if hasattr(args, "reference"):
        kw["reference"] = args.reference
    return kw


def add_out_option(parser: argparse.ArgumentParser, default: str | None, *, where: str | None = None) -> None:
    """``--out DIR`` and ``--overwrite`` (the policy of :func:`run_dir`).

    ``--out`` defaults to ``runs/<default>``; ``where`` describes another default instead, and
    ``default=None`` makes ``--out`` required."""
    if default is None and where is None:
        parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    else:
        parser.add_argument("--out", default=None, metavar="DIR",
                            help=f"output folder (default {where or 'runs/' + default})")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the results in an --out folder that already holds some "
                             "(default: refuse)")


def add_quiet_option(parser: argparse.ArgumentParser) -> None:
    """``--quiet`` (alias ``--no-progress``): no progress bar, no progress messages on stderr.
    The parsed value is ``args.quiet``."""
    parser.add_argument("--quiet", "--no-progress", dest="quiet", action="store_true",
                        help="no progress bar or progress messages on stderr (alias --no-progress)")


def ray_address(text: str) -> str:
    """A Ray ``--address`` as typed: ``host:port`` (port 1..65535) or ``auto``; nothing empty.
    Whether a cluster answers there is :func:`check_backend_args`'s question."""
    from exo_gym.sim.backend import parse_address

    try:
        parse_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--address ")) from None
    return text.strip()


def connect_timeout(text: str) -> float:
    """``--connect-timeout``: seconds in (0, MAX_CONNECT_TIMEOUT_S]."""
    from exo_gym.sim.backend import MAX_CONNECT_TIMEOUT_S

    v = positive_float(text)
    if v > MAX_CONNECT_TIMEOUT_S:
        raise argparse.ArgumentTypeError(f"must be at most {MAX_CONNECT_TIMEOUT_S:g} s, got {text}")
    return v


def add_address_options(g, default_help: str) -> None:
    """``--address`` and ``--connect-timeout`` (on a parser or an argument group): the Ray cluster
    to join, checked by :func:`check_backend_args` before a command makes any folder."""
    from exo_gym.sim.backend import CONNECT_TIMEOUT_S

    g.add_argument("--address", type=ray_address, default=None, metavar="ADDR",
                   help="join the running Ray cluster at ADDR (host:port from ray start --head); "
                        f"default: {default_help}")
    g.add_argument("--connect-timeout", type=connect_timeout, default=None, metavar="SECONDS",
                   help="seconds --address has to answer as a Ray cluster before the command is refused, "
                        f"checked before any work (default {CONNECT_TIMEOUT_S:g})")


def check_backend_args(args) -> None:
    """Refuse a bad ``--address`` before any work: run by ``exo-gym`` right after parsing, for
    every command that has ``--address`` (:func:`exo_gym.sim.backend.check_address`)."""
    from exo_gym.sim.backend import CONNECT_TIMEOUT_S, check_address

    address = getattr(args, "address", None)
    timeout = getattr(args, "connect_timeout", None)
    if address is None:
        if timeout is not None:
            raise ValueError("--connect-timeout needs --address (it bounds the wait for that cluster)")
        return
    if getattr(args, "backend", "ray") != "ray":
        raise ValueError("--address needs --backend ray")
    args.address = check_address(address, CONNECT_TIMEOUT_S if timeout is None else timeout)


def add_backend_options(parser: argparse.ArgumentParser) -> None:
    """``--backend``, ``--address``, ``--connect-timeout``, ``--workers``: where the episodes run
    (:mod:`exo_gym.sim.backend`)."""
    g = parser.add_argument_group("where the episodes run")
    g.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="local: this machine's cores; ray: a Ray cluster (the cluster extra). "
                        "Results are the same bytes on both (default local)")
    add_address_options(g, "start one on this machine (ray only)")
    g.add_argument("--workers", type=positive_int, default=None, metavar="N",
                   help="episodes at once: kernel threads on local, one-CPU Ray tasks on ray "
                        "(default: all cores of the machine or cluster)")


def backend_from_args(args):
    """The backend the options of :func:`add_backend_options` name (use it with
    :func:`exo_gym.sim.backend.use_backend`)."""
    from exo_gym.sim.backend import make_backend

    timeout = getattr(args, "connect_timeout", None)
    extra = {} if timeout is None else {"connect_timeout": timeout}
    return make_backend(args.backend, address=args.address, workers=args.workers, **extra)


def run_dir(out: str | None, default_name: str, overwrite: bool = False) -> Path:
    """The output folder: ``--out`` or ``runs/<default_name>``, created and checked writable
    before any work starts.

    Every command that writes a folder follows one policy: a folder that already holds files
    is refused unless ``overwrite`` (``--overwrite``), so no result is replaced without a word.
    """
    path = check_run_dir(out, default_name, overwrite)
    where = f"--out {path}" if out else f"output folder {path}"
    try:
        make_output_folder(path)      # removed again if the command stops and leaves it empty
        probe = tempfile.NamedTemporaryFile(dir=path, prefix=".write-test-", delete=True)
        probe.close()
    except OSError as exc:
        raise ValueError(f"{where} is not writable ({exc.strerror or type(exc).__name__})") from None
    return path


def check_run_dir(out: str | None, default_name: str, overwrite: bool = False) -> Path:
    """The folder :func:`run_dir` would make, checked without making it (for a command that has
    more to check, such as a cluster to join, before anything is written)."""
    if isinstance(out, str) and not out.strip():
        raise ValueError(f"--out must name a folder, got {out!r} (omit --out for runs/{default_name})")
    path = Path(out) if out is not None else Path("runs") / default_name
    where = f"--out {path}" if out else f"output folder {path}"
    if path.exists() and not path.is_dir():
        raise ValueError(f"{where} is a file, not a folder")
    for parent in path.parents:
        if parent.exists() and not parent.is_dir():
            raise ValueError(f"{where} lies under {parent}, which is a file")
    if path.is_dir() and any(path.iterdir()) and not overwrite:
        raise ValueError(f"{where} already holds results (pass --overwrite to replace them, "
                         "or choose another --out)")
    return path


def output_file(path: str, option: str) -> Path:
    """An output file named by ``option``, checked before the work that fills it: not a folder,
    in a folder that exists (created if its parent does) and is writable.  An existing ``path``
    must be a regular file: the atomic write would replace a device, FIFO or socket by a file."""
    p = Path(path)
    if p.is_symlink() and not p.exists():
        raise ValueError(f"{option} {p} is a symbolic link to {os.readlink(p)}, which does not exist; "
                         "name a file or a link to one")
    if p.is_dir():
        raise ValueError(f"{option} {p} is a folder, not a file")
    if p.exists() and not p.is_file():
        raise ValueError(f"{option} {p} is not a regular file (a device, FIFO or socket); "
                         "name a regular file or a new one")
    for parent in p.parents:
        if parent.exists() and not parent.is_dir():
            raise ValueError(f"{option} {p} lies under {parent}, which is a file")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        tempfile.NamedTemporaryFile(dir=p.parent, prefix=".write-test-", delete=True).close()
    except OSError as exc:
        raise ValueError(f"{option} {p}: its folder is not writable "
                         f"({exc.strerror or type(exc).__name__})") from None
    return p


def distinct_outputs(*outputs: tuple[str, Path]) -> None:
    """Refuse two outputs of one command that are the same file (``(what, path)`` pairs, e.g.
    ``("--trace", csv)``): the second write would replace the first."""
    seen: dict = {}
    folded: dict = {}
    for what, path in outputs:
        p = Path(path)
        key = os.path.realpath(p)
        if p.exists():
            st = p.stat()
            key = (st.st_dev, st.st_ino)        # hard links too
        if key in seen:
            raise ValueError(f"{what} {p} is the same file as {seen[key]}: one would overwrite the other")
        seen[key] = f"{what} {p}"
        # names that differ in letter case only: one file on a case-insensitive file system
        # (macOS, Windows by default), which a probe of the folder tells
        fold = os.path.realpath(p).casefold()
        if fold in folded and _case_insensitive(p.parent):
            raise ValueError(f"{what} {p} is the same file as {folded[fold]} on this case-insensitive "
                             "file system: one would overwrite the other")
        folded[fold] = f"{what} {p}"


def _case_insensitive(folder: Path) -> bool:
    """Whether ``folder``'s file system ignores letter case (a probe file, looked up in upper case)."""
    while not folder.is_dir() and folder != folder.parent:     # the nearest folder that exists
        folder = folder.parent
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".case-probe-") as probe:
            name = Path(probe.name)
            return (name.parent / name.name.upper()).exists()
    except OSError:
        return False


def timestamp() -> str:
    return time.strftime("%Y%m%d-%H%M%S")


def to_json(obj, indent: int | None = 2) -> str:
    """Strict JSON (non-finite numbers as ``null``; :func:`exo_gym.io.dumps_strict`)."""
    return dumps_strict(obj, indent)


def print_json(obj) -> None:
    sys.stdout.write(to_json(obj) + "\n")
    sys.stdout.flush()
