"""The SIMD batch kernel: an experiment the ``simd`` section of ``exo-gym bench`` times, not part of
the package.

:mod:`benchmarks.simd.kernel_lanes` is the closed loop of :mod:`exo_gym.sim.kernel` for many
episodes at once, laid out episode-innermost, with the control laws of
:mod:`benchmarks.simd.laws`.  It is a second copy of the loop rather than one generated from the
per-episode kernel's source, so it lives here, beside the benchmark, and ``SimConfig.run_batch``
always runs the per-episode kernel.  Like the per-episode kernel it is a template:
:func:`lanes_kernel_for` writes one copy per controller through
:func:`exo_gym.sim.compiled.load_kernel` (same folder, same cache keys).

* :func:`lanes_kernel_for` - the compiled module (``run_lanes``, ``LANES``) of a controller, or None;
* :func:`lanes_kernel` - the same for a :class:`~exo_gym.sim.config.SimConfig`, None where the
  kernel does not apply (a flexible transmission);
* :func:`lanes_inputs` / :func:`lanes_states` - the kernel's layout from the per-episode batch
  arguments, and back;
* :func:`run_batch` - what ``SimConfig.run_batch`` does, on the SIMD kernel where it applies.

Results agree with the per-episode kernel to the bound stated and tested in
``tests/benchmarks/test_simd_kernel.py``, not to the bit (another rounding of sin/cos and other
fused multiply-adds).
"""

from __future__ import annotations

import threading
from pathlib import Path
from types import ModuleType

import numpy as np

from exo_gym import fields as fl
from exo_gym.control.registry import ControllerSpec, get_controller
from exo_gym.sim.compiled import load_kernel

from .laws import LAWS

__all__ = ["lanes_kernel_for", "lanes_kernel", "lanes_inputs", "lanes_states", "run_batch",
           "vectoriser_options", "TEMPLATE"]

#: The template :func:`lanes_kernel_for` copies per controller.
TEMPLATE = Path(__file__).with_name("kernel_lanes.py")
_ENTRIES = ("run_lanes",)
_LOCK = threading.Lock()
_LANES: dict[tuple, ModuleType] = {}


def lanes_kernel_for(controller: str | ControllerSpec) -> ModuleType | None:
    """The SIMD batch kernel module (``run_lanes``) of a controller, or None if it has no lane law
    in :data:`benchmarks.simd.laws.LAWS`."""
    spec = controller if isinstance(controller, ControllerSpec) else get_controller(controller)
    law = LAWS.get(spec.name)
    if law is None:
        return None
    key = (spec.name, id(spec))
    with _LOCK:
        if key not in _LANES:
            vectoriser_options()
            _LANES[key] = load_kernel(spec, TEMPLATE, law, law_alias="control_lanes", kind="lanes",
                                      entries=_ENTRIES, what=" (SIMD batch kernel)")
        return _LANES[key]


def lanes_kernel(sim) -> ModuleType | None:
    """The SIMD batch kernel of ``sim``'s controller where it applies (a rigid transmission and a
    controller with a lane law), else None: such a batch runs on the per-episode kernel."""
    if sim.scenario.flexible:
        return None
    return lanes_kernel_for(sim.spec)


def lanes_inputs(lanes, states, garr, plant, nom, exo, noise) -> tuple:
    """The SIMD kernel's arguments from the per-episode ones (``SimConfig.batch_inputs``):
    tasks of ``lanes.LANES`` episodes, episode innermost, padded with copies of episode 0 (their
    results are dropped); a channel that is off gets one row of zeros.

    Returns ``(ST, G, PL, NOM, EXO, NOISE, has_exo, has_noise)``."""
    b = states.shape[0]
    width = lanes.LANES
    ntask = -(-b // width)
    pad = np.r_[np.arange(b), np.zeros(ntask * width - b, dtype=int)]
    has_exo, has_noise = exo.shape[1] > 0, noise.shape[1] > 0
    if not has_exo:
        exo = np.zeros((b, 1, 3))
    if not has_noise:
        noise = np.zeros((b, 1, 3))

    def soa(a):     # (B, ...) -> (tasks, ..., lanes)
        a = a[pad].reshape(ntask, width, *a.shape[1:])
        return np.ascontiguousarray(np.moveaxis(a, 1, -1))

    return (*(soa(a) for a in (states, garr, plant, nom, exo, noise)), has_exo, has_noise)


def lanes_states(ST: np.ndarray, b: int) -> np.ndarray:
    """The first ``b`` episodes' states (B, NSTATE) back from the SIMD kernel's layout."""
    return np.ascontiguousarray(np.moveaxis(ST, -1, 1).reshape(-1, ST.shape[1])[:b])


def run_batch(sim, gains_arrays: np.ndarray, seeds, record: bool = False):
    """``sim.run_batch(gains_arrays, seeds, record)`` with the batch on the SIMD kernel where it
    applies (:func:`lanes_kernel`, unrecorded); everything else goes to ``sim.run_batch``."""
    from exo_gym.sim.config import BatchResult
    from exo_gym.sim.metrics import from_states

    lanes = None if record else lanes_kernel(sim)
    if lanes is None:
        return sim.run_batch(gains_arrays, seeds, record=record)
    garr, seeds = sim.batch_arguments(gains_arrays, seeds)
    b = garr.shape[0]
    sim.check_size(b, record=False, rows=5)
    states, plant, nom, exo, noise, draws = sim.batch_inputs(seeds)
    args = lanes_inputs(lanes, states, garr, plant, nom, exo, noise)
    ST = args[0]
    for k_stop in sim.chunk_stops(b):
        lanes.run_lanes(ST, k_stop, sim.cfg, *args[1:], sim.ref_args())
        if np.all(ST[:, fl.S_FAIL] != 0.0):
            break
    states = lanes_states(ST, b)
    return BatchResult(metrics=from_states(states, sim.dt), seeds=seeds, gains=garr, draws=draws)


_OPTIONS_SET = False


def vectoriser_options() -> None:
    """Let LLVM's loop vectoriser take the batch kernel's loop over episodes.

    The loop reads and writes many rows of a few arrays that LLVM cannot prove apart, so it
    needs more runtime alias checks than the default limit of 8 (with it the loop stays
    scalar).  The options are process-wide LLVM settings; they change which loops vectorise,
    never what a loop computes (no floating-point reassociation is allowed).  The vector width
    is numba's CPU features' business (:mod:`exo_gym._jit`).
    """
    global _OPTIONS_SET
    if _OPTIONS_SET:
        return
    import llvmlite.binding as llvm

    llvm.set_option("", "-runtime-memory-check-threshold=1000")
    llvm.set_option("", "-vectorize-memory-check-threshold=1000")
    _OPTIONS_SET = True
