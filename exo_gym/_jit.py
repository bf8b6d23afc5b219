"""Compilation settings shared by every numba function of the closed loop.

Floating-point flags.  Every function the kernel reaches declares its flags (``FASTMATH``, or
``fastmath=False`` for code that must round as written): numba gives a function that declares
none the flags of whichever caller compiles it first (numba#7168), and its bits would then depend
on the order of compilation.  No "nnan"/"ninf": the failure checks rely on isfinite.  They declare
``error_model="numpy"`` too (inherited the same way otherwise): a division by zero gives inf or
NaN, which the kernel's checks turn into a failed episode, instead of an exception raised from
compiled code; and with no raise paths the SIMD batch kernel's loop vectorises.

Inlining.  The kernel's callees are ``forceinline=True``: each is typed once by numba and inlined
by LLVM (numba's own ``inline="always"`` re-types a callee at every call site, and the four
right-hand-side calls per RK4 step made a first compile take minutes).  Those that allocate no
array also declare ``_nrt=False``: numba's reference counting of their array arguments survives
LLVM's inlining as atomic increments and decrements inside the loop (measured with perf: over a
quarter of a nominal episode's time), and code that allocates nothing needs none of it.

Instruction set.  LLVM picks instructions, and with ``contract`` the fused multiply-adds, from
the CPU it compiles for, so code built for the host gives last bits that depend on the host
(goldens made on an Intel with AVX-512 failed on an AMD Zen 3).  So the kernels are built for
one fixed x86-64 level, :data:`PORTABLE_CPU` (x86-64-v3: AVX2 and FMA, which every x86-64 machine
this project runs on has), and the same inputs give the same bytes on every such machine.
``EXO_GYM_CPU=host`` opts into code built for the machine it runs on (AVX-512 where the CPU has
it: the SIMD batch kernel of ``benchmarks/simd/`` then runs up to twice as fast), whose bits
then depend on the CPU.  A machine that lacks x86-64-v3, or is not x86-64, compiles for its host
(:func:`cpu_target` says so).  Users who set ``NUMBA_CPU_NAME`` keep theirs.
"""

import os
import platform
import warnings

import numba

FASTMATH = {"contract", "nsz", "arcp"}
#: ``FASTMATH`` without ``contract``: for the arithmetic that feeds a sign or a switch (the reference
#: and the sliding variable s).  The C export is compiled without contraction (``-std=c99`` turns it
#: off in GCC; the file's pragma in clang), and a fused multiply-add rounds once where the C rounds
#: twice: started exactly on the reference, the kernel's s(0) was 0.0 and the C's 1e-16, so ST-SMC's
#: sign(s(0)) differed and its integrator kept the offset (issue 25).  Unfused on both sides, both
#: round alike and s(0) is 0.0 in both.
NO_CONTRACT = {"nsz", "arcp"}

#: The instruction set of the portable build (see the module docstring).
PORTABLE_CPU = "x86-64-v3"
#: The features x86-64-v3 requires of the host.
_V3_FEATURES = ("avx", "avx2", "bmi", "bmi2", "f16c", "fma", "lzcnt", "movbe", "xsave", "sse4.2", "popcnt")
CPU_ENV = "EXO_GYM_CPU"

# The batch kernel's tasks are short (a vector env step is 10 control steps), and OpenMP's
# spin-waiting threads then compete with everything else on a small machine: measured here,
# a 64-env vector step ran 4x slower on "omp" than on "workqueue" under load. Users who want
# another layer set NUMBA_THREADING_LAYER themselves.
if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "workqueue"


def _host_features() -> set[str]:
    import llvmlite.binding as llvm

    return {f[1:] for f in llvm.get_host_cpu_features().flatten().split(",") if f.startswith("+")}


def _wide_vectors() -> None:
    """Let LLVM use 512-bit vectors where the CPU has them (AVX-512), for ``EXO_GYM_CPU=host``.

    LLVM's tuning for many AVX-512 CPUs prefers 256-bit vectors (``prefer-256-bit``), which
    halves the SIMD batch kernel's episodes per instruction (measured: 3.2x the scalar kernel
    with 256-bit vectors, 6x with 512-bit ones, in a prototype of the loop).
    """
    try:
        import llvmlite.binding as llvm

        features = llvm.get_host_cpu_features().flatten()
    except Exception:       # no feature query on this platform: keep numba's choice
        return
    if "+avx512f" in features.split(","):
        numba.config.CPU_FEATURES = features + ",-prefer-256-bit"


def _already_compiling() -> bool:
    """numba's CPU target exists already (something compiled before exo_gym was imported): its
    instruction set is fixed for this process."""
    from numba.core.registry import cpu_target

    return "_toplevel_target_context" in vars(cpu_target)


def _choose_target() -> None:
    """Set numba's CPU name and features once, before the first compilation (see the docstring)."""
    if "NUMBA_CPU_NAME" in os.environ or "NUMBA_CPU_FEATURES" in os.environ:
        return
    choice = os.environ.get(CPU_ENV, "portable").strip().lower()
    if choice not in ("portable", "host"):
        raise ValueError(f"{CPU_ENV} must be 'portable' or 'host', got {choice!r}")
    if _already_compiling():
        warnings.warn("numba compiled code before exo_gym was imported: exo-gym's kernels are built "
                      "for this host's CPU, and their last bits may differ from other machines' "
                      f"(import exo_gym first, or set {CPU_ENV}=host to say so)", stacklevel=3)
        return
    if choice == "host":
        _wide_vectors()
        return
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return
    try:
        have = _host_features()
    except Exception:       # no feature query: keep the host build
        return
    if all(f in have for f in _V3_FEATURES):
        numba.config.CPU_NAME = PORTABLE_CPU
        numba.config.CPU_FEATURES = ""       # the level's own features, none of the host's


def cpu_target() -> str:
    """The instruction set numba compiles for in this process: ``"x86-64-v3"`` (portable: the
    same bytes on every x86-64-v3 machine) or ``"host:<cpu name>"`` (bits may depend on the CPU)."""
    import llvmlite.binding as llvm

    name = numba.config.CPU_NAME
    if name is None:
        return f"host:{llvm.get_host_cpu_name()}"
    if name == PORTABLE_CPU and numba.config.CPU_FEATURES == "":
        return PORTABLE_CPU
    return f"{name}:{numba.config.CPU_FEATURES or ''}"


_choose_target()
