"""Compilation settings shared by every numba function of the closed loop.

The kernel inlines the reference, the control law and the model; anything
evaluated outside the kernel that must agree with it bit for bit (q_d(0) for
the initial state, say) must be compiled with the same floating-point flags.
No "nnan"/"ninf": the failure checks rely on isfinite.
"""

import os

import numba

FASTMATH = {"contract", "nsz", "arcp"}

# The batch kernel's tasks are short (a vector env step is 10 control steps), and OpenMP's
# spin-waiting threads then compete with everything else on a small machine: measured here,
# a 64-env vector step ran 4x slower on "omp" than on "workqueue" under load. Users who want
# another layer set NUMBA_THREADING_LAYER themselves.
if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "workqueue"


def _wide_vectors() -> None:
    """Let LLVM use 512-bit vectors where the CPU has them (AVX-512).

    LLVM's tuning for many AVX-512 CPUs prefers 256-bit vectors (``prefer-256-bit``), which
    halves the SIMD batch kernel's episodes per instruction (measured here: 3.2x the scalar
    kernel with 256-bit vectors, 6x with 512-bit ones, in a prototype of the loop).  numba reads
    its CPU features once, at its first compilation, so this runs before any.  Users who set
    ``NUMBA_CPU_FEATURES`` keep theirs.
    """
    if "NUMBA_CPU_FEATURES" in os.environ or numba.config.CPU_FEATURES is not None:
        return
    try:
        import llvmlite.binding as llvm

        features = llvm.get_host_cpu_features().flatten()
    except Exception:       # no feature query on this platform: keep numba's choice
        return
    if "+avx512f" in features.split(","):
        numba.config.CPU_FEATURES = features + ",-prefer-256-bit"


_wide_vectors()
