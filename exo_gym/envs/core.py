"""The batch core of ``ExoLeg-v0``: B episodes of one configuration, advanced together.

:class:`ExoLegCore` holds everything an episode of the environment needs (the
simulation settings, the gain map, the objective, the kernel inputs and states
of its B rows) and steps every running row by one decision interval (or one
whole episode in episodic mode) with one kernel call for the batch.  Both
Gymnasium classes are thin wrappers around it: :class:`~exo_gym.envs.exo_leg.ExoLegEnv`
is a batch of one, :class:`~exo_gym.envs.vector.ExoLegVectorEnv` a batch of N,
so a row of the vector env gives exactly the transitions of the single env.

The core is made of named parts, each its own module:

* :mod:`exo_gym.envs.observation`: the observation layout (:data:`OBSERVATION_FIELDS`, the
  bounds, slices and docstring tables, the schedule scales, the episodic context);
* :mod:`exo_gym.envs.actions`: action parsing and the gain map (:class:`ActionMap`);
* :mod:`exo_gym.envs.batch`: the episode batch (:class:`~exo_gym.envs.batch.EpisodeBatch`:
  per-row arrays, resets and draws, the steps, chunking, pickling);
* :mod:`exo_gym.envs.infos`: the results and the infos of one row;
* :mod:`exo_gym.envs._compiled`: the compiled per-step helpers.

This module validates the arguments and builds the constants the parts share.  Every name
it exported before the split is still importable from here.
"""

from __future__ import annotations

import enum
import math

import numpy as np
from gymnasium import spaces

from exo_gym import fields as fl
from exo_gym.control.gainspace import GainSpace
from exo_gym.envs import DEFAULT_DECISION_STEPS, DEFAULT_DT, DEFAULT_DURATION, episode_steps
from exo_gym.envs._compiled import (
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
    end_index,
    step_index,
)
from exo_gym.envs.actions import ActionMap, action_array, is_int
from exo_gym.envs.batch import EpisodeBatch, chunk_steps
from exo_gym.envs.infos import CoreReset, CoreStep, EpisodeEnd, end_info, row_info
from exo_gym.envs.observation import (
    OBS_CLIP,
    OBSERVATION_FIELDS,
    REFERENCE_KINDS,
    ContextObservation,
    ObsField,
    observation_bounds,
    observation_fields,
    observation_scales,
    observation_slices,
    observation_table,
    reference_period,
)
from exo_gym.envs.refset import ReferenceSet, is_reference_set
from exo_gym.sim.config import SimConfig
from exo_gym.sim.objective import Objective, Weights

__all__ = ["ExoLegCore", "CoreReset", "CoreStep", "EpisodeEnd", "ObsField", "OBSERVATION_FIELDS",
           "observation_fields", "observation_slices", "observation_bounds", "observation_table",
           "observation_scales", "is_int", "jsonable", "action_array", "chunk_steps", "ActionMap",
           "MODES", "REFERENCE_KINDS", "OBS_CLIP", "MET", "M_RMSE", "M_CI", "M_EN",
           "M_REWARD", "M_STATUS", "RUNNING", "FAILED", "ENDED"]

MODES = ("episodic", "schedule")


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


class ExoLegCore(EpisodeBatch):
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
        :func:`observation_slices` of the mode (and the scenario's observed draws).
    action_map : ActionMap
        The compiled gain map of ``space`` (:mod:`exo_gym.envs.actions`).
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
    refset : ReferenceSet or None
        With a set of references (episodic mode), the per-reference parts
        (:mod:`exo_gym.envs.refset`); :attr:`ref_index` is each row's reference in it.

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
        ref_set = reference if is_reference_set(reference) else None
        if ref_set is not None:     # each episode draws one (exo_gym.envs.refset); sim: the first's
            reference = _first_of_set(ref_set, mode)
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
        if mode == "schedule" and self.decision_steps > self.n_steps:
            raise ValueError(f"decision_steps must be at most the episode's {self.n_steps} control steps "
                             f"(duration / dt) in schedule mode, got {self.decision_steps}")
        self.max_episode_steps = episode_steps(mode, self.n_steps, self.decision_steps)
        self.gain_rows = tuple((n, i) for i, n in enumerate(self.sim.spec.gain_names))
        self.obs_slices = observation_slices(mode, self.dim, self.sim.scenario)
        self.action_space = spaces.Box(-1.0, 1.0, (self.dim,), np.float32)
        low, high = observation_bounds(mode, self.dim, self.sim.scenario)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._build_constants()
        self.refset = None if ref_set is None else ReferenceSet(
            ref_set, self.sim, self.weights, j_fail, self.obs_slices, low, high)
        self._allocate(record)

    def _build_constants(self) -> None:
        """The per-step path's constants: the gain map, the compiled-step parameters, the context."""
        sim, sl = self.sim, self.obs_slices
        self._cfg = sim.cfg
        self._ref = sim.ref_args()
        # a whole episode per step in episodic mode
        self._episodic = self.mode == "episodic"
        self._stride = self.n_steps if self._episodic else self.decision_steps
        # a segment longer than this runs in several kernel calls, so Ctrl-C is seen between them
        self._chunk = chunk_steps(sim, self.num_rows)
        prm = np.zeros(NPARAM)
        prm[P_INV_SCALE:P_INV_SCALE + 12] = 1.0 / observation_scales(sim) if self.mode == "schedule" else 1.0
        prm[P_COEF:P_COEF + 9] = self.objective.accumulator_weights(self.decision_steps)
        prm[P_CAP] = self.penalty / self.n_steps
        prm[P_OMEGA] = 2 * math.pi / reference_period(sim)
        prm[P_DT] = sim.dt
        prm[P_PENALTY] = self.penalty
        prm[P_CLIP] = OBS_CLIP
        prm[P_NSTEPS] = self.n_steps
        self._params = prm
        self._jparams = self.objective.jparams()
        self._end_fields = end_index()
        schedule = self.mode == "schedule"
        self._index = step_index([sl[name].start if schedule else 0 for name in OBS_OFFSETS])
        self.action_map = ActionMap(self.space, self._index, self.num_rows)
        self._table, self._base = self.action_map.table, self.action_map.base
        if not schedule:
            sp = self.observation_space
            self._context = ContextObservation(sim, sl, sp.low, sp.high)
        self._nominal_inputs = sim.episode_inputs(None) if sim.scenario.is_nominal else None

    # --- the action map and the infos (see exo_gym.envs.actions and exo_gym.envs.infos) --------
    def action_to_gains(self, action):
        """Action coordinates -> the controller's gains object (clipped to [-1, 1])."""
        return self.action_map.to_gains(action)

    def gains_to_action(self, gains) -> np.ndarray:
        """Gains (object, dict, file or (NGAIN, 3) array) -> action coordinates (float32, clipped)."""
        return self.action_map.from_gains(gains)

    def gains_of(self, actions) -> np.ndarray:
        """The gain arrays (n, NGAIN, 3) of actions (n, dim) through the compiled map :meth:`step` uses.

        Raises
        ------
        ValueError
            If an action is not finite.
        """
        a = action_array(actions, "actions")
        return self.action_map.map(a, np.zeros((a.shape[0], fl.NSTATE)))[0]

    def parse_options(self, options) -> tuple[int | None, np.ndarray]:
        """Validate ``reset(options=...)`` of one row: (scenario seed or None, initial coordinates
        (dim,)); see :meth:`ActionMap.parse_options <exo_gym.envs.actions.ActionMap.parse_options>`."""
        return self.action_map.parse_options(options, self.mode)

    def row_info(self, met_row: np.ndarray, gains_row: np.ndarray) -> dict:
        """The info of one row's step or reset (:func:`exo_gym.envs.infos.row_info`)."""
        return row_info(met_row, gains_row, self.gain_rows)

    end_info = staticmethod(end_info)


def _first_of_set(ref_set, mode: str):
    """The first reference of a set, after the checks a set needs (a ValueError naming ``reference``)."""
    from exo_gym.physics.gait import expand_reference_set

    if mode != "episodic":
        raise ValueError(f"reference: a set of references ({ref_set!r}) needs mode='episodic'")
    try:
        return expand_reference_set(ref_set)[0]
    except ValueError as exc:
        raise ValueError(f"reference: {exc}") from None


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
