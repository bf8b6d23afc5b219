"""``ExoLeg-v0``: the Gymnasium environment whose actions are the controller's gains.

:class:`ExoLegEnv` is a batch of one of :class:`exo_gym.envs.core.ExoLegCore`: the
core holds the configuration, the episode and the compiled step; this class adds
Gymnasium's API (seeding, argument checks, the info of one episode) and rendering.
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import EnvSpec
from gymnasium.error import ResetNeeded

from exo_gym import fields as fl
from exo_gym.envs import DEFAULT_DECISION_STEPS, DEFAULT_DT, DEFAULT_DURATION
from exo_gym.envs.actions import check_reset_seed
from exo_gym.envs.core import (
    M_REWARD,
    MODES,
    REFERENCE_KINDS,
    ExoLegCore,
    action_array,
    jsonable,
    observation_scales,
)
from exo_gym.physics.model import JOINTS

__all__ = ["ExoLegEnv", "MODES", "REFERENCE_KINDS", "observation_scales", "render_row", "json_spec"]

_ROW0 = np.zeros(1, dtype=np.intp)
# the step's fast path: an ndarray of one of these dtypes (numpy's shared native descriptors;
# any other float32 or float64 descriptor, e.g. byte-swapped, takes action_array's path)
_NDARRAY = np.ndarray
_F32, _F64 = np.dtype(np.float32), np.dtype(np.float64)

class JsonSpec:
    """The ``spec`` attribute of the env and the vector env: the :class:`EnvSpec` that
    ``gym.make``/``make_vec`` store, kept with its arguments as JSON values (:func:`json_spec`)."""

    def __get__(self, obj, objtype=None):
        return self if obj is None else obj.__dict__.get("_spec")

    def __set__(self, obj, value: EnvSpec | None) -> None:
        obj.__dict__["_spec"] = json_spec(value)


class ExoLegEnv(gym.Env):
    r"""
    ## Description

    A 3-DOF lower-limb exoskeleton (hip, knee, ankle) tracks a gait reference
    under one of the registered controllers, among them classical SMC (``smc``),
    super-twisting SMC (``stsmc``) and SMC whose switching term passes a
    second-order IRC filter (``smc_irc``, Hamza et al. 2026; see ``controller``
    under Arguments for all six built-in ones).  The agent does
    not command torques: its action is the controller's *gains*.  The
    closed loop (reference, sensor, controller, actuator, RK4 plant,
    failure checks, metrics) runs in the compiled kernel
    :mod:`exo_gym.sim.kernel`; disturbances come from a seeded
    :class:`~exo_gym.sim.scenario.Scenario`.

    Two modes:

    * ``mode="episodic"`` (the paper's tuning problem as RL): one ``step`` runs a
      whole episode with the gains of the action and returns ``-J``; the episode
      then ends (``terminated=True``).
    * ``mode="schedule"`` (online gain adaptation): each ``step`` applies the
      action's gains for one decision interval (``decision_steps`` control steps,
      default 10 = 20 ms) and returns that interval's cost; the episode is
      truncated at the end of ``duration``.

    **Gains changing mid-episode.**  The kernel keeps the IRC filter state
    (y, y') and the super-twisting integrator v in its state vector, and at
    the start of every decision interval recomputes the discrete filter
    matrices from the new wn, zeta.  So the filter output and v are
    continuous across a gain change: new wn, zeta change only how y evolves
    from then on, new k2 only the slope of v.  Terms that depend on the gains
    algebraically (s = de + lam e in tau_eq and in the switching term
    K sat(s / phi), and k1 |s|^(1/2) sign(s)) switch at once; with SMC + IRC
    the filter smooths that switch before it reaches the torque.

    ## Action Space

    A ``Box(-1, 1, (dim,), float32)``: one coordinate per free gain (shared by
    the three joints, or one per joint with ``per_joint=True``), mapped by
    :class:`exo_gym.control.gainspace.GainSpace`.  Coordinate 0 is the base gain
    (Table 3 by default) *exactly*; -1 and +1 are the bounds, reached on a log
    scale for gains whose bounds span a factor of 3 or more.  Defaults:

    | Controller | Num | Action | Gain at -1 | Gain at 0 (Table 3) | Gain at +1 |
    |------------|-----|--------|------------|---------------------|------------|
    | smc_irc    | 0   | wn (rad/s), shared | 10 | 60 | 600 |
    | smc_irc    | 1   | zeta, shared | 0.3 | 3 | 10 |
    | smc        | 0, 1, 2 | lam, K, phi | 10, 0.5, 0.002 | 60/65/50, 5/6.5/5, 0.02 | 300, 50, 0.2 |
    | stsmc      | 0, 1, 2 | lam, k1, k2 | 10, 1, 2 | 60/65/50, 10/12.5/10, 20/30/20 | 300, 100, 300 |

    A shared coordinate sets the geometric mean of the three joints' values
    and keeps their ratio (so ``lam = 60/65/50`` stays in proportion); its
    bounds apply to that mean.  ``params="all"`` frees every gain, one
    coordinate per joint.  The default ``"zoh"`` IRC filter is stable for
    every wn, zeta > 0; with ``irc_method="euler"``, GainSpace clips the wn
    bounds to where the discrete filter is stable for every zeta in its
    bounds.  The map both ways:
    ``env.unwrapped.action_to_gains(a)`` and ``env.unwrapped.gains_to_action(g)``.

    ## Observation Space

    ``mode="episodic"``: the task context, ``Box(14,)`` float32, constant over
    an episode.

    | Num | Observation | Min | Max |
    |-----|-------------|-----|-----|
    | 0-2 | reference kind, one-hot (fourier, sine, tabulated) | 0 | 1 |
    | 3 | reference period / 2 s (clipped) | 0 | 10 |
    | 4-12 | drawn m1..m3, I1..I3, lc1..lc3: (value / nominal - 1) / scenario range | -1 | 1 |
    | 13 | drawn payload / payload_max | 0 | 1 |

    Entries 4-13 are the scenario draw's ``observation`` when
    ``scenario.observable`` (default), else 0; a scenario that declares more
    groups of its draw adds their entries (and their rows here:
    :func:`~exo_gym.envs.observation.observation_table` of the scenario).

    ``mode="schedule"``: ``Box(14 + dim,)`` float32; ``d = dim``; scales are the
    RMS of the same signal over the controller's Table 3 episode on the nominal
    scenario (same reference, duration, step), so each entry is of order one
    there (see :func:`observation_scales`); entries are clipped to their range.

    | Num | Observation | Divided by | Min | Max |
    |-----|-------------|------------|-----|-----|
    | 0-2 | tracking error e = q_d - q seen by the controller, per joint (rad) | RMS of e | -10 | 10 |
    | 3-5 | error rate de (rad/s) | RMS of de | -10 | 10 |
    | 6-8 | sliding variable s = de + lam e (rad/s) | RMS of s | -10 | 10 |
    | 9 | sin of the reference phase w1 t | - | -1 | 1 |
    | 10 | cos of the reference phase w1 t | - | -1 | 1 |
    | 11 .. 10+d | gains in force, as action coordinates | - | -1 | 1 |
    | 11+d .. 13+d | mean \|tau[k] - tau[k-1]\| per step in the last interval (Nm) | CI0 / N | 0 | 10 |

    w1 is the reference's fundamental angular frequency (100 w / T for the
    Fourier gait of period T).  Both tables are
    :data:`exo_gym.envs.observation.OBSERVATION_FIELDS`, from which the Box bounds and
    the offsets of the compiled step also come; the episodic entries after the
    reference are the scenario's
    :meth:`~exo_gym.sim.scenario.Scenario.observed_draws` (those of today's
    scenarios shown).

    ## Rewards

    With :class:`exo_gym.sim.objective.Objective` and weights ``w_rmse, w_ci, w_en``:

    *J = w_rmse sum_j RMSE_j / RMSE0_j + w_ci sum_j CI_j / CI0_j + w_en sum_j EN_j / EN0_j*

    where the scales RMSE0, CI0, EN0 are the Table 3 gains' metrics on the
    nominal scenario, so that Table 3 scores *J = 3 (w_rmse + w_ci + w_en)* there.
    J is clipped to the penalty *P* (``j_fail``; by default 10 x the Table 3 gains' J on the
    env's own scenario, see the ``j_fail`` argument).

    * episodic: *r = -J*, in [-P, 0]; a failed episode scores *-P*.
    * schedule: *r = -min(c, P n / N)* per interval of n control steps (N per
      episode), with *c* = ``Objective.interval_cost`` of the interval:
      *c = w_rmse sum_j (sum e_j^2 / N) / RMSE0_j^2 + w_ci sum_j sum |dtau_j| / CI0_j
      + w_en sum_j sum |tau_j| Ts / EN0_j*.  Near the Table 3 episode on the nominal
      scenario the intervals of an episode add up to about its J; further from it the sum
      is larger (the tracking term sums squared errors where J takes RMSE / RMSE0).  A
      failure ends the episode with *r = -P*, so every step's reward lies in [-P, 0] and an
      episode's return in [-2P, 0].

    ## Starting State

    The leg starts on the reference at t = 0 with its velocity, the actuators
    holding gravity and the filter and integrator states at zero.  The
    scenario's draws (plant parameters, muscle and spasm torques, sensor
    noise) come from a seed drawn from ``self.np_random`` at ``reset`` (or
    ``options["scenario_seed"]``), so the same ``reset(seed=...)`` gives the
    same episode.  In schedule mode ``options["gains"]`` (a gains object, dict
    or file) sets the gains shown before the first action.

    ## Episode End

    * Termination: the episodic step (always); a failure of the closed loop
      (tracking error above the scenario's bound, actuator saturated too long
      or a non-finite state): ``info["failed"]`` is True, ``info["fail_reason"]``
      and ``info["fail_time"]`` (s) say why and when.
    * Truncation (schedule mode): the end of ``duration``.

    Every ``info`` holds per-joint ``rmse_deg``, ``chattering_index`` and
    ``control_energy`` (of the episode so far in schedule mode), the ``gains``
    used (dict of per-joint arrays) and ``failed``; the last step of an episode
    also holds its ``J``; ``reset`` adds ``scenario_seed``.

    ## Arguments

    ```python
    >>> import gymnasium as gym
    >>> env = gym.make("exo_gym:ExoLeg-v0", mode="schedule", controller="smc_irc",
    ...                scenario="realistic", w_rmse=1.0, w_ci=1.0)
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape
    (16,)

    ```

    * ``mode``: ``"episodic"`` (default) or ``"schedule"``.
    * ``controller``: ``"smc_irc"`` (default) or any registered controller
      (:func:`exo_gym.control.registry.controller_names`: ``"smc"``, ``"stsmc"``,
      ``"smc_lpf"``, ``"irc"``, ``"ctc"`` built in; their gains:
      :func:`exo_gym.envs.actions.gain_table`).
    * ``scenario``: preset name (``"nominal"``, ``"realistic"``, ``"stress"``),
      JSON path or :class:`~exo_gym.sim.scenario.Scenario`.
    * ``reference``: ``"fourier"`` (Table 4 gait), ``"sine"``, a shipped measured gait
      (``"winter"``, ``"schwartz:free"`` and the other speeds, ``"opensim-subject01"``) or a CSV
      path; or, in episodic mode, a set each episode draws one of from its scenario seed
      (``"schwartz:*"``, ``"winter,schwartz:free"`` or a list; :mod:`exo_gym.envs.refset`): the
      reset's info then holds the drawn ``reference``.
    * ``duration`` (10 s), ``dt`` (0.002 s), ``substeps`` (4), ``gait_period`` (2 s),
      ``irc_method`` (``"zoh"`` or ``"euler"``): the simulation settings of
      :class:`~exo_gym.sim.config.SimConfig`.
    * ``params``, ``per_joint``, ``bounds``: the free gains, per joint or shared,
      and their bounds (see :class:`~exo_gym.control.gainspace.GainSpace`).
    * ``gains``: base gains (fixed gains and the action's centre): a gains
      object, a dict or a tuning result JSON file; Table 3 by default.
    * ``w_rmse`` (1), ``w_ci`` (1), ``w_en`` (0): weights of J.
    * ``j_fail``: the penalty P (J of a failed episode and upper clip of J).  Default
      (``None``): :meth:`Objective.for_config <exo_gym.sim.objective.Objective.for_config>`'s,
      10 x the Table 3 gains' J on the env's own scenario: 10 x 3 (w_rmse + w_ci + w_en) on
      ``nominal``; on another scenario 10 x the mean J of Table 3's completed episodes of
      scenario seeds 0-3 (:data:`~exo_gym.sim.objective.PENALTY_SEEDS`), never less than on
      ``nominal``.  Pass a value to fix it.
    * ``decision_steps``: control steps per schedule decision (10).
    * ``render_mode``: ``None`` or ``"rgb_array"`` (tracking and torque so far).

    ``gym.make`` wraps the env in a ``TimeLimit`` of the registered ``max_episode_steps``
    (500, the default schedule episode; an episodic episode ends after its one step), which
    never ends an episode before the env does with the default settings.  A schedule
    configuration of more decision intervals (a longer ``duration``, fewer ``decision_steps``)
    passes its own, ``gym.make(..., max_episode_steps=N)`` with N =
    ``env.unwrapped.max_episode_steps`` (the steps of a full episode of this configuration).
    The env's spec holds its arguments as JSON values (tuples as lists), so
    ``EnvSpec.from_json(env.spec.to_json())`` equals ``env.spec``.

    ``gymnasium.make_vec("exo_gym:ExoLeg-v0", num_envs=N, ...)`` gives
    :class:`exo_gym.envs.vector.ExoLegVectorEnv`, which steps the N episodes
    in one batched kernel call.  Both are wrappers of the batch core
    :class:`exo_gym.envs.core.ExoLegCore` (``env.unwrapped.core``, a batch of one here).

    ## Version History

    * v0: Initial version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, mode: str = "episodic", controller: str = "smc_irc", scenario="nominal",
                 reference="fourier", duration: float = DEFAULT_DURATION, dt: float = DEFAULT_DT,
                 substeps: int = 4,
                 gait_period: float = 2.0, irc_method: str = "zoh", params=None,
                 per_joint: bool | None = None, bounds: dict | None = None, gains=None,
                 w_rmse: float = 1.0, w_ci: float = 1.0, w_en: float = 0.0, j_fail: float | None = None,
                 decision_steps: int = DEFAULT_DECISION_STEPS, render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, "
                             f"got {render_mode!r}")
        self.render_mode = render_mode
        self.core = core = ExoLegCore(
            1, mode=mode, controller=controller, scenario=scenario, reference=reference, duration=duration,
            dt=dt, substeps=substeps, gait_period=gait_period, irc_method=irc_method, params=params,
            per_joint=per_joint, bounds=bounds, gains=gains, w_rmse=w_rmse, w_ci=w_ci, w_en=w_en,
            j_fail=j_fail, decision_steps=decision_steps, record=render_mode is not None)
        # the core's settings, under the names users of the env read
        self.mode, self.decision_steps = core.mode, core.decision_steps
        self.max_episode_steps = core.max_episode_steps
        self.sim, self.space = core.sim, core.space
        self.weights, self.objective = core.weights, core.objective
        self.action_space, self.observation_space = core.action_space, core.observation_space
        self._act_shape = (core.dim,)
        self._episodic = mode == "episodic"    # an episodic episode always terminates
        self._schedule = not self._episodic

    # gym.make stores the arguments it was given: keep them as JSON values (see json_spec)
    spec = JsonSpec()

    # --- the action map ---------------------------------------------------------------
    def action_to_gains(self, action):
        """Action coordinates -> the controller's gains object (clipped to [-1, 1])."""
        return self.core.action_to_gains(action)

    def gains_to_action(self, gains) -> np.ndarray:
        """Gains (object, dict, file or (NGAIN, 3) array) -> action coordinates (float32, clipped)."""
        return self.core.gains_to_action(gains)

    # --- Gymnasium API ----------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode (see Starting State); ``options``: ``scenario_seed``, ``gains`` (schedule).

        ``seed`` and ``options["scenario_seed"]``: None or an integer in [0, 2**63) (a ValueError
        naming the seed otherwise).

        Returns
        -------
        tuple
            (observation, info); the info also holds ``scenario_seed``.
        """
        super().reset(seed=check_reset_seed(seed))
        core = self.core
        sseed, u0 = core.parse_options(options)
        r = core.reset_rows(_ROW0, [self.np_random], [sseed], u0[None])
        info = core.row_info(r.met[0], r.gains[0])
        info["scenario_seed"] = r.scenario_seeds[0]
        if core.refset is not None:     # the reference this episode drew from the set
            info["reference"] = core.reference_names(_ROW0)[0]
        return r.obs[0].copy(), info

    def step(self, action):
        """Apply the action's gains for one decision interval (schedule) or one episode (episodic).

        Parameters
        ----------
        action : array_like, shape (dim,)
            Real numbers (float64 and float32 as they are, float16 and integers cast to
            float64), clipped to [-1, 1].

        Returns
        -------
        tuple
            (observation, reward, terminated, truncated, info), see Rewards and Episode End.

        Raises
        ------
        TypeError
            For an action of dtype bool, complex, object or strings.
        ValueError
            For an action of the wrong size or with a NaN or an infinity (nothing is run).
        gymnasium.error.ResetNeeded
            After the episode has ended.
        """
        core = self.core
        if core.ended[0]:
            raise ResetNeeded("call reset() before step(): the episode has ended")
        if self._schedule and type(action) is _NDARRAY and action.shape == self._act_shape:
            dt = action.dtype
            if dt is _F32 or dt is _F64:    # action_array would pass it as it is
                return core.step_row0(action)
        a = action_array(action)
        if a.shape != self._act_shape:
            if a.size != core.dim:
                raise ValueError(f"action must have {core.dim} entries "
                                 f"({', '.join(self.space.labels)}), got shape {a.shape}")
            a = a.reshape(self._act_shape)
        if self._schedule:
            return core.step_row0(a)
        obs, met, g, end = core.step(a[None])
        m = met[0]
        info = core.row_info(m, g[0])
        core.end_info(info, end, 0)     # an episodic step ends its episode
        return obs[0], float(m[M_REWARD]), True, False, info

    def render(self):
        """An RGB frame (H, W, 3) of the tracking and the torque so far, or None without render_mode."""
        if self.render_mode is None:
            gym.logger.warn("render() needs render_mode='rgb_array' (e.g. gymnasium.make("
                            "'exo_gym:ExoLeg-v0', render_mode='rgb_array'))")
            return None
        return render_row(self.core, 0)


def json_spec(spec: EnvSpec | None) -> EnvSpec | None:
    """``spec`` with its arguments as JSON values (:func:`~exo_gym.envs.core.jsonable`), so that
    ``EnvSpec.from_json(spec.to_json())`` equals it (JSON has no tuples)."""
    if spec is None:
        return None
    return dataclasses.replace(spec, kwargs=jsonable(spec.kwargs))



def render_row(core: ExoLegCore, row: int) -> np.ndarray:
    """An RGB frame (H, W, 3) of row ``row``'s tracking and torque so far (a core built with ``record``)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    sim = core.sim
    k = min(int(core.states[row, fl.S_K]), core.n_steps)     # 0 before the first reset
    rec_q, _, rec_qd, rec_tau, _ = core.rec[row]
    k = min(k, rec_q.shape[0])
    t = np.arange(k) * sim.dt
    fig = Figure(figsize=(6.4, 4.8), dpi=80)
    canvas = FigureCanvasAgg(fig)
    ax_q, ax_t = fig.subplots(2, 1, sharex=True)
    for j, name in enumerate(JOINTS):
        (line,) = ax_q.plot(t, np.degrees(rec_q[:k, j]), lw=1.0, label=name)
        ax_q.plot(t, np.degrees(rec_qd[:k, j]), "--", lw=0.8, color=line.get_color())
        ax_t.plot(t, rec_tau[:k, j], lw=0.8, color=line.get_color())
    ax_q.set_ylabel("q, q_d (dashed) [deg]")
    ax_t.set_ylabel("torque [Nm]")
    ax_t.set_xlabel("t [s]")
    ax_q.set_xlim(0.0, sim.duration)
    ax_q.legend(loc="upper right", fontsize="small")
    ax_q.set_title(f"{sim.controller}, {core.mode}, t = {k * sim.dt:.2f} s")
    fig.tight_layout()
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[:, :, :3].copy()
