"""Export a controller as dependency-free C99: ``exo_controller.h`` and ``exo_controller.c``.

The generated code does what the kernel's controller does in one control step
(:mod:`exo_gym.sim.kernel`): the reference at ``t``, the equivalent term with the
nominal model, the controller's switching law and its filter or integrator update.
Each controller's own C lives beside its numba law (``ControllerSpec.c_code``); the
shared parts live here once: the reference (Fourier/sine series or periodic cubic
spline, :func:`exo_gym.physics.reference.ref_eval`), the nominal model's M, C dq, G
and F (:func:`exo_gym.physics.model.dyn_terms`, :func:`~exo_gym.physics.model.friction_terms`)
and the SMC equivalent term (:func:`exo_gym.control.common.smc_equivalent`), written
with the same operations in the same order.  Where a sign or a switch depends on the last
bit (s = 0 exactly, on the reference at t = 0), the simulator computes without contraction
into fused multiply-adds (:data:`exo_gym._jit.NO_CONTRACT`), as the C is compiled.

Rules of the generated code: C99, no heap, nothing from the C library beyond
``<math.h>``, no mutable global state (the reference's coefficients are ``static const``
tables; everything that changes lives in one ``exo_ctrl_t``).  ``exo_ctrl_step`` returns
the law's command *before* any actuator limit (the simulator clips it to the scenario's
``torque_limit`` afterwards; the drive's own limit is the device's business).

``float32=True`` writes the same code in single precision (``float``, ``sinf``, literals
with an ``f`` suffix) for microcontrollers without a double-precision FPU.

:func:`build_library` and :class:`CController` compile an export with the system C
compiler and drive it through :mod:`ctypes` (the equality tests and the ``export`` section of
``exo-gym bench``).
"""

from __future__ import annotations

import ctypes
import math
import os
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from exo_gym.io import atomic_write_text
from exo_gym.physics import model as pm
from exo_gym.physics.reference import KIND_FOURIER

__all__ = ["CExport", "export_c", "find_compiler", "build_library", "CController", "STRICT_FLAGS",
           "FAST_FLAGS", "HEADER", "SOURCE"]

HEADER = "exo_controller.h"
SOURCE = "exo_controller.c"
#: The two builds the tests require to be warning-free.
STRICT_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")
FAST_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2", "-ffast-math")

_MATH = ("sin", "cos", "sqrt", "fabs", "floor", "tanh", "exp")

# --- shared C: the reference, the nominal model, the equivalent term ------------------

# The simulator computes the reference and s without fused multiply-adds (exo_gym._jit.NO_CONTRACT):
# the C must not fuse them either, or s = 0 exactly on the reference becomes +-1e-16 and sign(s) flips
_C_NO_CONTRACT = """\
/* No fused multiply-adds: the simulator rounds the reference and s = de + Lambda e unfused, and a
 * fused a * b + c would move s off an exact 0 and flip sign(s).  GCC fuses only where the target
 * has FMA and the mode allows it: build with -std=c99 (ISO C: no contraction) or -ffp-contract=off;
 * clang honours the C99 pragma. */
#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#endif
"""

_C_COMMON = """\
/* sat(x): x clipped to [-1, 1] */
static inline exo_real exo_sat(exo_real x)
{
    if (x > 1.0)
        return 1.0;
    if (x < -1.0)
        return -1.0;
    return x;
}

/* sign(x): -1, 0 or 1 */
static inline exo_real exo_sign(exo_real x)
{
    if (x > 0.0)
        return 1.0;
    if (x < 0.0)
        return -1.0;
    return 0.0;
}

/* Nominal model at (q, dq): the upper triangle m = (M00, M01, M02, M11, M12, M22) of M(q),
 * h = C(q, dq) dq and G(q), from six trigonometric calls (exo_gym.physics.model.dyn_terms).
 * Link i's absolute angle is theta_i = q_1 + ... + q_i + hip_offset. */
static inline void exo_dyn_terms(const exo_model_t *p, const exo_real q[3], const exo_real dq[3],
                                 exo_real m[6], exo_real h[3], exo_real g[3])
{
    const exo_real th1 = q[0] + p->hip_offset;
    const exo_real s1 = sin(th1), c1 = cos(th1);
    const exo_real s2 = sin(q[1]), c2 = cos(q[1]);
    const exo_real s3 = sin(q[2]), c3 = cos(q[2]);
    /* the other angles by angle addition */
    const exo_real c23 = c2 * c3 - s2 * s3;
    const exo_real s23 = s2 * c3 + c2 * s3;
    const exo_real c12 = c1 * c2 - s1 * s2;
    const exo_real s12 = s1 * c2 + c1 * s2;
    const exo_real c123 = c12 * c3 - s12 * s3;
    /* M = T^T M_abs T, M_abs[i][j] = a_ij cos(theta_i - theta_j), T lower triangular ones */
    const exo_real b12 = p->a12 * c2, b13 = p->a13 * c23, b23 = p->a23 * c3;
    m[5] = p->a33;
    m[4] = p->a33 + b23;
    m[3] = p->a22 + p->a33 + 2.0 * b23;
    m[2] = p->a33 + b23 + b13;
    m[1] = p->a22 + p->a33 + 2.0 * b23 + b12 + b13;
    m[0] = p->a11 + p->a22 + p->a33 + 2.0 * (b12 + b13 + b23);
    /* dM/dq2 (x..) and dM/dq3 (y..); dM/dq1 = 0 */
    const exo_real e12 = p->a12 * s2, e13 = p->a13 * s23, e23 = p->a23 * s3;
    const exo_real x00 = -2.0 * (e12 + e13), x01 = -(e12 + e13), x02 = -e13;
    const exo_real y00 = -2.0 * (e13 + e23), y01 = -e13 - 2.0 * e23, y02 = -e23 - e13;
    const exo_real y11 = -2.0 * e23, y12 = -e23;
    /* h_k = sum_ij (d_i M_kj - 1/2 d_k M_ij) dq_i dq_j (Christoffel symbols, first kind) */
    const exo_real n00 = x00 * dq[1] + y00 * dq[2];
    const exo_real n01 = x01 * dq[1] + y01 * dq[2];
    const exo_real n02 = x02 * dq[1] + y02 * dq[2];
    const exo_real n11 = y11 * dq[2];
    const exo_real n12 = y12 * dq[2];
    const exo_real mdq0 = n00 * dq[0] + n01 * dq[1] + n02 * dq[2];
    const exo_real mdq1 = n01 * dq[0] + n11 * dq[1] + n12 * dq[2];
    const exo_real mdq2 = n02 * dq[0] + n12 * dq[1];
    const exo_real qf2 = x00 * dq[0] * dq[0] + 2.0 * (x01 * dq[0] * dq[1] + x02 * dq[0] * dq[2]);
    const exo_real qf3 = (y00 * dq[0] * dq[0] + y11 * dq[1] * dq[1]
                          + 2.0 * (y01 * dq[0] * dq[1] + y02 * dq[0] * dq[2] + y12 * dq[1] * dq[2]));
    h[0] = mdq0;
    h[1] = mdq1 - 0.5 * qf2;
    h[2] = mdq2 - 0.5 * qf3;
    /* G = dV/dq from the cosines of the absolute link angles */
    g[2] = p->g3 * c123;
    g[1] = p->g2 * c12 + g[2];
    g[0] = p->g1 * c1 + g[1];
}

/* F(dq) = fv dq + fc tanh(dq / fc_eps): viscous plus smoothed Coulomb friction */
static inline void exo_friction(const exo_model_t *p, const exo_real dq[3], exo_real f[3])
{
    for (int j = 0; j < 3; ++j)
        f[j] = p->fv[j] * dq[j];
    if (p->fc[0] != 0.0 || p->fc[1] != 0.0 || p->fc[2] != 0.0)
        for (int j = 0; j < 3; ++j)
            f[j] += p->fc[j] * tanh(dq[j] / p->fc_eps);
}

/* The SMC equivalent term (exo_gym.control.common.smc_equivalent):
 *   e = q_d - q,  de = dq_d - dq,  s = de + Lambda e,
 *   tau_eq = M^(q) (ddq_d + Lambda de) + C^(q, dq) dq + G^(q) + F^(dq)  (nominal model ^) */
static inline void exo_smc_equivalent(const exo_model_t *p, const exo_real lam[3], const exo_real q[3],
                                      const exo_real dq[3], exo_real rd[3][3], exo_real tau[3],
                                      exo_real s[3])
{
    exo_real e[3], de[3], a[3], m[6], h[3], g[3], f[3];
    for (int j = 0; j < 3; ++j) {
        e[j] = rd[0][j] - q[j];
        de[j] = rd[1][j] - dq[j];
        a[j] = rd[2][j] + lam[j] * de[j];
    }
    exo_dyn_terms(p, q, dq, m, h, g);
    exo_friction(p, dq, f);
    tau[0] = m[0] * a[0] + m[1] * a[1] + m[2] * a[2] + h[0] + g[0] + f[0];
    tau[1] = m[1] * a[0] + m[3] * a[1] + m[4] * a[2] + h[1] + g[1] + f[1];
    tau[2] = m[2] * a[0] + m[4] * a[1] + m[5] * a[2] + h[2] + g[2] + f[2];
    for (int j = 0; j < 3; ++j)
        s[j] = de[j] + lam[j] * e[j];
}
"""

_C_FOURIER = """\
/* q_d, dq_d, ddq_d at t (s): per joint q_d = c0 + sum_h a_h sin((h+1) w t) + b_h cos((h+1) w t)
 * with exact derivatives; harmonics by angle addition (exo_gym.physics.reference.ref_eval) */
static void exo_reference(exo_real t, exo_real rd[3][3])
{
    exo_real w1 = -1.0, s1 = 0.0, c1 = 1.0;
    for (int j = 0; j < 3; ++j) {
        if (EXO_REF_FW[j] != w1) {   /* joints usually share the base frequency */
            w1 = EXO_REF_FW[j];
            s1 = sin(w1 * t);
            c1 = cos(w1 * t);
        }
        exo_real q = EXO_REF_C0[j], dq = 0.0, ddq = 0.0, sn = s1, cs = c1;
        for (int h = 0; h < EXO_REF_H; ++h) {
            const exo_real w = w1 * (h + 1);
            const exo_real a = EXO_REF_FA[j][h], b = EXO_REF_FB[j][h];
            q += a * sn + b * cs;
            dq += w * (a * cs - b * sn);
            ddq -= w * w * (a * sn + b * cs);
            /* harmonic h + 2 by angle addition */
            const exo_real sn_next = sn * c1 + cs * s1;
            cs = cs * c1 - sn * s1;
            sn = sn_next;
        }
        rd[0][j] = q;
        rd[1][j] = dq;
        rd[2][j] = ddq;
    }
}
"""

_C_SPLINE = """\
/* q_d, dq_d, ddq_d at t (s) from the periodic cubic spline through the tabulated angles:
 * on segment i, q_d = ((c3 x + c2) x + c1) x + c0 with x = (t mod period) - px[i]
 * (exo_gym.physics.reference.ref_eval) */
static void exo_reference(exo_real t, exo_real rd[3][3])
{
    const exo_real tt = t - EXO_REF_PERIOD * floor(t / EXO_REF_PERIOD);
    /* the first knot above tt, as numpy's searchsorted(side="right") finds it */
    int lo = 0, hi = EXO_REF_NKNOT;
    while (lo < hi) {
        const int mid = (lo + hi) / 2;
        if (EXO_REF_PX[mid] <= tt)
            lo = mid + 1;
        else
            hi = mid;
    }
    int i = lo - 1;
    if (i < 0)
        i = 0;
    if (i > EXO_REF_NKNOT - 2)
        i = EXO_REF_NKNOT - 2;
    const exo_real x = tt - EXO_REF_PX[i];
    for (int j = 0; j < 3; ++j) {
        const exo_real c3 = EXO_REF_PC[0][i][j], c2 = EXO_REF_PC[1][i][j];
        const exo_real c1 = EXO_REF_PC[2][i][j], c0 = EXO_REF_PC[3][i][j];
        rd[0][j] = ((c3 * x + c2) * x + c1) * x + c0;
        rd[1][j] = (3.0 * c3 * x + 2.0 * c2) * x + c1;
        rd[2][j] = 6.0 * c3 * x + 2.0 * c2;
    }
}
"""

_C_MODEL_STRUCT = """\
/* The controller's nominal model: the coefficients of M, C, G and F that
 * exo_gym.physics.model.pack derives from the physical parameters (listed in exo_ctrl_init). */
typedef struct {
    exo_real a11, a22, a33, a12, a13, a23;   /* inertia: M_abs[i][j] = a_ij cos(theta_i - theta_j) */
    exo_real g1, g2, g3;                     /* gravity: g times the first moments of mass */
    exo_real hip_offset;                     /* theta_1 = q_1 + hip_offset (rad) */
    exo_real fv[3];                          /* viscous friction (Nm s/rad) */
    exo_real fc[3];                          /* Coulomb friction (Nm) */
    exo_real fc_eps;                         /* velocity scale of tanh(dq / fc_eps) (rad/s) */
} exo_model_t;
"""

_MODEL_FIELDS = (("a11", pm.P_A11), ("a22", pm.P_A22), ("a33", pm.P_A33), ("a12", pm.P_A12),
                 ("a13", pm.P_A13), ("a23", pm.P_A23), ("g1", pm.P_G1), ("g2", pm.P_G2), ("g3", pm.P_G3),
                 ("hip_offset", pm.P_HIP_OFFSET), ("fv[0]", pm.P_FV), ("fv[1]", pm.P_FV + 1),
                 ("fv[2]", pm.P_FV + 2), ("fc[0]", pm.P_FC), ("fc[1]", pm.P_FC + 1), ("fc[2]", pm.P_FC + 2),
                 ("fc_eps", pm.P_FC_EPS))


# --- generation ------------------------------------------------------------------------

@dataclass(frozen=True)
class CExport:
    """The two generated files (text) and what they were generated from."""

    header: str
    source: str
    controller: str
    float32: bool

    def write(self, out) -> list[Path]:
        """Write ``exo_controller.h`` and ``exo_controller.c`` into folder ``out`` (atomically)."""
        out = Path(out)
        return [atomic_write_text(out / HEADER, self.header), atomic_write_text(out / SOURCE, self.source)]


_F32_MAX, _F32_TINY = float(np.finfo(np.float32).max), float(np.finfo(np.float32).tiny)


def _lit(x: float, float32: bool, what: str = "a value") -> str:
    """A C literal that parses to ``x`` exactly (double) or to float32(x).

    A number the precision cannot hold is a ``ValueError`` naming ``what``: non-finite ones,
    and in float32 finite ones above its maximum (they would be ``inf``) and nonzero ones
    below its smallest normal number (they would be 0 or subnormal)."""
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"cannot export the non-finite value {x!r} of {what} to C")
    if float32 and (abs(x) > _F32_MAX or 0 < abs(x) < _F32_TINY):
        raise ValueError(f"--float32: {what} = {x!r} cannot be represented in float32 (allowed: 0 or "
                         f"{_F32_TINY:.7g} <= |value| <= {_F32_MAX:.7g}); use the float64 export")
    s = str(np.float32(x)) if float32 else repr(x)
    if not any(ch in s for ch in ".en"):
        s += ".0"
    return s


def _to_float32(code: str) -> str:
    """Single precision: ``f`` on decimal literals and on the math functions, outside comments."""
    parts = re.split(r"(/\*.*?\*/)", code, flags=re.S)
    num = re.compile(r"(?<![\w.])(\d+\.\d*(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)(?![\w.])")
    fun = re.compile(r"\b(" + "|".join(_MATH) + r")\(")
    for i in range(0, len(parts), 2):
        parts[i] = fun.sub(r"\1f(", num.sub(r"\1f", parts[i]))
    return "".join(parts).replace("typedef double exo_real;", "typedef float exo_real; ")


def _table(name: str, arr: np.ndarray, float32: bool, per_line: int = 4) -> str:
    """``static const exo_real NAME[..] = {...};`` for a 1-3 dimensional array."""
    arr = np.asarray(arr, dtype=float)

    def body(a, indent):
        if a.ndim == 1:
            items = [_lit(v, float32, f"reference table {name}") for v in a]
            lines = [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)]
            return "{" + (",\n" + " " * (indent + 1)).join(lines) + "}"
        inner = [body(sub, indent + 1) for sub in a]
        return "{" + (",\n" + " " * (indent + 1)).join(inner) + "}"

    dims = "".join(f"[{n}]" for n in arr.shape)
    return f"static const exo_real {name}{dims} =\n    " + body(arr, 4) + ";\n"


def _reference_code(ref, float32: bool) -> tuple[str, str]:
    """(tables, evaluation function) of the reference, for its kind only."""
    a = ref.arrays
    if a.kind == KIND_FOURIER:
        h = a.fa.shape[1]
        tables = (f"#define EXO_REF_H {h}   /* harmonics per joint */\n"
                  "/* constant term c0 (rad), sine and cosine amplitudes a_h, b_h (rad), base frequency w\n"
                  f" * (rad/s) per joint: {ref.describe()} */\n"
                  + _table("EXO_REF_C0", a.c0, float32) + _table("EXO_REF_FA", a.fa, float32)
                  + _table("EXO_REF_FB", a.fb, float32) + _table("EXO_REF_FW", a.fw, float32))
        return tables, _C_FOURIER
    tables = (f"#define EXO_REF_NKNOT {a.px.size}   /* spline breakpoints */\n"
              f"/* period (s), breakpoints px (s) and coefficients pc[power 3..0][segment][joint] (rad):\n"
              f" * {ref.describe()} */\n"
              f"static const exo_real EXO_REF_PERIOD = {_lit(a.period, float32)};\n"
              + _table("EXO_REF_PX", a.px, float32) + _table("EXO_REF_PC", a.pc, float32, per_line=3))
    return tables, _C_SPLINE


def _pieces(spec, method: str) -> dict:
    if spec.c_code is None:
        raise ValueError(f"controller {spec.name} has no C code (ControllerSpec.c_code), so it cannot "
                         f"be exported to C")
    p = dict(spec.c_code(method))
    for key in ("law",):
        if not p.get(key):
            raise ValueError(f"controller {spec.name}: c_code() returned no {key!r}")
    return p


def _header(spec, pieces: dict, title: list[str]) -> str:
    gains = pieces.get("gains", {})
    width = max(len(n) for n in spec.gain_names)
    glines = [f"    exo_real {(n + '[3];').ljust(width + 4)}   /* {gains.get(n, n)} */"
              for n in spec.gain_names]
    structs = ["typedef struct {", *glines, "} exo_gains_t;", ""]
    members = ["    exo_real ts;           /* control period Ts (s) */",
               "    exo_gains_t gains;     /* per joint: hip, knee, ankle */",
               "    exo_model_t model;     /* nominal model of the equivalent term */"]
    if pieces.get("derived"):
        structs += ["/* Data exo_ctrl_update() derives from the gains and Ts. */",
                    "typedef struct {", "    " + pieces["derived"], "} exo_derived_t;", ""]
        members.append("    exo_derived_t derived; /* from the gains: exo_ctrl_update() */")
    if pieces.get("state"):
        structs += ["/* The controller's own state, carried from step to step. */",
                    "typedef struct {", "    " + pieces["state"], "} exo_state_t;", ""]
        members.append("    exo_state_t state;     /* zeroed by exo_ctrl_reset() */")
    if pieces.get("inputs"):
        structs += ["/* What the device writes besides q and dq (zero after exo_ctrl_init()). */",
                    "#define EXO_CTRL_HAS_INPUTS 1",
                    "typedef struct {", *["    " + line for line in pieces["inputs"]], "} exo_inputs_t;", ""]
        members.append("    exo_inputs_t in;       /* written by the caller: see exo_inputs_t */")
    rows = ", ".join(spec.gain_names)
    return "\n".join([
        "/*", *[f" * {t}" for t in title], " */", "#ifndef EXO_CONTROLLER_H", "#define EXO_CONTROLLER_H", "",
        "typedef double exo_real;   /* the precision of every number of the controller */", "",
        _C_MODEL_STRUCT, "/* Gains, one value per joint (hip, knee, ankle). */", *structs,
        "/* Everything the controller holds: no global state, so several can run side by side. */",
        "typedef struct {", *members, "} exo_ctrl_t;", "",
        "/* Gains, model and Ts of the export; then exo_ctrl_update() and exo_ctrl_reset(). */",
        "void exo_ctrl_init(exo_ctrl_t *c);",
        "/* Recompute what depends on the gains (call after changing c->gains or c->ts). */",
        "void exo_ctrl_update(exo_ctrl_t *c);",
        f"/* Set every gain from g[3 * row + joint], rows {rows} (the ONNX policy's gains */",
        "/* output, first rows), then exo_ctrl_update(). */",
        "void exo_ctrl_set_gains(exo_ctrl_t *c, const exo_real *g);",
        "/* Zero the controller's state (filter, integrator): the start of an episode. */",
        "void exo_ctrl_reset(exo_ctrl_t *c);",
        "/* One control step at t = k Ts: measured q (rad) and dq (rad/s) in, the command tau (Nm)",
        " * out, before any actuator limit. */",
        "void exo_ctrl_step(exo_ctrl_t *c, exo_real t, const exo_real q[3], const exo_real dq[3],"
        " exo_real tau[3]);", "", "#endif /* EXO_CONTROLLER_H */", ""])


_JOINTS = ("hip", "knee", "ankle")


def _init_body(cfg, gains, float32: bool) -> list[str]:
    ts = _lit(cfg.dt, float32, "the control period Ts (--dt)")
    lines = [f"    c->ts = {ts};   /* control period Ts (s) */", f"    /* gains: {gains.to_dict()} */"]
    for n in gains.names():
        vals = [_lit(v, float32, f"gain {n} ({_JOINTS[j]})") for j, v in enumerate(gains.per_joint(n))]
        lines.append("    " + " ".join(f"c->gains.{n}[{j}] = {vals[j]};" for j in range(3)))
    nom = cfg.nominal_params.to_dict()
    lines.append(f"    /* nominal model ({cfg.convention} convention): {nom} */")
    for name, idx in _MODEL_FIELDS:
        v = _lit(cfg.nom_vec[idx], float32, f"nominal model field {name}")
        lines.append(f"    c->model.{name} = {v};")
    return lines


def _source(spec, pieces: dict, cfg, gains, float32: bool, title: list[str]) -> str:
    tables, ref_fn = _reference_code(cfg.ref, float32)
    doc = pieces.get("doc", [])
    law_doc = "\n".join(f" * {d}" for d in doc)
    set_gains = [f"    for (int j = 0; j < 3; ++j)\n        c->gains.{n}[j] = g[3 * {r} + j];"
                 for r, n in enumerate(spec.gain_names)]
    return "\n".join([
        "/*", *[f" * {t}" for t in title], " */", "#include <math.h>", "", f'#include "{HEADER}"', "",
        _C_NO_CONTRACT,
        "/* --- the reference the export was made with (read-only tables) --- */", tables,
        "/* --- shared pieces of the sliding-mode laws --- */", "", _C_COMMON, ref_fn,
        *(["/* --- the controller's own helpers --- */", "", pieces["helpers"]] if pieces.get("helpers")
          else []),
        "/* --- API --- */", "",
        "void exo_ctrl_update(exo_ctrl_t *c)", "{", (pieces.get("prepare") or "    (void)c;   "
                                                      "/* nothing derives from the gains */\n").rstrip(),
        "}", "",
        "void exo_ctrl_set_gains(exo_ctrl_t *c, const exo_real *g)", "{", *set_gains,
        "    exo_ctrl_update(c);", "}", "",
        "void exo_ctrl_reset(exo_ctrl_t *c)", "{", (pieces.get("reset") or "    (void)c;   "
                                                     "/* the law has no state */\n").rstrip(), "}", "",
        "void exo_ctrl_init(exo_ctrl_t *c)", "{", *_init_body(cfg, gains, float32),
        *([pieces["init"].rstrip()] if pieces.get("init") else []),
        "    exo_ctrl_update(c);", "    exo_ctrl_reset(c);", "}", "",
        f"/* {spec.label}:", law_doc, " */",
        "void exo_ctrl_step(exo_ctrl_t *c, exo_real t, const exo_real q[3], const exo_real dq[3],"
        " exo_real tau[3])", "{",
        "    exo_real rd[3][3];   /* rows q_d, dq_d, ddq_d at t */", "    exo_reference(t, rd);",
        pieces["law"].rstrip(), "}", ""])


def export_c(cfg, gains=None, float32: bool = False, command: str | None = None) -> CExport:
    """C99 source of ``cfg``'s controller with ``gains``, its nominal model, reference and Ts.

    Parameters
    ----------
    cfg : SimConfig
        Controller, reference, control period, IRC discretisation, nominal model and
        convention of the export (the scenario is not part of it).
    gains : gains object, dict, result file or None
        Validated as the simulator validates them (Table 3 by default).
    float32 : bool
        Single precision throughout.
    command : str, optional
        The command line, quoted in the files' head comment.

    Raises
    ------
    ValueError
        A controller without ``c_code`` (one line naming it), or invalid gains.
    """
    from exo_gym import __version__

    spec = cfg.spec
    pieces = _pieces(spec, cfg.irc_method)
    g, _ = cfg.gains_array(gains)
    title = [f"exo_controller.h, exo_controller.c: the {spec.name} controller ({spec.label}), "
             f"exported by exo-gym {__version__}"]
    if command:
        title.append(f"  {command}")
    title += [f"{spec.description}; {spec.reference}." if spec.description else spec.reference,
              *pieces.get("doc", []),
              f"Reference {cfg.ref.name}, Ts = {cfg.dt:g} s, filter discretisation {cfg.irc_method}, "
              f"precision {'float' if float32 else 'double'}.",
              "Equal to the simulator's controller to 1e-9 relative in float64 (tests/export/test_c.py).",
              "Use: exo_ctrl_t c; exo_ctrl_init(&c); then every Ts: exo_ctrl_step(&c, k * Ts, q, dq, tau);",
              "C99, no heap, nothing beyond <math.h>, no global state.  Generated: do not edit."]
    header = _header(spec, pieces, title)
    source = _source(spec, pieces, cfg, g, float32, title)
    if float32:
        header, source = _to_float32(header), _to_float32(source)
    return CExport(header, source, spec.name, float32)


# --- compiling and calling an export (tests, bench) --------------------------------------

_SHIM = """\
/* Harness for tests and benchmarks (not part of the export). */
#include "exo_controller.h"

unsigned long exo_ctrl_size(void)
{
    return (unsigned long)sizeof(exo_ctrl_t);
}

/* the caller-written inputs c->in (a motor encoder, say) of a law that has them */
#ifdef EXO_CTRL_HAS_INPUTS
unsigned long exo_ctrl_inputs_size(void)
{
    return (unsigned long)sizeof(exo_inputs_t);
}

exo_real *exo_ctrl_inputs(exo_ctrl_t *c)
{
    return (exo_real *)&c->in;
}
#endif

/* n steps at t = k ts from measurements q, dq (n x 3, row-major) into tau (n x 3) */
void exo_ctrl_replay(exo_ctrl_t *c, long n, exo_real ts, const exo_real *q, const exo_real *dq, exo_real *tau)
{
    for (long k = 0; k < n; ++k)
        exo_ctrl_step(c, (exo_real)k * ts, q + 3 * k, dq + 3 * k, tau + 3 * k);
}
"""


def find_compiler() -> str | None:
    """``$CC``, else ``cc``, ``gcc`` or ``clang`` on the PATH; None if there is none."""
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def build_library(folder, flags=("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2"),
                  compiler: str | None = None, name: str = "libexo_controller.so") -> Path:
    """Compile ``folder``'s export plus a small harness into a shared library.

    Raises ``RuntimeError`` with the compiler's output if it fails (warnings are
    errors with ``-Werror``), or if no compiler exists.
    """
    folder = Path(folder).resolve()     # the compiler runs in it: relative paths would double
    cc = compiler or find_compiler()
    if cc is None:
        raise RuntimeError("no C compiler found (set CC or install gcc)")
    (folder / "exo_shim.c").write_text(_SHIM)
    lib = folder / name
    cmd = [cc, *flags, "-fPIC", "-shared", "-o", str(lib), str(folder / SOURCE), str(folder / "exo_shim.c"),
           "-lm"]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=folder)
    if done.returncode != 0 or done.stderr.strip():
        raise RuntimeError(f"{' '.join(cmd)}\n{done.stderr}")
    return lib


class CController:
    """A compiled export driven through :mod:`ctypes` (one ``exo_ctrl_t`` of its own).

    Parameters
    ----------
    library : path
        A library from :func:`build_library`.
    float32 : bool
        Whether the export was generated with ``float32=True``.

    Attributes
    ----------
    inputs : numpy array or None
        The export's ``c->in`` (a law with caller-written inputs, ``irc``'s transmission and
        motor encoder), its members flattened in the header's order; None for the others.
    """

    def __init__(self, library, float32: bool = False) -> None:
        self.lib = ctypes.CDLL(str(library))
        self.dtype = np.float32 if float32 else np.float64
        real = ctypes.c_float if float32 else ctypes.c_double
        ptr = ctypes.POINTER(real)
        lib = self.lib
        lib.exo_ctrl_size.restype = ctypes.c_ulong
        for fn in ("exo_ctrl_init", "exo_ctrl_update", "exo_ctrl_reset"):
            getattr(lib, fn).argtypes = [ctypes.c_void_p]
        lib.exo_ctrl_set_gains.argtypes = [ctypes.c_void_p, ptr]
        lib.exo_ctrl_step.argtypes = [ctypes.c_void_p, real, ptr, ptr, ptr]
        lib.exo_ctrl_replay.argtypes = [ctypes.c_void_p, ctypes.c_long, real, ptr, ptr, ptr]
        self._ptr = ptr
        # 8-byte aligned storage for the struct
        self._mem = (ctypes.c_double * (lib.exo_ctrl_size() // 8 + 1))()
        self.handle = ctypes.cast(self._mem, ctypes.c_void_p)
        self._q = np.zeros(3, self.dtype)
        self._dq = np.zeros(3, self.dtype)
        self._tau = np.zeros(3, self.dtype)
        self._bufs = [a.ctypes.data_as(ptr) for a in (self._q, self._dq, self._tau)]
        self.inputs = None
        if hasattr(lib, "exo_ctrl_inputs"):
            lib.exo_ctrl_inputs_size.restype = ctypes.c_ulong
            lib.exo_ctrl_inputs.restype = ptr
            lib.exo_ctrl_inputs.argtypes = [ctypes.c_void_p]
            n = lib.exo_ctrl_inputs_size() // ctypes.sizeof(real)
            #: ``c->in`` as a writable array, members in the header's order (None if the law has none)
            self.inputs = np.ctypeslib.as_array(lib.exo_ctrl_inputs(self.handle), (n,))
        self.init()

    def init(self) -> None:
        self.lib.exo_ctrl_init(self.handle)

    def reset(self) -> None:
        self.lib.exo_ctrl_reset(self.handle)

    def set_gains(self, gain_array) -> None:
        """Gains from a (rows, 3) array in the controller's row order (``Gains.to_array``)."""
        g = np.ascontiguousarray(gain_array, dtype=self.dtype)
        self.lib.exo_ctrl_set_gains(self.handle, g.ctypes.data_as(self._ptr))

    def step(self, t: float, q, dq) -> np.ndarray:
        """One control step; returns tau (3,) (a copy)."""
        self._q[:] = q
        self._dq[:] = dq
        self.lib.exo_ctrl_step(self.handle, t, *self._bufs)
        return self._tau.copy()

    def replay(self, q, dq, ts: float) -> np.ndarray:
        """Steps k = 0 .. n-1 at t = k ts on measurements q, dq (n, 3); returns tau (n, 3)."""
        q = np.ascontiguousarray(q, dtype=self.dtype)
        dq = np.ascontiguousarray(dq, dtype=self.dtype)
        tau = np.zeros_like(q)
        self.lib.exo_ctrl_replay(self.handle, q.shape[0], ts, q.ctypes.data_as(self._ptr),
                                 dq.ctypes.data_as(self._ptr), tau.ctypes.data_as(self._ptr))
        return tau
