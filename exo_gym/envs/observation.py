"""The observation layout of ``ExoLeg-v0``, declared once.

:data:`OBSERVATION_FIELDS` lists each mode's entry groups in order.  The Box bounds
(:func:`observation_bounds`), the offsets the compiled step writes at
(:func:`observation_slices`) and the tables of the env's docstring
(:func:`observation_table`, checked by the tests) all come from it.

The episodic observation is the task context: the reference (kind, period) and what the
scenario shows of its draw.  The draw's groups are the scenario's own
(:meth:`Scenario.observed_draws <exo_gym.sim.scenario.Scenario.observed_draws>`, in the order of
``EpisodeDraw.observation``): :func:`observation_fields` takes them from the scenario in use, so
a scenario channel that declares a new group there adds it to the env's observation with no
edit here.  :data:`OBSERVATION_FIELDS` holds the default scenario's groups (marked ``draw``),
which fixes where they go; a group it does not list goes at the end.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from exo_gym.envs._compiled import OBS_OFFSETS
from exo_gym.physics.reference import KIND_FOURIER
from exo_gym.sim.config import SimConfig
from exo_gym.sim.scenario import Scenario

__all__ = ["ObsField", "OBSERVATION_FIELDS", "OBS_CLIP", "REFERENCE_KINDS", "observation_fields",
           "observation_slices", "observation_bounds", "observation_table", "observation_scales",
           "reference_period", "ContextObservation"]

REFERENCE_KINDS = ("fourier", "sine", "tabulated")
#: Observations (other than angles and gain coordinates) are clipped to +-OBS_CLIP.
OBS_CLIP = 10.0


@dataclasses.dataclass(frozen=True)
class ObsField:
    """One entry group of an observation.

    Parameters
    ----------
    name : str
    width : int or None
        Number of entries; None for one entry per action coordinate (``dim``).
    low, high : float
        Bounds of every entry (the observation is clipped to them).
    meaning : str
        What the entries hold (the docstring table's text).
    divided_by : str
        The scale the entries are divided by (schedule table only).
    draw : bool
        A group of the scenario draw's observation (episodic context; declared by
        :meth:`Scenario.observed_draws <exo_gym.sim.scenario.Scenario.observed_draws>`).
    """

    name: str
    width: int | None
    low: float
    high: float
    meaning: str
    divided_by: str = "-"
    draw: bool = False


def _draw_fields(scenario: Scenario) -> tuple[ObsField, ...]:
    return tuple(ObsField(g.name, g.width, g.low, g.high, g.meaning, draw=True)
                 for g in scenario.observed_draws())


#: The observation of each mode, in order.  The episodic entries marked ``draw`` are the
#: default scenario's :meth:`~exo_gym.sim.scenario.Scenario.observed_draws` (see the module).
OBSERVATION_FIELDS: dict[str, tuple[ObsField, ...]] = {
    "episodic": (
        ObsField("reference_kind", 3, 0.0, 1.0, "reference kind, one-hot (fourier, sine, tabulated)"),
        ObsField("reference_period", 1, 0.0, OBS_CLIP, "reference period / 2 s (clipped)"),
        *_draw_fields(Scenario()),
    ),
    "schedule": (
        ObsField("e", 3, -OBS_CLIP, OBS_CLIP,
                 "tracking error e = q_d - q seen by the controller, per joint (rad)", "RMS of e"),
        ObsField("de", 3, -OBS_CLIP, OBS_CLIP, "error rate de (rad/s)", "RMS of de"),
        ObsField("s", 3, -OBS_CLIP, OBS_CLIP, "sliding variable s = de + lam e (rad/s)", "RMS of s"),
        ObsField("phase_sin", 1, -1.0, 1.0, "sin of the reference phase w1 t"),
        ObsField("phase_cos", 1, -1.0, 1.0, "cos of the reference phase w1 t"),
        ObsField("gains", None, -1.0, 1.0, "gains in force, as action coordinates"),
        ObsField("dtau", 3, 0.0, OBS_CLIP,
                 r"mean \|tau[k] - tau[k-1]\| per step in the last interval (Nm)", "CI0 / N"),
    ),
}
if {f.name for f in OBSERVATION_FIELDS["schedule"]} != set(OBS_OFFSETS):
    raise ImportError("exo_gym.envs: the schedule observation's fields are not the compiled step's")


def observation_fields(mode: str, scenario: Scenario | None = None) -> tuple[ObsField, ...]:
    """``mode``'s observation groups, in order, for ``scenario`` (default: ``Scenario()``).

    The schedule mode's are :data:`OBSERVATION_FIELDS`'s.  The episodic mode's are its
    entries that are not ``draw`` groups, and each group of ``scenario.observed_draws()``:
    where :data:`OBSERVATION_FIELDS` places a group of that name, else at the end (in the
    scenario's order), always with the scenario's width, bounds and meaning.
    """
    fields = OBSERVATION_FIELDS[mode]
    if mode != "episodic":
        return fields
    groups = {f.name: f for f in _draw_fields(Scenario() if scenario is None else scenario)}
    out = [groups.pop(f.name) if f.draw else f for f in fields if not f.draw or f.name in groups]
    return (*out, *groups.values())


def observation_slices(mode: str, dim: int, scenario: Scenario | None = None) -> dict[str, slice]:
    """Where each field of ``mode``'s observation lies, for ``dim`` action coordinates.

    Parameters
    ----------
    mode : {"episodic", "schedule"}
    dim : int
        Number of action coordinates.
    scenario : Scenario, optional
        Whose draw the episodic observation shows (default ``Scenario()``).

    Returns
    -------
    dict of str to slice
        In the order of :func:`observation_fields`; the last slice ends at the observation's size.
    """
    out, at = {}, 0
    for f in observation_fields(mode, scenario):
        width = dim if f.width is None else f.width
        out[f.name] = slice(at, at + width)
        at += width
    return out


def observation_bounds(mode: str, dim: int,
                       scenario: Scenario | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of ``mode``'s observation, float32 arrays of its size."""
    fields = observation_fields(mode, scenario)
    sl = observation_slices(mode, dim, scenario)
    low = np.concatenate([np.full(sl[f.name].stop - sl[f.name].start, f.low) for f in fields])
    high = np.concatenate([np.full(sl[f.name].stop - sl[f.name].start, f.high) for f in fields])
    return low.astype(np.float32), high.astype(np.float32)


def _position(const: int, dims: int) -> str:
    return str(const) if dims == 0 else f"{const}+d" if const else "d"


def observation_table(mode: str, scenario: Scenario | None = None) -> str:
    """The markdown table of ``mode``'s observation (as in the env's docstring), ``d`` = dim."""
    schedule = mode == "schedule"
    head = "| Num | Observation | Divided by | Min | Max |" if schedule else \
        "| Num | Observation | Min | Max |"
    lines = [head, "|" + "|".join("-" * len(c) for c in head.strip("|").split("|")) + "|"]
    const, dims = 0, 0
    for f in observation_fields(mode, scenario):
        end = (const + f.width - 1, dims) if f.width is not None else (const - 1, dims + 1)
        a, b = _position(const, dims), _position(*end)
        num = a if (const, dims) == end else (f"{a}-{b}" if dims == end[1] == 0 else f"{a} .. {b}")
        cells = [num, f.meaning, *([f.divided_by] if schedule else []), f"{f.low:g}", f"{f.high:g}"]
        lines.append("| " + " | ".join(cells) + " |")
        const, dims = end[0] + 1, end[1]
    return "\n".join(lines)


_SIGNAL_SCALES: dict = {}


def observation_scales(sim: SimConfig) -> np.ndarray:
    """Scales of the schedule observation (12,): RMS of e, de, s (rad, rad/s, rad/s) per
    joint and mean |dtau| per control step (Nm), all on the controller's Table 3 episode
    on the nominal scenario with ``sim``'s reference, duration and step (cached).

    de is the kernel's ``S_DE``: ``s - lam e`` for a controller with a ``lam`` gain (the
    sliding-mode laws), else ``dq_d - dq`` of the recorded episode (e.g. ``ctc``).
    """
    ref = sim.reference if isinstance(sim.reference, str) else sim.ref
    key = (sim.controller, ref, sim.duration, sim.dt, sim.substeps, sim.gait_period, sim.irc_method,
           sim.convention)
    if key not in _SIGNAL_SCALES:
        nominal = dataclasses.replace(sim, scenario="nominal", plant=None, nominal=None,
                                      initial_offset_deg=0.0)
        r = nominal.run(None, record=True)
        e = r.q_d - r.q
        gains = nominal.spec.gains
        if "lam" in nominal.spec.gain_names:
            de = r.s - nominal.gains_array(None)[1][gains.row("lam")] * e    # as the kernel's S_DE
        else:
            de = nominal.ref.evaluate(np.arange(e.shape[0]) * nominal.dt)[1] - r.dq
        rms = [np.sqrt(np.mean(x * x, axis=0)) for x in (e, de, r.s)]
        out = np.concatenate([*rms, r.metrics.chattering_index / r.metrics.steps])
        _SIGNAL_SCALES[key] = np.where(out > 0, out, 1.0)
    return _SIGNAL_SCALES[key].copy()


def reference_period(sim: SimConfig) -> float:
    """The reference's period (s): of its slowest component for the Fourier gait."""
    arrays = sim.ref.arrays
    return 2 * math.pi / float(np.min(arrays.fw)) if arrays.kind == KIND_FOURIER else arrays.period


class ContextObservation:
    """The episodic observation of a draw: the reference's one-hot kind and period, then the
    draw's groups (``draw.observation / scenario.observation_scale()``, when
    ``scenario.observable``) at their slices, clipped to the bounds, float32.

    Parameters
    ----------
    sim : SimConfig
    slices : dict of str to slice
        :func:`observation_slices` of the episodic mode for ``sim.scenario``.
    low, high : numpy.ndarray
        The observation's bounds.
    """

    def __init__(self, sim: SimConfig, slices: dict, low: np.ndarray, high: np.ndarray) -> None:
        head = np.zeros(low.shape[0])
        if sim.ref.name in REFERENCE_KINDS:
            head[slices["reference_kind"].start + REFERENCE_KINDS.index(sim.ref.name)] = 1.0
        head[slices["reference_period"]] = min(reference_period(sim) / 2.0, OBS_CLIP)
        self.head = head
        self.low, self.high = low, high
        self.observable = sim.scenario.observable
        self.scale = sim.scenario.observation_scale()
        # (where in the observation, where in draw.observation) of each group, in the draw's order
        self.groups, at = [], 0
        for g in sim.scenario.observed_draws():
            self.groups.append((slices[g.name], slice(at, at + g.width)))
            at += g.width

    def __call__(self, draw) -> np.ndarray:
        obs = self.head.copy()
        if self.observable:
            x = draw.observation / self.scale
            for dst, src in self.groups:
                obs[dst] = x[src]
        return np.clip(obs.astype(np.float32), self.low, self.high)
