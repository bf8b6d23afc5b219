"""The batch core of ``ExoLeg-v0``: B episodes of one configuration, advanced together.

:class:`ExoLegCore` holds everything an episode of the environment needs (the
simulation settings, the gain map, the objective, the kernel inputs and states
of its B rows) and steps every running row by one decision interval (or one
whole episode in episodic mode) with one kernel call for the batch.  Both
Gymnasium classes are thin wrappers around it: :class:`~exo_gym.envs.exo_leg.ExoLegEnv`
is a batch of one, :class:`~exo_gym.envs.vector.ExoLegVectorEnv` a batch of N,
so a row of the vector env gives exactly the transitions of the single env.

The observation layout is declared once, in :data:`OBSERVATION_FIELDS`: the Box
bounds (:func:`observation_bounds`), the offsets the compiled step writes at
(:func:`observation_slices`) and the tables of the env's docstring
(:func:`observation_table`, checked by the tests) all come from it.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from numbers import Integral
from typing import NamedTuple

import numpy as np
from gymnasium import spaces

from exo_gym import fields as fl
from exo_gym.control.gainspace import GainSpace
from exo_gym.envs import DEFAULT_DECISION_STEPS, DEFAULT_DT, DEFAULT_DURATION, episode_steps
from exo_gym.envs._compiled import (
    B_GAINS,
    ENDED,
    FAILED,
    M_CI,
    M_EN,
    M_REWARD,
    M_RMSE,
    M_STATUS,
    MET,
    NPARAM,
    OBS_OFFSETS,
    P_CAP,
    P_CLIP,
    P_COEF,
    P_DT,
    P_INV_SCALE,
    P_NSTEPS,
    P_OMEGA,
    P_PENALTY,
    RUNNING,
    SNAP,
    after_row0,
    after_segment,
    batch_stops,
    before_row0,
    before_segment,
    end_index,
    episode_end,
    row0_consts,
    step_index,
)
from exo_gym.physics.model import NPAR
from exo_gym.physics.reference import KIND_FOURIER
from exo_gym.sim.config import SimConfig
from exo_gym.sim.objective import Objective, Weights

__all__ = ["ExoLegCore", "CoreReset", "CoreStep", "EpisodeEnd", "ObsField", "OBSERVATION_FIELDS",
           "observation_slices", "observation_bounds", "observation_table", "observation_scales",
           "is_int", "jsonable", "action_array", "chunk_steps",
           "MODES", "REFERENCE_KINDS", "OBS_CLIP", "MET", "M_RMSE", "M_CI", "M_EN",
           "M_REWARD", "M_STATUS", "RUNNING", "FAILED", "ENDED"]

MODES = ("episodic", "schedule")
REFERENCE_KINDS = ("fourier", "sine", "tabulated")
#: Observations (other than angles and gain coordinates) are clipped to +-OBS_CLIP.
OBS_CLIP = 10.0
_ROW0 = np.zeros(1, dtype=np.intp)
_NO_ROWS = np.zeros(0, dtype=np.intp)
_S_K = fl.S_K
#: CoreStep without NamedTuple's Python-level __new__ (a few tenths of a us per step)
_new_tuple = tuple.__new__
#: step_row0's allocations without two attribute lookups each
_empty = np.empty
_F32 = np.dtype(np.float32)


def is_int(x) -> bool:
    """True for an integer that is not a bool (numpy integers included)."""
    return isinstance(x, Integral) and not isinstance(x, bool)


#: Action dtypes the compiled step takes as they are (it reads every entry as a float64).
_STEP_DTYPES = (np.dtype(np.float64), np.dtype(np.float32))


def action_array(action, what: str = "action") -> np.ndarray:
    """``action`` as an array the compiled step takes.

    float64 and float32 arrays pass unchanged; other real dtypes (float16, long double,
    signed and unsigned integers, non-native byte order) are cast to float64, which
    represents them exactly, so every real dtype gives the step of the same values.

    Parameters
    ----------
    action : array_like
        An action (or a batch of actions).
    what : str
        Its name in the error message.

    Returns
    -------
    numpy.ndarray
        Of dtype float64 or float32.

    Raises
    ------
    TypeError
        For an action that is not real numbers (dtype bool, complex, object, strings,
        datetimes, ...): the dtype is named, instead of a compiler error from the kernel.
    """
    a = np.asarray(action)
    dt = a.dtype
    if dt == _STEP_DTYPES[0] or dt == _STEP_DTYPES[1]:
        return a
    if dt.kind in "fiu":
        return a.astype(np.float64)
    raise TypeError(f"{what} must hold real numbers (a float or integer array), got dtype {dt}")


def chunk_steps(sim: SimConfig, batch: int) -> int:
    """Control steps per kernel call for ``batch`` episodes run together:
    :meth:`SimConfig.chunk_steps <exo_gym.sim.config.SimConfig.chunk_steps>` (about
    :data:`~exo_gym.sim.limits.KERNEL_CHUNK_RK4` RK4 steps per core and call, so Ctrl-C takes
    effect between calls), at most the episode.  A 10 s episode is one call.

    Parameters
    ----------
    sim : SimConfig
    batch : int
        Episodes per call.

    Returns
    -------
    int
        At least 1, at most ``sim.n_steps``.
    """
    return min(sim.chunk_steps(batch), sim.n_steps)


def jsonable(value):
    """``value`` with tuples made lists, numpy scalars and arrays made Python, enums their value
    and objects with a ``to_dict`` (a Scenario, a gains object; the env takes their dicts) that
    dict, recursively, so that it equals itself after a JSON round trip (``EnvSpec.to_json``)."""
    if hasattr(value, "to_dict") and not isinstance(value, type):
        return jsonable(value.to_dict())
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, (np.ndarray, np.generic)):
        return jsonable(value.tolist())
    if isinstance(value, enum.Enum):
        return value.value
    return value


# --- the observation layout ------------------------------------------------------------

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
    """

    name: str
    width: int | None
    low: float
    high: float
    meaning: str
    divided_by: str = "-"


#: The observation of each mode, in order.  The episodic context's ``plant_draw`` and
#: ``payload`` take the scenario draw's ``observation`` (9 + 1 entries, in that order).
OBSERVATION_FIELDS: dict[str, tuple[ObsField, ...]] = {
    "episodic": (
        ObsField("reference_kind", 3, 0.0, 1.0, "reference kind, one-hot (fourier, sine, tabulated)"),
        ObsField("reference_period", 1, 0.0, OBS_CLIP, "reference period / 2 s (clipped)"),
        ObsField("plant_draw", 9, -1.0, 1.0,
                 "drawn m1..m3, I1..I3, lc1..lc3: (value / nominal - 1) / scenario range"),
        ObsField("payload", 1, 0.0, 1.0, "drawn payload / payload_max"),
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


def observation_slices(mode: str, dim: int) -> dict[str, slice]:
    """Where each field of ``mode``'s observation lies, for ``dim`` action coordinates.

    Parameters
    ----------
    mode : {"episodic", "schedule"}
    dim : int
        Number of action coordinates.

    Returns
    -------
    dict of str to slice
        In the order of :data:`OBSERVATION_FIELDS`; the last slice ends at the observation's size.
    """
    out, at = {}, 0
    for f in OBSERVATION_FIELDS[mode]:
        width = dim if f.width is None else f.width
        out[f.name] = slice(at, at + width)
        at += width
    return out


def observation_bounds(mode: str, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of ``mode``'s observation, float32 arrays of its size."""
    fields = OBSERVATION_FIELDS[mode]
    sl = observation_slices(mode, dim)
    low = np.concatenate([np.full(sl[f.name].stop - sl[f.name].start, f.low) for f in fields])
    high = np.concatenate([np.full(sl[f.name].stop - sl[f.name].start, f.high) for f in fields])
    return low.astype(np.float32), high.astype(np.float32)


def _position(const: int, dims: int) -> str:
    return str(const) if dims == 0 else f"{const}+d" if const else "d"


def observation_table(mode: str) -> str:
    """The markdown table of ``mode``'s observation (as in the env's docstring), ``d`` = dim."""
    schedule = mode == "schedule"
    head = "| Num | Observation | Divided by | Min | Max |" if schedule else \
        "| Num | Observation | Min | Max |"
    lines = [head, "|" + "|".join("-" * len(c) for c in head.strip("|").split("|")) + "|"]
    const, dims = 0, 0
    for f in OBSERVATION_FIELDS[mode]:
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
    on the nominal scenario with ``sim``'s reference, duration and step (cached)."""
    ref = sim.reference if isinstance(sim.reference, str) else sim.ref
    key = (sim.controller, ref, sim.duration, sim.dt, sim.substeps, sim.gait_period, sim.irc_method,
           sim.convention)
    if key not in _SIGNAL_SCALES:
        nominal = dataclasses.replace(sim, scenario="nominal", plant=None, nominal=None,
                                      initial_offset_deg=0.0)
        r = nominal.run(None, record=True)
        e = r.q_d - r.q
        de = r.s - nominal.gains_array(None)[1][nominal.spec.gains.row("lam")] * e    # as the kernel's S_DE
        rms = [np.sqrt(np.mean(x * x, axis=0)) for x in (e, de, r.s)]
        out = np.concatenate([*rms, r.metrics.chattering_index / r.metrics.steps])
        _SIGNAL_SCALES[key] = np.where(out > 0, out, 1.0)
    return _SIGNAL_SCALES[key].copy()


# --- results of the core -----------------------------------------------------------------

class EpisodeEnd(NamedTuple):
    """Rows whose episode ended in a step, with their J and failures.

    Their RMSE, CI and EN are the metrics row of the step (:attr:`CoreStep.met`);
    :func:`exo_gym.sim.metrics.from_states` of ``core.states[rows]`` gives the rest of
    :class:`~exo_gym.sim.metrics.Metrics` until the rows are reset.
    """

    rows: np.ndarray         #: (n,) row indices
    j: np.ndarray            #: (n,) J of each episode (the penalty for a failure)
    failed: np.ndarray       #: (n,) bool
    fail_reason: list        #: n str (``""`` if the episode did not fail)
    fail_time: np.ndarray    #: (n,) s (NaN if the episode did not fail)


class CoreStep(NamedTuple):
    """What :meth:`ExoLegCore.step` returns (fresh arrays, safe to keep)."""

    obs: np.ndarray      #: (B, n_obs) float32: every row's observation after the step
    met: np.ndarray      #: (B, MET): per-row metrics, reward (column M_REWARD) and status (M_STATUS)
    gains: np.ndarray    #: (B, NGAIN, 3): the gains the actions mapped to
    end: EpisodeEnd | None   #: the rows whose episode ended in this step, None if none did


class CoreReset(NamedTuple):
    """What :meth:`ExoLegCore.reset_rows` returns for the rows it reset (in their order)."""

    obs: np.ndarray      #: (n, n_obs) float32 first observations
    met: np.ndarray      #: (n, MET) metrics at t = 0 (zeros), reward 0, status RUNNING
    gains: np.ndarray    #: (n, NGAIN, 3) the initial gains
    scenario_seeds: list  #: n ints: the scenario seed of each new episode


class _InfoBuilder:
    """The single env's info from an iterator over its step's block (:meth:`ExoLegCore.step_row0`).

    ``build(rows)`` is a function generated for the controller's gain names: one dict display
    whose entries take ``next(rows)`` in order (RMSE, CI, EN, then each gain).  It builds the
    info in about 0.75 us, 0.35 us less than a loop or ``dict(zip(names, rows))`` around the
    same row views: a third of a microsecond of the step's Python overhead.  Pickled as its names
    (a generated function cannot be pickled).
    """

    __slots__ = ("names", "build")

    def __init__(self, names: tuple) -> None:
        if not all(isinstance(n, str) for n in names):
            raise TypeError("gain names must be strings")
        self.names = tuple(names)
        gains = ", ".join(f"{n!r}: nxt(rows)" for n in self.names)      # repr: a valid str literal
        src = ("def build(rows, nxt=next):\n"
               "    return {'rmse_deg': nxt(rows), 'chattering_index': nxt(rows), "
               f"'control_energy': nxt(rows), 'gains': {{{gains}}}, 'failed': False}}\n")
        namespace: dict = {}
        # as dataclasses build their __init__: source made from the validated names alone (each a
        # str literal by repr), never from a file or a user's text
        exec(compile(src, "<exo_gym.envs.core info builder>", "exec"), namespace)   # noqa: S102
        self.build = namespace["build"]

    def __reduce__(self):
        return _InfoBuilder, (self.names,)


# --- the core -------------------------------------------------------------------------------

class ExoLegCore:
    """A batch of ``num_rows`` episodes of one ``ExoLeg-v0`` configuration.

    The keyword arguments are those of :class:`~exo_gym.envs.exo_leg.ExoLegEnv`
    (without ``render_mode``) and are validated the same way.

    Parameters
    ----------
    num_rows : int
        Episodes in the batch (B).
    record : bool
        Record q, dq, q_d, tau, s of every row's episode in :attr:`rec` (for rendering).

    Attributes
    ----------
    mode, decision_steps : str, int
    max_episode_steps : int
        Steps of a full episode (:func:`exo_gym.envs.episode_steps`): 1 in episodic mode.
    sim : SimConfig
    space : GainSpace
        The action map; :attr:`dim` coordinates.
    weights, objective : Weights, Objective
    penalty : float
        J of a failed episode (the reward of a failed step is ``-penalty``).
    gain_rows : tuple of (str, int)
        Each gain's name and row in a (NGAIN, 3) gain array, in the controller's order.
    action_space, observation_space : gymnasium.spaces.Box
        The spaces of one row.
    obs_slices : dict of str to slice
        :func:`observation_slices` of the mode.
    kernel : module
        The controller's compiled kernel (:attr:`SimConfig.kernel`).
    states, plant, nom, exo, noise, rec : numpy.ndarray
        The kernel's per-row inputs and states (leading axis B); read them, do not write.
    scenario_seeds : numpy.ndarray of int64, shape (B,)
    ended : numpy.ndarray of bool, shape (B,)
        Rows whose episode has ended (and that :meth:`step` leaves alone until
        :meth:`reset_rows`); True before a row's first reset.  A wrapper sets it to end
        a row early (a time limit).
    context : numpy.ndarray, shape (B, n_obs)
        Episodic mode: every row's task context (its observation all episode).

    Raises
    ------
    ValueError
        For an invalid argument, naming it; :class:`~exo_gym.sim.limits.LimitError` (a
        ValueError) before anything is allocated if the B episodes' arrays (the scenario's
        draws, the recording) or their RK4 steps exceed the limits of :mod:`exo_gym.sim.limits`.

    Notes
    -----
    :meth:`step` runs a segment longer than :func:`chunk_steps` control steps (a long
    episodic step) in several kernel calls, so Ctrl-C takes effect within about a second;
    the results are bit-identical to one call.
    """

    def __init__(self, num_rows: int = 1, *, mode: str = "episodic", controller: str = "smc_irc",
                 scenario="nominal", reference="fourier", duration: float = DEFAULT_DURATION,
                 dt: float = DEFAULT_DT,
                 substeps: int = 4, gait_period: float = 2.0, irc_method: str = "zoh", params=None,
                 per_joint: bool | None = None, bounds: dict | None = None, gains=None,
                 w_rmse: float = 1.0, w_ci: float = 1.0, w_en: float = 0.0, j_fail: float | None = None,
                 decision_steps: int = DEFAULT_DECISION_STEPS, record: bool = False) -> None:
        _check_arguments(num_rows, mode, decision_steps, per_joint, bounds, params, j_fail)
        self.num_rows = int(num_rows)
        self.mode = mode
        self.decision_steps = int(decision_steps)
        self.sim = SimConfig(controller=controller, reference=reference, duration=duration, dt=dt,
                             substeps=substeps, gait_period=gait_period, irc_method=irc_method,
                             scenario=scenario)
        # the arrays of every row (draws, recording) and the work of one batch of episodes (one
        # episodic step), refused before anything is allocated
        self.sim.check_size(self.num_rows, record=record, rows=5,
                            what=f"an env of {self.num_rows} episode(s) at a time")
        try:
            self.space = GainSpace(controller, params=params, per_joint=per_joint, bounds=bounds,
                                   base=gains, dt=self.sim.dt, irc_method=irc_method)
            self.sim.gains_array(self.space.base)   # base gains valid (Euler filter stable)
        except ValueError as exc:
            msg = str(exc)
            raise ValueError(msg if msg.startswith(("params", "bounds")) else f"gains: {msg}") from None
        self.weights = Weights(w_rmse=w_rmse, w_ci=w_ci, w_en=w_en)
        self.objective = Objective.for_config(self.sim, self.weights, j_fail)
        self.penalty = float(self.objective.penalty)
        self.dim = self.space.dim
        self.n_steps = self.sim.n_steps
        self.max_episode_steps = episode_steps(mode, self.n_steps, self.decision_steps)
        self.gain_rows = tuple((n, i) for i, n in enumerate(self.sim.spec.gain_names))
        self.obs_slices = observation_slices(mode, self.dim)
        self.action_space = spaces.Box(-1.0, 1.0, (self.dim,), np.float32)
        low, high = observation_bounds(mode, self.dim)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._build_constants()
        self._allocate(record)

    def _build_constants(self) -> None:
        """The per-step path's constants: gain map tables, compiled-step parameters, context head."""
        sim, sl = self.sim, self.obs_slices
        self._table, self._base = self.space.table, self.space.base_array
        self._cfg = sim.cfg
        self._ref = sim.ref_args()
        # a whole episode per step in episodic mode
        self._episodic = self.mode == "episodic"
        self._stride = self.n_steps if self._episodic else self.decision_steps
        # a segment longer than this runs in several kernel calls, so Ctrl-C is seen between them
        self._chunk = chunk_steps(sim, self.num_rows)
        arrays = sim.ref.arrays
        period = 2 * math.pi / float(np.min(arrays.fw)) if arrays.kind == KIND_FOURIER else arrays.period
        prm = np.zeros(NPARAM)
        prm[P_INV_SCALE:P_INV_SCALE + 12] = 1.0 / observation_scales(sim) if self.mode == "schedule" else 1.0
        prm[P_COEF:P_COEF + 9] = self.objective.accumulator_weights(self.decision_steps)
        prm[P_CAP] = self.penalty / self.n_steps
        prm[P_OMEGA] = 2 * math.pi / period
        prm[P_DT] = sim.dt
        prm[P_PENALTY] = self.penalty
        prm[P_CLIP] = OBS_CLIP
        prm[P_NSTEPS] = self.n_steps
        self._params = prm
        self._jparams = self.objective.jparams()
        self._end_fields = end_index()
        schedule = self.mode == "schedule"
        self._index = step_index([sl[name].start if schedule else 0 for name in OBS_OFFSETS])
        if not schedule:
            head = np.zeros(self.observation_space.shape[0])
            if sim.ref.name in REFERENCE_KINDS:
                head[sl["reference_kind"].start + REFERENCE_KINDS.index(sim.ref.name)] = 1.0
            head[sl["reference_period"]] = min(period / 2.0, OBS_CLIP)
            self._context_head = head
            self._draw_scale = sim.scenario.observation_scale()
        self._nominal_inputs = sim.episode_inputs(None) if sim.scenario.is_nominal else None

    def _allocate(self, record: bool) -> None:
        """Per-row kernel inputs and states, sized for the scenario's channels."""
        n, sim, sc = self.num_rows, self.sim, self.sim.scenario
        steps = self.n_steps
        self.states = np.zeros((n, fl.NSTATE))
        self.plant = np.zeros((n, NPAR))
        self.nom = np.broadcast_to(sim.nom_vec, (n, NPAR)).copy()
        # the scenario's exogenous channels, as SimConfig.episode_inputs produces them
        self.exo = np.zeros((n, steps if (sc.has_muscle or sc.has_spasms) else 0, 3))
        self.noise = np.zeros((n, steps if any(sc.noise_std_deg) else 0, 3))
        self.rec = np.zeros((n, 5, steps if record else 0, 3))
        self.scenario_seeds = np.zeros(n, dtype=np.int64)
        self.ended = np.ones(n, dtype=bool)
        self._obs_shape = (n, self.observation_space.shape[0])
        self._gains_shape = (n, fl.NGAIN, 3)
        self.context = np.zeros(self._obs_shape, np.float32)
        self._u = np.empty((n, self.dim))
        self._snap = np.empty((n, SNAP))
        self._stops = np.zeros(n, dtype=np.int64)      # run_batch_rows' per-row stops (reused)
        self._end_met = np.empty((n, MET))             # episode_end's metrics columns (schedule)
        self._gain_names = tuple(name for name, _ in self.gain_rows)
        self._bind()

    def _bind(self) -> None:
        """The kernel module and the row views of a batch of one (rebuilt after unpickling)."""
        self.kernel = self.sim.kernel
        if self.num_rows == 1:
            self._st0 = self.states[0]
            self._row0_tail = (self.plant[0], self.nom[0], self.exo[0], self.noise[0], self._ref, self.rec[0])

    # pickle stores a view as a copy and cannot store a module: rebuild both
    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in ("kernel", "_st0", "_row0_tail")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._bind()

    # --- the action map -------------------------------------------------------------------
    def action_to_gains(self, action):
        """Action coordinates -> the controller's gains object (clipped to [-1, 1])."""
        return self.space.to_gains(np.clip(np.asarray(action, dtype=float), -1.0, 1.0))

    def gains_to_action(self, gains) -> np.ndarray:
        """Gains (object, dict, file or (NGAIN, 3) array) -> action coordinates (float32, clipped)."""
        return self.space.from_gains(gains).astype(np.float32)

    def gains_of(self, actions) -> np.ndarray:
        """The gain arrays (n, NGAIN, 3) of actions (n, dim) through the compiled map :meth:`step` uses.

        Raises
        ------
        ValueError
            If an action is not finite.
        """
        a = action_array(actions, "actions")
        return self._map(a, np.zeros((a.shape[0], fl.NSTATE)))[0]

    def _map(self, actions: np.ndarray, states: np.ndarray) -> tuple:
        """Actions (n, dim) -> gain arrays (n, NGAIN, 3), coordinates (n, dim), snapshot (n, SNAP)
        (as :meth:`step` maps them)."""
        n = actions.shape[0]
        g = np.empty((n, fl.NGAIN, 3))
        u = np.empty((n, self.dim))
        snap = np.empty((n, SNAP))
        if not before_segment(actions, self._table, self._base, states, self._index, g, u, snap):
            self._not_finite(actions)
        return g, u, snap

    def _not_finite(self, actions: np.ndarray) -> None:
        """Refuse actions with a NaN or an infinity (nothing has been run)."""
        bad = int(np.flatnonzero(~np.isfinite(actions).all(axis=1))[0])
        where = f" (sub-environment {bad})" if self.num_rows > 1 else ""
        raise ValueError(f"action must be finite, got {actions[bad]!r}{where}")

    # --- resets -------------------------------------------------------------------------------
    def parse_options(self, options) -> tuple[int | None, np.ndarray]:
        """Validate ``reset(options=...)`` of one row: (scenario seed or None, initial coordinates (dim,)).

        Raises
        ------
        ValueError
            For an unknown key, a bad ``scenario_seed`` or ``gains`` outside schedule mode.
        """
        options = {} if options is None else options
        if not isinstance(options, dict):
            raise ValueError(f"options must be a dict, got {type(options).__name__}")
        unknown = set(options) - {"scenario_seed", "gains"}
        if unknown:
            raise ValueError(f"options: unknown key(s) {sorted(unknown)} (valid: scenario_seed, gains)")
        seed = options.get("scenario_seed")
        if seed is not None and (not is_int(seed) or seed < 0):
            raise ValueError(f"options['scenario_seed'] must be an integer >= 0, got {seed!r}")
        u0 = np.zeros(self.dim)
        if options.get("gains") is not None:
            if self.mode != "schedule":
                raise ValueError("options['gains'] sets the initial gains of mode='schedule' only")
            try:
                u0 = self.space.from_gains(options["gains"])
            except ValueError as exc:
                raise ValueError(f"options['gains']: {exc}") from None
        return (None if seed is None else int(seed)), u0

    def _episode_inputs(self, rng: np.random.Generator, scenario_seed: int | None) -> tuple:
        """(scenario_seed, state0, plant_vec, exo, noise, draw) of a new episode (shared arrays)."""
        if scenario_seed is None:
            scenario_seed = int(rng.integers(2**63))
        if self._nominal_inputs is not None:    # nothing is drawn: reuse the inputs
            return (scenario_seed, *self._nominal_inputs)
        return (scenario_seed, *self.sim.episode_inputs(scenario_seed))

    def _context_obs(self, draw) -> np.ndarray:
        obs = self._context_head.copy()
        if self.sim.scenario.observable:
            x = draw.observation / self._draw_scale
            obs[self.obs_slices["plant_draw"]] = x[:9]
            obs[self.obs_slices["payload"]] = x[9:]
        sp = self.observation_space
        return np.clip(obs.astype(np.float32), sp.low, sp.high)

    def reset_rows(self, rows, rngs, scenario_seeds=None, u0=None) -> CoreReset:
        """Start new episodes in ``rows``.

        Parameters
        ----------
        rows : array_like of int
            Rows to reset, each once.
        rngs : sequence of numpy.random.Generator
            One per row: draws the row's scenario seed unless it is pinned.
        scenario_seeds : sequence of (int or None), optional
            One per row: the scenario seed to use (None: draw one).
        u0 : numpy.ndarray, shape (len(rows), dim), optional
            Initial gain coordinates (schedule mode; default 0, the base gains).

        Returns
        -------
        CoreReset
        """
        rows = np.asarray(rows, dtype=np.intp)
        seeds = []
        draws = []
        if self._nominal_inputs is not None:
            # nothing is drawn: only the seeds are per row (each row's own generator, as the
            # single env draws it); the inputs are copied to all rows at once
            for i in range(rows.size):
                s = None if scenario_seeds is None else scenario_seeds[i]
                seeds.append(int(rngs[i].integers(2**63)) if s is None else s)
            st, pv, exo, noise, draw = self._nominal_inputs
            self.states[rows] = st
            self.plant[rows] = pv
            if exo.shape[0]:
                self.exo[rows] = exo
            if noise.shape[0]:
                self.noise[rows] = noise
            draws = [draw] * rows.size
        else:
            for i, b in enumerate(rows):
                sseed, st, pv, exo, noise, draw = self._episode_inputs(
                    rngs[i], None if scenario_seeds is None else scenario_seeds[i])
                self.states[b] = st
                self.plant[b] = pv
                if exo.shape[0]:
                    self.exo[b] = exo
                if noise.shape[0]:
                    self.noise[b] = noise
                seeds.append(sseed)
                draws.append(draw)
        if self.rec.shape[2]:
            self.rec[rows] = 0.0
        self.scenario_seeds[rows] = seeds
        u0 = np.zeros((rows.size, self.dim)) if u0 is None else u0
        states = self.states[rows]
        g, u, snap = self._map(u0, states)
        self.ended[rows] = False
        if self.mode == "episodic":
            obs = np.stack([self._context_obs(d) for d in draws])
            self.context[rows] = obs
            return CoreReset(obs, np.zeros((rows.size, MET)), g, seeds)
        obs = np.empty((rows.size, self.observation_space.shape[0]), np.float32)
        met = np.empty((rows.size, MET))
        after_segment(states, self._index, snap, u, self._params, obs, met)
        return CoreReset(obs, met, g, seeds)

    # --- steps ------------------------------------------------------------------------------------
    def step(self, actions: np.ndarray) -> CoreStep:
        """Advance every running row by one decision interval (episodic: one episode).

        Parameters
        ----------
        actions : numpy.ndarray, shape (B, dim)
            One action per row (those of ended rows are mapped but not applied), float64
            or float32 (:func:`action_array` makes other real dtypes so).

        Returns
        -------
        CoreStep
            Rows that had ended before the step keep their state; their entries are
            not meaningful.

        Raises
        ------
        ValueError
            If an action is not finite (nothing is run).
        KeyboardInterrupt
            Between the kernel calls of a long segment (see Notes of the class); the rows
            are then part-way through the segment.
        """
        g = np.empty(self._gains_shape)
        u, snap = self._u, self._snap
        if not before_segment(actions, self._table, self._base, self.states, self._index, g, u, snap):
            self._not_finite(actions)
        if self.num_rows == 1:
            ran = _NO_ROWS if self.ended[0] else _ROW0
            if ran.size:    # an ended row stays put by itself, but skip the call
                self._advance_row0(g[0])
        else:
            # the rows that run: those not ended before the step (the kernel calls leave `ended` alone)
            ran = np.flatnonzero(~self.ended) if self._episodic else None
            self._advance_batch(g)
        if self._episodic:
            return self._finish_episodes(g, ran)
        obs = np.empty(self._obs_shape, np.float32)
        met = np.empty((self.num_rows, MET))
        if after_segment(self.states, self._index, snap, u, self._params, obs, met):
            # some row is not running: those that ran in this step (not ended before) have just ended
            ended = np.flatnonzero((met[:, M_STATUS] != RUNNING) & ~self.ended)
            if ended.size:
                self.ended[ended] = True
                return _new_tuple(CoreStep, (obs, met, g, self.episode_end(ended)))
        return _new_tuple(CoreStep, (obs, met, g, None))

    def step_row0(self, action: np.ndarray) -> tuple:
        """The single env's schedule step (a batch of one, row 0 running).

        Parameters
        ----------
        action : numpy.ndarray, shape (dim,)
            float64 or float32.

        Returns
        -------
        tuple
            (observation (n_obs,), reward, terminated, truncated, info of the row), as
            ``ExoLegEnv.step`` returns them; an ended episode's info holds its end
            (:meth:`end_info`) and sets ``ended[0]``.

        Raises
        ------
        ValueError
            If the action is not finite (nothing is run).

        Notes
        -----
        :meth:`step` and :meth:`row_info` of a batch of one in two compiled calls
        (:func:`~exo_gym.envs._compiled.before_row0`, :func:`~exo_gym.envs._compiled.after_row0`:
        the same per-row code as :func:`before_segment` and :func:`after_segment`) around the
        kernel call, with their constants in one vector.  The info's arrays are rows of one
        fresh block (RMSE, CI, EN, then the gains the kernel reads), so the step allocates two
        arrays and makes 4 + G views; a numpy view or a numba argument costs about 0.1 us of a
        step whose Python part is a few microseconds (``exo-gym bench``: ``single_env_overhead_us``).
        """
        try:
            c, w, info_of, blk_shape, n_obs, one_call = self._row0_step
        except AttributeError:
            c, w, info_of, blk_shape, n_obs, one_call = self._prepare_row0()
        st = self._st0
        blk = _empty(blk_shape)      # fresh every step: the info's arrays are its rows
        stop = before_row0(action, st, c, blk, w)
        if stop < 0:
            self._not_finite(action[None])
        g0 = blk[B_GAINS:]
        if one_call:
            self.kernel.run_segment(st, stop, self._cfg, g0, *self._row0_tail)
        else:
            self._run_row0_chunked(stop, g0)
        obs = _empty(n_obs, _F32)
        reward, status = after_row0(st, c, w, obs, blk)
        info = info_of.build(iter(blk))     # rows: RMSE, CI, EN, then the gains in gain_rows order
        if status == RUNNING:
            return obs, reward, False, False, info
        self.ended[0] = True
        self.end_info(info, self.episode_end(_ROW0), 0)
        return obs, reward, status == FAILED, status != FAILED, info

    def _prepare_row0(self) -> tuple:
        """Build the constants and scratch of :meth:`step_row0` (on its first call).

        Returns
        -------
        tuple
            ``_row0_step``: the consts of :func:`~exo_gym.envs._compiled.row0_consts`, the work
            vector (dim + SNAP,), the :class:`_InfoBuilder`, the block's shape, the
            observation's size and whether a segment is one kernel call.  One attribute (its
            load and unpacking cost less than six), picklable (no view of ``states``).
        """
        if self.num_rows != 1 or self._episodic:
            raise ValueError("step_row0 is the step of a schedule-mode batch of one")
        if tuple(r for _, r in self.gain_rows) != tuple(range(len(self.gain_rows))):
            # the info's gains are the block's rows in order (see _InfoBuilder)
            raise ValueError("gain_rows must be the gain array's first rows, in order")
        consts = row0_consts(self.dim, self._stride, self._index, self._params, self._base, self._table)
        self._row0_step = (consts, np.zeros(self.dim + SNAP), _InfoBuilder(self._gain_names),
                      (B_GAINS + self._base.shape[0], 3), self.observation_space.shape[0],
                      self._stride <= self._chunk)
        return self._row0_step

    def _advance_row0(self, g0: np.ndarray) -> None:
        """A batch of one: row 0 by one segment (in kernel calls of ``chunk`` steps if longer)."""
        st = self._st0
        stop = min(int(st[_S_K]) + self._stride, self.n_steps)
        if self._stride <= self._chunk:
            self.kernel.run_segment(st, stop, self._cfg, g0, *self._row0_tail)
        else:
            self._run_row0_chunked(stop, g0)

    def _advance_batch(self, g: np.ndarray) -> None:
        """Advance the running rows of a batch (B > 1) by one segment in one kernel call (or in
        calls of ``chunk`` steps for a long segment)."""
        st = self.states
        args = (self._cfg, g, self.plant, self.nom, self.exo, self.noise, self._ref, self.rec)
        stride = self._stride
        if stride <= self._chunk:
            # in step (the usual case): rows that ended stay put by themselves (failed, or at
            # the last step), so one stop serves the batch; else one stop per row
            stop = batch_stops(st, _S_K, self.ended, stride, self.n_steps, self._stops)
            if stop >= 0:
                self.kernel.run_batch(st, stop, *args)
            elif stop == -2:
                self.kernel.run_batch_rows(st, self._stops, *args)
            return
        ran = np.flatnonzero(~self.ended)
        if not ran.size:
            return
        k0 = st[:, _S_K]
        t = k0[ran]
        chunk = self._chunk
        if t.min() == t.max():
            k = int(t[0])
            stop = min(k + stride, self.n_steps)
            while k < stop:         # a long segment in calls of `chunk` steps (bit-identical)
                k = min(k + chunk, stop)
                self.kernel.run_batch(st, k, *args)
                if np.all(st[ran, fl.S_FAIL] != 0.0):
                    break
            return
        start = k0.astype(np.int64)
        stops = np.where(~self.ended, np.minimum(start + stride, self.n_steps), start)
        j = 1
        while True:
            cut = np.minimum(start + j * chunk, stops)
            self.kernel.run_batch_rows(st, cut, *args)
            if np.array_equal(cut, stops) or np.all(st[ran, fl.S_FAIL] != 0.0):
                return
            j += 1

    def _run_row0_chunked(self, stop: int, gains: np.ndarray) -> None:
        """A batch of one: the segment to ``stop`` in kernel calls of ``chunk`` steps each."""
        st = self._st0
        k = int(st[_S_K])
        while k < stop:
            k = min(k + self._chunk, stop)
            self.kernel.run_segment(st, k, self._cfg, gains, *self._row0_tail)
            if st[fl.S_FAIL] != 0.0:
                break

    def _finish_episodes(self, g: np.ndarray, ran: np.ndarray) -> CoreStep:
        """Episodic mode: the metrics, reward -J and status of the rows whose episode just ran."""
        met = np.zeros((self.num_rows, MET))
        if not ran.size:
            return CoreStep(self.context.copy(), met, g, None)
        end = self.episode_end(ran, met)
        met[ran, M_REWARD] = -end.j
        met[ran, M_STATUS] = np.where(end.failed, FAILED, ENDED)
        self.ended[ran] = True
        return CoreStep(self.context.copy(), met, g, end)

    def episode_end(self, rows, met: np.ndarray | None = None) -> EpisodeEnd:
        """J and failures of ``rows`` (from their kernel states; compiled, see
        :func:`exo_gym.envs._compiled.episode_end`).

        Parameters
        ----------
        rows : array_like of int
        met : numpy.ndarray, shape (B, MET), optional
            Receives the rows' RMSE, CI and EN (columns M_RMSE, M_CI, M_EN).
        """
        rows = np.asarray(rows, dtype=np.intp)
        n = rows.size
        j = np.empty(n)
        code = np.empty(n, np.int64)
        fail_time = np.empty(n)
        episode_end(self.states, rows, self._end_fields, self._jparams, self._end_met if met is None else met,
                    j, code, fail_time)
        return EpisodeEnd(rows, j, code != 0, [fl.FAIL_REASONS[c] for c in code.tolist()], fail_time)

    # --- infos of one row ------------------------------------------------------------------------
    def row_info(self, met_row: np.ndarray, gains_row: np.ndarray) -> dict:
        """The info of one row's step or reset, from its metrics row and (NGAIN, 3) gain array.

        Keys: ``rmse_deg``, ``chattering_index``, ``control_energy`` (views of ``met_row``),
        ``gains`` (name -> per-joint array) and ``failed`` (False; see :meth:`end_info`).
        """
        return {"rmse_deg": met_row[M_RMSE:M_RMSE + 3], "chattering_index": met_row[M_CI:M_CI + 3],
                "control_energy": met_row[M_EN:M_EN + 3],
                "gains": {name: gains_row[row] for name, row in self.gain_rows}, "failed": False}

    @staticmethod
    def end_info(info: dict, end: EpisodeEnd, i: int) -> dict:
        """Add the end of episode ``i`` of ``end`` to a row's info: ``J`` and, after a failure,
        ``failed`` True, ``fail_reason`` and ``fail_time`` (s)."""
        info["J"] = float(end.j[i])
        if end.failed[i]:
            info["failed"] = True
            info["fail_reason"] = end.fail_reason[i]
            info["fail_time"] = float(end.fail_time[i])
        return info

def _check_arguments(num_rows, mode, decision_steps, per_joint, bounds, params, j_fail) -> None:
    """The checks of :class:`ExoLegCore`'s arguments that SimConfig and GainSpace do not make."""
    if not is_int(num_rows) or num_rows < 1:
        raise ValueError(f"num_rows must be an integer >= 1, got {num_rows!r}")
    if mode not in MODES:
        raise ValueError(f"mode must be one of {list(MODES)}, got {mode!r}")
    if not is_int(decision_steps) or decision_steps < 1:
        raise ValueError(f"decision_steps must be an integer >= 1, got {decision_steps!r}")
    if per_joint is not None and not isinstance(per_joint, (bool, np.bool_)):
        raise ValueError(f"per_joint must be True, False or None, got {per_joint!r}")
    if bounds is not None and not isinstance(bounds, dict):
        raise ValueError(f"bounds must be a dict {{name: (low, high)}}, got {type(bounds).__name__}")
    if params is not None and not isinstance(params, str) and not (
            isinstance(params, (list, tuple)) and all(isinstance(p, str) for p in params)):
        raise ValueError(f"params must be 'all', a comma-separated string or a list of gain names, "
                         f"got {params!r}")
    if j_fail is not None and not (isinstance(j_fail, (int, float)) and not isinstance(j_fail, bool)
                                   and math.isfinite(j_fail) and j_fail > 0):
        raise ValueError(f"j_fail must be None or finite and > 0, got {j_fail!r}")
