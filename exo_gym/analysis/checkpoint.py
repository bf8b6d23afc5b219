"""The checkpoint of a long study in its output folder, and Ctrl-C held back while it is written.

A study (``exo-gym robustness``) saves its partial summaries as ``checkpoint.npz`` (arrays, read
with ``allow_pickle=False``: no code runs from the file) and ``checkpoint.json`` (the options
that change the results, the progress, the summaries' scalars and the sha256 of the ``.npz``),
both written atomically, the ``.npz`` first.  ``--resume`` reads them back and refuses a
checkpoint made with other options, naming the first that differs.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import signal
import threading
from pathlib import Path

import numpy as np

from exo_gym.io import atomic_write_bytes, atomic_write_json, dumps_strict, read_json
from exo_gym.sim.stats import RunningSummary

__all__ = ["Checkpoint", "interrupt_deferred", "canonical", "CHECKPOINT_JSON", "CHECKPOINT_NPZ"]

CHECKPOINT_JSON = "checkpoint.json"
CHECKPOINT_NPZ = "checkpoint.npz"


def canonical(obj):
    """``obj`` as it reads back from strict JSON (what a checkpoint compares)."""
    return json.loads(dumps_strict(obj, indent=None))


def _first_change(old, new, path: str = "") -> str:
    if isinstance(old, dict) and isinstance(new, dict):
        for k in [*old, *(k for k in new if k not in old)]:
            if old.get(k) != new.get(k):
                return _first_change(old.get(k), new.get(k), f"{path}.{k}" if path else k)
    text_old, text_new = json.dumps(old), json.dumps(new)
    if len(text_old) + len(text_new) > 120:
        return f"{path} differs"
    return f"{path}: {text_old} then, {text_new} now"


class Checkpoint:
    """The partial state of a study in its output folder: ``checkpoint.npz`` (arrays, read with
    ``allow_pickle=False``) and ``checkpoint.json`` (the options, the progress, the summaries'
    scalars and the sha256 of the ``.npz``).  Both are written atomically, the ``.npz`` first.

    Parameters
    ----------
    folder : path
    options : dict
        The options that change the study's results (:func:`exo_gym.analysis.robustness.study_options`).
    """

    def __init__(self, folder, options: dict):
        self.folder = Path(folder)
        self.options = canonical(options)
        self.json_path = self.folder / CHECKPOINT_JSON
        self.npz_path = self.folder / CHECKPOINT_NPZ

    def exists(self) -> bool:
        return self.json_path.is_file()

    def read(self) -> dict:
        """The checkpoint's JSON, refused (one line naming ``--resume``) if it is missing or was
        made with other options."""
        if not self.exists():
            raise ValueError(f"--resume: no checkpoint in {self.folder} ({CHECKPOINT_JSON}); "
                             "run without --resume to start the study")
        meta = read_json(self.json_path, "--resume: checkpoint")
        if not isinstance(meta, dict) or "options" not in meta or "summaries" not in meta:
            raise ValueError(f"--resume: {self.json_path} is not a robustness checkpoint")
        if meta["options"] != self.options:
            raise ValueError(f"--resume: the checkpoint in {self.folder} was made with other options "
                             f"({_first_change(meta['options'], self.options)}); resume with the options "
                             "it was made with, or start again with --overwrite")
        return meta

    def load(self) -> tuple[dict, dict]:
        """``(meta, arrays)`` of a checkpoint :meth:`read` accepts."""
        meta = self.read()
        try:
            data = self.npz_path.read_bytes()
        except OSError as exc:
            raise ValueError(f"--resume: {self.npz_path} cannot be read "
                             f"({exc.strerror or type(exc).__name__})") from None
        if hashlib.sha256(data).hexdigest() != meta.get("npz_sha256"):
            raise ValueError(f"--resume: {self.npz_path} does not match {CHECKPOINT_JSON} (the run was "
                             "stopped while saving it); start again with --overwrite")
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        return meta, arrays

    def save(self, summaries: dict[str, RunningSummary], episodes_csv_bytes: int | None) -> None:
        """Write the summaries of the controllers started so far."""
        arrays, metas = {}, {}
        for i, (name, s) in enumerate(summaries.items()):
            a, metas[name] = s.state()
            arrays.update({f"c{i}.{k}": v for k, v in a.items()})
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        data = buf.getvalue()
        atomic_write_bytes(self.npz_path, data)
        atomic_write_json(self.json_path, {
            "command": "robustness", "options": self.options,
            "done": {n: s.count for n, s in summaries.items()}, "summaries": metas,
            "episodes_csv_bytes": episodes_csv_bytes, "npz_sha256": hashlib.sha256(data).hexdigest()})

    def progress(self) -> tuple[int, int]:
        """(episodes done, episodes in all) as the checkpoint on disk records them."""
        meta = read_json(self.json_path, "checkpoint")
        return sum(meta["done"].values()), meta["options"]["episodes"] * len(meta["options"]["controllers"])

    def remove(self) -> None:
        """Delete the checkpoint (the JSON first: an ``.npz`` alone is never read)."""
        self.json_path.unlink(missing_ok=True)
        self.npz_path.unlink(missing_ok=True)


@contextlib.contextmanager
def interrupt_deferred():
    """Hold Ctrl-C back while a block is merged (or a checkpoint written): a summary half
    updated is never saved.  The interrupt is raised when the block ends."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if caught:
            if callable(previous):
                previous(signal.SIGINT, None)
            elif previous != signal.SIG_IGN:
                raise KeyboardInterrupt
