"""The field table: every slot of the flat vectors the compiled loop reads and writes.

The kernel works on flat float64 vectors so that one episode, a parallel
batch and a resumed decision interval share one loop:

* ``cfg``   - settings shared by a batch (Ts, substeps, scenario channels ...),
* ``state`` - everything that carries over between control steps, including the
  controller's own state and the metric accumulators; a segment reads and
  updates it in place.

Each field is declared once here (name, width, meaning, unit).  The index
constants (``C_TS``, ``S_X``, ``A_CI`` ...) are generated from the table, and so
are :data:`NCFG` and :data:`NSTATE`; :func:`describe` prints the table for the
docs.  Code outside the compiled loop reads fields by name through
:func:`cfg_get`, :func:`state_get` and their setters instead of slicing by hand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Field", "CFG_FIELDS", "STATE_FIELDS", "NCFG", "NSTATE", "NCTRL_STATE", "NPRE",
           "NGAIN", "REF_ROWS", "NREF", "R_THETA_M", "R_DTHETA_M", "R_KT", "R_BT", "R_JM",
           "FAIL_REASONS", "BLOWUP", "REC_FIELDS", "offset", "cfg_slice", "state_slice", "describe",
           "declared_metrics"]


@dataclass(frozen=True)
class Field:
    """One slot (width 1) or one block of slots of a flat vector."""

    name: str
    width: int
    meaning: str
    unit: str = ""
    #: accumulators only: the entry of :class:`exo_gym.sim.metrics.Metrics` read from this field
    #: (its value times ``metric_scale``), present when the cfg field ``switch`` is on (> 0)
    metric: str = ""
    metric_scale: float = 1.0
    switch: str = ""


#: Rows of the gain array (NGAIN, 3) a controller may use; each controller names its own rows.
NGAIN = 8
#: Width of the controller's own state carried in ``state`` (filter states, integrators, adaptive gains).
NCTRL_STATE = 12
#: Width of the per-segment precomputed controller data (discrete filter matrices, ...).
NPRE = 24

#: Rows of the ``ref`` array a control law reads (shape (NREF, 3), one column per joint).
#: Rows 0-2 are the reference; rows 3-7 describe the transmission for laws that close an
#: inner loop on it (``irc``): the motor-side angle and rate the motor encoder measures, and the
#: transmission's stiffness, damping and motor inertia.  With a rigid transmission rows 3-7 are 0.
REF_ROWS = (
    ("q_d", "reference angle", "rad"),
    ("dq_d", "reference rate", "rad/s"),
    ("ddq_d", "reference acceleration", "rad/s^2"),
    ("theta_m", "motor-side angle (flexible transmission; 0 if rigid)", "rad"),
    ("dtheta_m", "motor-side rate (flexible transmission; 0 if rigid)", "rad/s"),
    ("kt", "transmission stiffness (0: rigid transmission)", "Nm/rad"),
    ("bt", "transmission damping (0 if rigid)", "Nm s/rad"),
    ("jm", "motor-side inertia (0 if rigid)", "kg m^2"),
)
NREF = len(REF_ROWS)
R_THETA_M, R_DTHETA_M, R_KT, R_BT, R_JM = 3, 4, 5, 6, 7

CFG_FIELDS = (
    Field("method", 1, "controller option: filter discretisation (0 exact ZOH, 1 the paper's Euler)"),
    Field("ts", 1, "control period Ts", "s"),
    Field("substeps", 1, "RK4 steps of the plant per control period"),
    Field("delay", 1, "1: the command is applied one sample late"),
    Field("sensor", 1, "1: the controller sees noisy, quantised q and an estimated dq"),
    Field("vel_alpha", 1, "velocity filter coefficient exp(-wc Ts)"),
    Field("quant", 3, "encoder quantisation step, 0 = off", "rad"),
    Field("tau_max", 3, "actuator torque limit, inf = off", "Nm"),
    Field("act_bw", 3, "actuator bandwidth, 0 = ideal actuator", "rad/s"),
    Field("backlash", 3, "dead zone: of the deflection (flexible) or of the torque (rigid)", "rad or Nm"),
    Field("flex", 1, "1: spring-damper transmission between motor and link"),
    Field("kt", 3, "transmission stiffness", "Nm/rad"),
    Field("bt", 3, "transmission damping", "Nm s/rad"),
    Field("jm", 3, "motor-side inertia", "kg m^2"),
    Field("hri_k", 3, "wearer's passive joint stiffness", "Nm/rad"),
    Field("hri_b", 3, "wearer's passive joint damping", "Nm s/rad"),
    Field("hri_rest", 3, "rest angle of the passive joint torque", "rad"),
    Field("rom", 1, "1: end stops at the wearer's joint limits (Scenario.joint_limits)"),
    Field("rom_k", 3, "end-stop stiffness beyond a joint limit", "Nm/rad"),
    Field("rom_b", 3, "end-stop damping beyond a joint limit", "Nm s/rad"),
    Field("rom_margin", 1, "failure: a joint beyond its limit by more than this", "rad"),
    Field("err_bound", 1, "failure: true |e| above this", "rad"),
    Field("sat_steps", 1, "failure: command beyond the limit for more steps than this"),
    Field("hf_start", 1, "first step counted in the high-frequency share"),
    Field("last_start", 1, "first step of the last second (sliding peak-to-peak)"),
    Field("sos", 12, "two biquads (b0 b1 b2 a0 a1 a2) of the 4th-order Butterworth high-pass"),
)

STATE_FIELDS = (
    Field("x", 15, "plant ODE state: q, dq, tau_act, theta_m, dtheta_m", "rad, rad/s, Nm"),
    Field("ctrl", NCTRL_STATE, "the controller's own state (its module says which slot is what)"),
    Field("tau_prev", 3, "last commanded torque (chattering index)", "Nm"),
    Field("tau_hold", 3, "command waiting one sample (delay)", "Nm"),
    Field("qm_prev", 3, "last measured q", "rad"),
    Field("dq_est", 3, "velocity estimate", "rad/s"),
    Field("hp", 12, "high-pass filter state, 2 sections x 2 per joint", "Nm"),
    Field("satcnt", 3, "consecutive saturated steps per joint"),
    Field("k", 1, "next control step index"),
    Field("fail", 1, "0 ok, 1 non-finite, 2 tracking error, 3 saturation, 4 joint limit"),
    Field("fail_t", 1, "time of failure", "s"),
    Field("e", 3, "last error seen by the controller", "rad"),
    Field("de", 3, "last error rate seen by the controller", "rad/s"),
    Field("s", 3, "last sliding variable", "rad/s"),
    Field("dtau", 3, "last |tau[k] - tau[k-1]|", "Nm"),
    Field("rom_lo", 3, "the wearer's lower joint limits this episode", "rad"),
    Field("rom_hi", 3, "the wearer's upper joint limits this episode", "rad"),
    # accumulators (A_*): running sums the metrics are read from
    Field("e2", 3, "sum of the true e^2", "rad^2"),
    Field("ci", 3, "sum |dtau| (chattering index)", "Nm"),
    Field("en", 3, "sum |tau| Ts (control energy)", "Nm s"),
    # mean and sum of squared deviations by Welford's update: the naive sum of tau^2 minus
    # (sum tau)^2 / n cancels catastrophically for a large steady torque (a share of 4e11)
    Field("tmean", 3, "mean tau after the HF start", "Nm"),
    Field("tm2", 3, "sum (tau - mean)^2 after the HF start", "Nm^2"),
    Field("hp2", 3, "sum highpass(tau)^2 after the HF start", "Nm^2"),
    Field("nhf", 1, "samples after the HF start"),
    Field("smin", 3, "min s over the last second", "rad/s"),
    Field("smax", 3, "max s over the last second", "rad/s"),
    Field("n", 1, "steps accumulated"),
    Field("emax", 3, "max true |e|", "rad"),
    Field("tmax", 3, "max |tau|", "Nm"),
    Field("rom_time", 3, "time spent beyond a joint limit", "s", metric="rom_time_s", switch="rom"),
    Field("rom_peak", 3, "largest excursion beyond a joint limit", "rad", metric="rom_peak_deg",
          metric_scale=180.0 / math.pi, switch="rom"),
)

#: Fields of ``state`` from ``e2`` on are accumulators: their constants are named ``A_*``.
_FIRST_ACCUMULATOR = "e2"

#: Rows of the kernel's recording array ``rec`` (rows, N, 3); the last two are optional.
REC_FIELDS = ("q", "dq", "q_d", "tau", "s", "q_meas", "dq_meas")

FAIL_REASONS = {0: "", 1: "numerical blow-up (a non-finite or huge state or torque)",
                2: "tracking error bound exceeded", 3: "actuator torque limit exceeded too long",
                4: "joint limit exceeded by more than the margin"}

BLOWUP = 1e6
"""A state entry (rad, rad/s, Nm) or a commanded torque (Nm) above this in magnitude is a numerical
blow-up, not a motion of a leg: the episode fails (reason 1) instead of carrying 1e300 Nm through
the metrics as a success."""


def _offsets(table) -> dict[str, int]:
    out, at = {}, 0
    for f in table:
        if f.name in out:
            raise ValueError(f"field {f.name!r} declared twice")
        out[f.name] = at
        at += f.width
    out["__size__"] = at
    return out


_CFG = _offsets(CFG_FIELDS)
_STATE = _offsets(STATE_FIELDS)
NCFG = _CFG.pop("__size__")
NSTATE = _STATE.pop("__size__")
_WIDTH = {("cfg", f.name): f.width for f in CFG_FIELDS} | {("state", f.name): f.width for f in STATE_FIELDS}


def _constants() -> dict[str, int]:
    consts = {f"C_{name.upper()}": at for name, at in _CFG.items()}
    acc = False
    for f in STATE_FIELDS:
        acc = acc or f.name == _FIRST_ACCUMULATOR
        consts[f"{'A' if acc else 'S'}_{f.name.upper()}"] = _STATE[f.name]
    return consts


CONSTANTS = _constants()
# The index constants the compiled loop reads as globals (C_TS, S_X, A_CI, ...).
globals().update(CONSTANTS)
__all__ += sorted(CONSTANTS)


def offset(vector: str, name: str) -> int:
    """Index of field ``name`` in ``"cfg"`` or ``"state"``."""
    table = {"cfg": _CFG, "state": _STATE}[vector]
    if name not in table:
        raise KeyError(f"no field {name!r} in {vector}; fields: {', '.join(table)}")
    return table[name]


def cfg_slice(name: str) -> slice:
    at = offset("cfg", name)
    return slice(at, at + _WIDTH[("cfg", name)])


def state_slice(name: str) -> slice:
    at = offset("state", name)
    return slice(at, at + _WIDTH[("state", name)])


def state_get(states: np.ndarray, name: str) -> np.ndarray:
    """Field ``name`` of a state (NSTATE,) or a batch (B, NSTATE), as a view."""
    sl = state_slice(name)
    return states[..., sl] if _WIDTH[("state", name)] > 1 else states[..., sl.start]


def declared_metrics() -> tuple[Field, ...]:
    """The accumulators that declare a metric of their own (:attr:`Field.metric`)."""
    return tuple(f for f in STATE_FIELDS if f.metric)


def describe() -> str:
    """The table as Markdown (for the docs and for anyone reading a state vector)."""
    lines = ["| vector | index | field | width | meaning | unit |", "|---|---|---|---|---|---|"]
    for vec, table, offs in (("cfg", CFG_FIELDS, _CFG), ("state", STATE_FIELDS, _STATE)):
        for f in table:
            lines.append(f"| {vec} | {offs[f.name]} | {f.name} | {f.width} | {f.meaning} | {f.unit} |")
    return "\n".join(lines)
