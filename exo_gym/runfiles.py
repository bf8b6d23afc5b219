"""The files of a training run that exo-gym itself reads: ``config.json`` and the VecNormalize
statistics ``vecnormalize.json``, read without pickle and validated.

This is the one definition of the statistics format, shared by :mod:`agents` (which writes it
from SB3's ``VecNormalize``) and by :mod:`exo_gym.export.onnx_policy` (which folds it into an ONNX
graph), so it lives here, below both.  Runs of earlier versions wrote SB3's pickle
``vecnormalize.pkl``; it is read only on request (``trust_pickle``, the ``--trust-pickle``
option), and then with :func:`exo_gym.io.load_arrays_pickle`, which builds numpy arrays and
nothing else.

It also holds the one guard of every command's output folder: :func:`make_output_folder`
creates a folder (``exo_gym.cli.options.run_dir`` calls it) and :func:`output_folders`, around
each command, removes the folders the command created if it stops with an exception (Ctrl-C
included) and left them empty, and leaves an ``INTERRUPTED.txt`` note in one it did write to
when interrupted, so a stopped command never leaves a folder that looks like a result.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from exo_gym.io import atomic_write_text, first_line, read_json

__all__ = ["STATS_FILE", "LEGACY_STATS_FILE", "MODEL_INFO", "STATS_FORMAT", "STATS_VERSION",
           "read_run_config", "FrozenObsNorm", "read_stats", "stats_path", "INTERRUPTED_NOTE",
           "make_output_folder", "output_folders"]

STATS_FILE = "vecnormalize.json"
LEGACY_STATS_FILE = "vecnormalize.pkl"
MODEL_INFO = "model.json"
STATS_FORMAT = "exo-gym VecNormalize statistics"
STATS_VERSION = 1
#: the note an interrupted command leaves in an output folder it had written to
INTERRUPTED_NOTE = "INTERRUPTED.txt"

_first_line = first_line    # the name agents.files imports


# --- run configuration --------------------------------------------------------------

def read_run_config(path) -> dict:
    """A run's ``config.json`` as a dict, or a one-line ``ValueError`` naming the file."""
    path = Path(path)
    conf = read_json(path, "run config")
    if not isinstance(conf, dict):
        raise ValueError(f"run config {path} must hold a JSON object, got {type(conf).__name__}")
    kw = conf.get("env_kwargs")
    if not isinstance(kw, dict) or not kw:
        raise ValueError(f"run config {path}: env_kwargs must be a non-empty JSON object")
    for key in ("hyperparams", "exo_gym"):
        if not isinstance(conf.get(key, {}), dict):
            raise ValueError(f"run config {path}: {key} must be a JSON object")
    return conf


# --- VecNormalize statistics ------------------------------------------------------------

class FrozenObsNorm:
    """The observation normalisation of saved statistics, frozen: ``normalize_obs`` as SB3's."""

    def __init__(self, mean, var, epsilon: float, clip_obs: float, norm_obs: bool) -> None:
        self.mean, self.var = np.asarray(mean, np.float64), np.asarray(var, np.float64)
        self.epsilon, self.clip_obs, self.norm_obs = float(epsilon), float(clip_obs), bool(norm_obs)
        self.training = False

    def normalize_obs(self, obs: np.ndarray) -> np.ndarray:
        z = (obs - self.mean) / np.sqrt(self.var + self.epsilon)
        return np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)


def _check_stats(d, path) -> dict:
    """Validate a statistics dict (from JSON or a legacy pickle); one-line errors naming the file."""
    def bad(msg):
        return ValueError(f"VecNormalize statistics {path}: {msg}")

    if not isinstance(d, dict):
        raise bad(f"expected a JSON object, got {type(d).__name__}")
    out = {}
    for k in ("norm_obs", "norm_reward", "training"):
        v = d.get(k, k != "training")
        if not isinstance(v, (bool, np.bool_)):
            raise bad(f"{k} must be true or false, got {v!r}")
        out[k] = bool(v)
    for k, low_ok in (("clip_obs", False), ("clip_reward", False), ("epsilon", False), ("gamma", True)):
        v = d.get(k)
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.floating, np.integer)) \
                or not math.isfinite(float(v)) or float(v) < 0 or (float(v) == 0 and not low_ok):
            raise bad(f"{k} must be a finite number > 0, got {v!r}")
        out[k] = float(v)
    for k in ("obs_rms", "ret_rms"):
        r = d.get(k)
        if r is None and k == "obs_rms" and not out["norm_obs"]:
            out[k] = None
            continue
        if not isinstance(r, dict):
            raise bad(f"{k} must be an object with mean, var and count")
        try:
            mean = np.asarray(r.get("mean"), dtype=np.float64)
            var = np.asarray(r.get("var"), dtype=np.float64)
            count = float(r.get("count"))
        except (TypeError, ValueError):
            raise bad(f"{k}: mean, var and count must be numbers") from None
        if mean.shape != var.shape or mean.ndim > 1 or (k == "ret_rms" and mean.ndim != 0):
            raise bad(f"{k}: mean {mean.shape} and var {var.shape} must be equal-length vectors "
                      "(a number for ret_rms)")
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(var)) and np.all(var >= 0)
                and math.isfinite(count) and count >= 0):
            raise bad(f"{k}: mean and var must be finite, var and count >= 0")
        out[k] = {"mean": mean, "var": var, "count": count}
    return out


def _stats_from_pickle(path) -> dict:
    """A legacy ``vecnormalize.pkl`` through the arrays-only unpickler, as a plain dict."""
    from exo_gym.io import load_arrays_pickle

    try:
        obj = load_arrays_pickle(path)
    except Exception as exc:     # a truncated or foreign file: whatever pickle raises, one line
        raise ValueError(f"VecNormalize statistics {path}: not a readable pickle ({_first_line(exc)})") \
            from None
    d = dict(getattr(obj, "__dict__", {}))
    rms = {k: getattr(d.get(k), "__dict__", None) for k in ("obs_rms", "ret_rms")}
    obs = rms["obs_rms"]
    if d.get("norm_obs") is False and obs is None:
        pass                      # rewards only: SB3 keeps no observation statistics
    elif not isinstance(obs, dict) or "mean" not in obs or "var" not in obs:
        raise ValueError(f"{path} does not hold VecNormalize observation statistics")
    if d.get("norm_obs_keys"):
        raise ValueError(f"{path}: dict observations are not supported")
    d.update(rms)
    if not isinstance(d.get("ret_rms"), dict):
        d["ret_rms"] = {"mean": 0.0, "var": 1.0, "count": 1e-4}
    return d


def read_stats(path, trust_pickle: bool = False) -> dict:
    """Validated statistics of ``vecnormalize.json`` (or, with ``trust_pickle``, a legacy
    ``vecnormalize.pkl``, read by the arrays-only unpickler)."""
    path = Path(path)
    if path.suffix == ".pkl":
        if not trust_pickle:
            raise ValueError(f"{path} is a pickle (the statistics format of older runs); pass "
                             "--trust-pickle to read it (arrays only, no code is run)")
        stats = _check_stats(_stats_from_pickle(path), path)
        print(f"warning: read pickled VecNormalize statistics {path} (--trust-pickle, arrays only); "
              "the run's next save writes them as vecnormalize.json", file=sys.stderr)
        return stats
    d = read_json(path, "VecNormalize statistics")
    if not isinstance(d, dict) or d.get("format") != STATS_FORMAT:
        raise ValueError(f"VecNormalize statistics {path}: not an {STATS_FORMAT!r} file")
    if d.get("version") != STATS_VERSION:
        raise ValueError(f"VecNormalize statistics {path}: unknown version {d.get('version')!r}")
    return _check_stats(d, path)


def stats_path(folder, trust_pickle: bool = False) -> Path | None:
    """The statistics file beside a model in ``folder``: ``vecnormalize.json``, else (only with
    ``trust_pickle``) a legacy ``vecnormalize.pkl``, else None."""
    folder = Path(folder)
    if (folder / STATS_FILE).is_file():
        return folder / STATS_FILE
    legacy = folder / LEGACY_STATS_FILE
    if legacy.is_file():
        if not trust_pickle:
            raise ValueError(f"{legacy} is a pickle (the statistics format of older runs); pass "
                             "--trust-pickle to read it (arrays only, no code is run)")
        return legacy
    return None


# --- output folders of an interrupted command ---------------------------------------------

#: the folders of the commands running in this process, innermost last: (folder, made) pairs,
#: ``made`` the folders ``mkdir`` created for it (itself and new parents), deepest first
_WATCHED: list[list[tuple[Path, list[Path]]]] = []


def make_output_folder(path) -> Path:
    """Create ``path`` (and its parents) and tell the running :func:`output_folders` guard which
    of them did not exist before, so that a stopped command can remove them again."""
    path = Path(path)
    made = [p for p in (path, *path.parents) if not p.exists()]
    path.mkdir(parents=True, exist_ok=True)
    if _WATCHED:
        _WATCHED[-1].append((path, made))
    return path


def _is_empty(folder: Path) -> bool:
    try:
        return not any(folder.iterdir())
    except OSError:
        return False


def _tidy(folders: list[tuple[Path, list[Path]]], exc: BaseException) -> None:
    """After ``exc``: remove each created folder left empty (and parents created with it that are
    empty now); on an interrupt, leave a note in a folder that holds something."""
    for folder, made in folders:
        if folder in made and _is_empty(folder):
            for p in made:             # deepest first; stop at the first that is not empty
                if not _is_empty(p):
                    break
                try:
                    p.rmdir()
                except OSError:
                    break
        elif isinstance(exc, KeyboardInterrupt) and folder.is_dir():
            try:
                atomic_write_text(folder / INTERRUPTED_NOTE,
                                  f"This folder's command was interrupted at "
                                  f"{time.strftime('%Y-%m-%d %H:%M:%S')}: its results are incomplete.\n")
            except OSError:
                pass               # a folder that cannot take the note keeps what it has


@contextmanager
def output_folders() -> Iterator[None]:
    """Watch the output folders :func:`make_output_folder` creates inside the block.

    If the block raises (``KeyboardInterrupt`` included), a folder it created and left empty is
    removed with the parents created for it; a folder it wrote to gets ``INTERRUPTED.txt`` if it
    was interrupted.  When the block ends normally, a note an earlier interrupted run left in
    one of its folders (say before ``--resume``) is removed.  The exception is re-raised.
    """
    folders: list[tuple[Path, list[Path]]] = []
    _WATCHED.append(folders)
    try:
        yield
    except BaseException as exc:
        _tidy(folders, exc)
        raise
    else:
        for folder, _ in folders:
            (folder / INTERRUPTED_NOTE).unlink(missing_ok=True)
    finally:
        _WATCHED.remove(folders)
