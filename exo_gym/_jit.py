"""Compilation settings shared by every numba function of the closed loop.

The kernel inlines the reference, the control law and the model; anything
evaluated outside the kernel that must agree with it bit for bit (q_d(0) for
the initial state, say) must be compiled with the same floating-point flags.
No "nnan"/"ninf": the failure checks rely on isfinite.
"""

FASTMATH = {"contract", "nsz", "arcp"}
