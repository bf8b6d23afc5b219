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
