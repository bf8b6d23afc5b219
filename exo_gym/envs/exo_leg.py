"""``ExoLeg-v0``: the Gymnasium environment whose actions are the controller's gains."""

from __future__ import annotations

import dataclasses
import math
from numbers import Integral

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded

from exo_gym.control.gainspace import GainSpace
from exo_gym.envs.core import (
    FAILED,
    LAYOUT,
    MET,
    NPARAM,
    OBS_CLIP,
    P_CAP,
    P_COEF,
    P_DT,
    P_INV_SCALE,
    P_OMEGA,
    RUNNING,
    SNAP,
    after_segment,
    before_segment,
    interval_cost_coefficients,
)
from exo_gym.physics.model import JOINTS
from exo_gym.physics.reference import KIND_FOURIER
from exo_gym.sim import fields as kn
from exo_gym.sim.config import SimConfig
from exo_gym.sim.fields import NGAIN
from exo_gym.sim.metrics import from_states
from exo_gym.sim.objective import Objective, Weights

__all__ = ["ExoLegEnv", "MODES", "REFERENCE_KINDS", "observation_scales"]

MODES = ("episodic", "schedule")
REFERENCE_KINDS = ("fourier", "sine", "tabulated")
_S_K = kn.S_K


def _is_int(x) -> bool:
    return isinstance(x, Integral) and not isinstance(x, bool)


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


class ExoLegEnv(gym.Env):
    r"""
    ## Description

    A 3-DOF lower-limb exoskeleton (hip, knee, ankle) tracks a gait reference
    under one of three sliding-mode controllers: classical SMC (``smc``),
    super-twisting SMC (``stsmc``) or SMC whose switching term passes a
    second-order IRC filter (``smc_irc``, Hamza et al. 2026).  The agent does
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

    | Num  | Observation | Min | Max |
    |------|-------------|-----|-----|
    | 0-2  | reference kind, one-hot (fourier, sine, tabulated) | 0 | 1 |
    | 3    | reference period / 2 s (clipped) | 0 | 10 |
    | 4-12 | drawn m1..m3, I1..I3, lc1..lc3: (value / nominal - 1) / scenario range | -1 | 1 |
    | 13   | drawn payload / payload_max | 0 | 1 |

    Entries 4-13 are the scenario draw's ``observation`` when
    ``scenario.observable`` (default), else 0.

    ``mode="schedule"``: ``Box(14 + dim,)`` float32; ``d = dim``; scales are the
    RMS of the same signal over the controller's Table 3 episode on the nominal
    scenario (same reference, duration, step), so each entry is of order one
    there (see :func:`observation_scales`); entries are clipped to their range.

    | Num | Observation | Divided by | Min | Max |
    |-----|-------------|------------|-----|-----|
    | 0-2 | tracking error e = q_d - q seen by the controller, per joint (rad) | RMS of e | -10 | 10 |
    | 3-5 | error rate de (rad/s) | RMS of de | -10 | 10 |
    | 6-8 | sliding variable s = de + lam e (rad/s) | RMS of s | -10 | 10 |
    | 9   | sin of the reference phase w1 t | - | -1 | 1 |
    | 10  | cos of the reference phase w1 t | - | -1 | 1 |
    | 11 .. 10+d | gains in force, as action coordinates | - | -1 | 1 |
    | 11+d .. 13+d | mean \|tau[k] - tau[k-1]\| per step in the last interval (Nm) | CI0 / N | 0 | 10 |

    w1 is the reference's fundamental angular frequency (100 w / T for the
    Fourier gait of period T).

    ## Rewards

    With :class:`exo_gym.sim.objective.Objective` and weights ``w_rmse, w_ci, w_en``:

    *J = w_rmse sum_j RMSE_j / RMSE0_j + w_ci sum_j CI_j / CI0_j + w_en sum_j EN_j / EN0_j*

    where the scales RMSE0, CI0, EN0 are the Table 3 gains' metrics on the
    nominal scenario, so that Table 3 scores *J = 3 (w_rmse + w_ci + w_en)* there.
    J is clipped to the penalty *P* (``j_fail``, default *10 x 3 (w_rmse + w_ci + w_en)*).

    * episodic: *r = -J*, in [-P, 0]; a failed episode scores *-P*.
    * schedule: *r = -min(c, P n / N)* per interval of n control steps (N per
      episode), with *c* = ``Objective.interval_cost`` of the interval:
      *c = w_rmse sum_j (sum e_j^2 / N) / RMSE0_j^2 + w_ci sum_j sum |dtau_j| / CI0_j
      + w_en sum_j sum |tau_j| Ts / EN0_j*.  The intervals of an episode add up
      to about its J.  A failure ends the episode with *r = -P*, so every
      step's reward lies in [-P, 0] and an episode's return in [-2P, 0].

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
    * ``controller``: ``"smc_irc"`` (default), ``"smc"`` or ``"stsmc"``.
    * ``scenario``: preset name (``"nominal"``, ``"realistic"``, ``"stress"``),
      JSON path or :class:`~exo_gym.sim.scenario.Scenario`.
    * ``reference``: ``"fourier"`` (Table 4 gait), ``"sine"`` or a CSV path.
    * ``duration`` (10 s), ``dt`` (0.002 s), ``substeps`` (4), ``gait_period`` (2 s),
      ``irc_method`` (``"zoh"`` or ``"euler"``): the simulation settings of
      :class:`~exo_gym.sim.config.SimConfig`.
    * ``params``, ``per_joint``, ``bounds``: the free gains, per joint or shared,
      and their bounds (see :class:`~exo_gym.control.gainspace.GainSpace`).
    * ``gains``: base gains (fixed gains and the action's centre): a gains
      object, a dict or a tuning result JSON file; Table 3 by default.
    * ``w_rmse`` (1), ``w_ci`` (1), ``w_en`` (0): weights of J.
    * ``j_fail``: the penalty P (J of a failed episode and upper clip of J);
      default 10 x 3 (w_rmse + w_ci + w_en).  Scenarios far from nominal can
      reach the clip with reasonable gains: raise it there so rewards still rank gains.
    * ``decision_steps``: control steps per schedule decision (10).
    * ``render_mode``: ``None`` or ``"rgb_array"`` (tracking and torque so far).

    ``gymnasium.make_vec("exo_gym:ExoLeg-v0", num_envs=N, ...)`` gives
    :class:`exo_gym.envs.vector.ExoLegVectorEnv`, which steps the N episodes
    in one batched kernel call.

    ## Version History

    * v0: Initial version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, mode: str = "episodic", controller: str = "smc_irc", scenario="nominal",
                 reference="fourier", duration: float = 10.0, dt: float = 0.002, substeps: int = 4,
                 gait_period: float = 2.0, irc_method: str = "zoh", params=None,
                 per_joint: bool | None = None, bounds: dict | None = None, gains=None,
                 w_rmse: float = 1.0, w_ci: float = 1.0, w_en: float = 0.0, j_fail: float | None = None,
                 decision_steps: int = 10, render_mode: str | None = None) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {list(MODES)}, got {mode!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, "
                             f"got {render_mode!r}")
        if not _is_int(decision_steps) or decision_steps < 1:
            raise ValueError(f"decision_steps must be an integer >= 1, got {decision_steps!r}")
        if per_joint is not None and not isinstance(per_joint, (bool, np.bool_)):
            raise ValueError(f"per_joint must be True, False or None, got {per_joint!r}")
        if bounds is not None and not isinstance(bounds, dict):
            raise ValueError(f"bounds must be a dict {{name: (low, high)}}, got {type(bounds).__name__}")
        if params is not None and not isinstance(params, str) and not (
                isinstance(params, (list, tuple)) and all(isinstance(p, str) for p in params)):
            raise ValueError(f"params must be 'all', a comma-separated string or a list of gain names, "
                             f"got {params!r}")
        self.mode = mode
        self.render_mode = render_mode
        self.decision_steps = int(decision_steps)
        self.sim = SimConfig(controller=controller, reference=reference, duration=duration, dt=dt,
                             substeps=substeps, gait_period=gait_period, irc_method=irc_method,
                             scenario=scenario)
        try:
            self.space = GainSpace(controller, params=params, per_joint=per_joint, bounds=bounds,
                                   base=gains, dt=self.sim.dt, irc_method=irc_method)
            self.sim.gains_array(self.space.base)   # base gains valid (Euler filter stable)
        except ValueError as exc:
            msg = str(exc)
            raise ValueError(msg if msg.startswith(("params", "bounds")) else f"gains: {msg}") from None
        self.weights = Weights(w_rmse=w_rmse, w_ci=w_ci, w_en=w_en)
        if j_fail is not None and not (isinstance(j_fail, (int, float)) and not isinstance(j_fail, bool)
                                       and math.isfinite(j_fail) and j_fail > 0):
            raise ValueError(f"j_fail must be None or finite and > 0, got {j_fail!r}")
        self.objective = Objective.for_config(self.sim, self.weights, j_fail)

        dim = self.space.dim
        self.action_space = spaces.Box(-1.0, 1.0, (dim,), np.float32)
        c = OBS_CLIP
        if mode == "episodic":
            low = [0.0] * 4 + [-1.0] * 9 + [0.0]
            high = [1.0] * 3 + [c] + [1.0] * 10
        else:
            low = [-c] * 9 + [-1.0] * (2 + dim) + [0.0] * 3
            high = [c] * 9 + [1.0] * (2 + dim) + [c] * 3
        self.observation_space = spaces.Box(np.array(low, np.float32), np.array(high, np.float32),
                                            dtype=np.float32)

        # constants of the per-step path
        self._table, self._base = self.space.table, self.space.base_array
        self._gain_rows = tuple((n, i) for i, n in enumerate(self.sim.spec.gain_names))
        self._dim = dim
        self._act_shape = (dim,)
        self._obs_shape = (1, self.observation_space.shape[0])
        self._n = self.sim.n_steps
        self._cfg = self.sim.cfg
        self._nom = self.sim.nom_vec
        self._ref = self.sim.ref_args()
        self._penalty = float(self.objective.penalty)
        arrays = self.sim.ref.arrays
        period = 2 * math.pi / float(np.min(arrays.fw)) if arrays.kind == KIND_FOURIER else arrays.period
        prm = np.zeros(NPARAM)
        prm[P_INV_SCALE:P_INV_SCALE + 12] = 1.0 / observation_scales(self.sim) if mode == "schedule" else 1.0
        prm[P_COEF:P_COEF + 9] = interval_cost_coefficients(self.objective, self.decision_steps)
        prm[P_CAP] = self._penalty / self._n
        prm[P_OMEGA] = 2 * math.pi / period
        prm[P_DT] = self.sim.dt
        self._params = prm
        head = np.zeros(4)
        if self.sim.ref.name in REFERENCE_KINDS:
            head[REFERENCE_KINDS.index(self.sim.ref.name)] = 1.0
        head[3] = min(period / 2.0, c)
        self._context_head = head
        self._draw_scale = self.sim.scenario.observation_scale()
        self._nominal_inputs = self.sim.episode_inputs(None) if self.sim.scenario.is_nominal else None
        self._no_rec = np.zeros((5, 0, 3))
        self._kernel = self.sim.kernel

        # episode (the snapshot and coordinate buffers are never handed out)
        self._u_buf = np.empty((1, dim))
        self._snap_buf = np.empty((1, SNAP))
        self._state = None
        self._rec = self._no_rec
        self._done = True

    # pickle stores a view as a copy: rebuild the (1, NSTATE) view of the state vector
    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k != "_st2"}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        if self._state is not None:
            self._st2 = self._state[None]

    # --- the action map ---------------------------------------------------------
    def action_to_gains(self, action):
        """Action coordinates -> the controller's gains object (clipped to [-1, 1])."""
        return self.space.to_gains(np.clip(np.asarray(action, dtype=float), -1.0, 1.0))

    def gains_to_action(self, gains) -> np.ndarray:
        """Gains (object, dict, file or (NGAIN, 3) array) -> action coordinates (float32, clipped)."""
        return self.space.from_gains(gains).astype(np.float32)

    def _before(self, actions: np.ndarray, states: np.ndarray, u=None, snap=None) -> tuple:
        """Actions (B, dim) -> gain arrays (B, NGAIN, 3), coordinates (B, dim), snapshot (B, SNAP)."""
        b = actions.shape[0]
        g = np.empty((b, NGAIN, 3))
        u = np.empty((b, self._dim)) if u is None else u
        snap = np.empty((b, SNAP)) if snap is None else snap
        if not before_segment(actions, self._table, self._base, states, LAYOUT, g, u, snap):
            raise ValueError("action must be finite")
        return g, u, snap

    def _after(self, states: np.ndarray, snap: np.ndarray, u: np.ndarray) -> tuple:
        """Schedule observation (B, obs), metrics + cost + status (B, MET) and the last status."""
        obs = np.empty((states.shape[0], self._obs_shape[1]), np.float32)
        met = np.empty((states.shape[0], MET))
        status = after_segment(states, LAYOUT, snap, u, self._params, self._n, obs, met)
        return obs, met, status

    def _info(self, met: np.ndarray, g: np.ndarray) -> dict:
        """The info every step carries, from a metrics row and a (NGAIN, 3) gain array."""
        return {"rmse_deg": met[0:3], "chattering_index": met[3:6], "control_energy": met[6:9],
                "gains": {name: g[row] for name, row in self._gain_rows}, "failed": False}

    # --- episode inputs (shared with the vector env) -------------------------------
    def _parse_options(self, options) -> tuple[int | None, np.ndarray]:
        options = {} if options is None else options
        if not isinstance(options, dict):
            raise ValueError(f"options must be a dict, got {type(options).__name__}")
        unknown = set(options) - {"scenario_seed", "gains"}
        if unknown:
            raise ValueError(f"options: unknown key(s) {sorted(unknown)} (valid: scenario_seed, gains)")
        seed = options.get("scenario_seed")
        if seed is not None and (not _is_int(seed) or seed < 0):
            raise ValueError(f"options['scenario_seed'] must be an integer >= 0, got {seed!r}")
        u0 = np.zeros(self._dim)
        if options.get("gains") is not None:
            if self.mode != "schedule":
                raise ValueError("options['gains'] sets the initial gains of mode='schedule' only")
            try:
                u0 = self.space.from_gains(options["gains"])
            except ValueError as exc:
                raise ValueError(f"options['gains']: {exc}") from None
        return (None if seed is None else int(seed)), u0

    def _episode(self, rng: np.random.Generator, scenario_seed: int | None) -> tuple:
        """(scenario_seed, state0, plant_vec, exo, noise, draw) of a new episode."""
        if scenario_seed is None:
            scenario_seed = int(rng.integers(2**63))
        if self._nominal_inputs is not None:    # nothing is drawn: reuse the inputs
            st, pv, exo, noise, draw = self._nominal_inputs
            return scenario_seed, st.copy(), pv, exo, noise, draw
        return (scenario_seed, *self.sim.episode_inputs(scenario_seed))

    def _context_obs(self, draw) -> np.ndarray:
        obs = np.zeros(14)
        obs[:4] = self._context_head
        if self.sim.scenario.observable:
            obs[4:] = draw.observation / self._draw_scale
        sp = self.observation_space
        return np.clip(obs.astype(np.float32), sp.low, sp.high)

    def _reset_obs(self, states: np.ndarray, u0: np.ndarray, draws) -> tuple:
        """Observations (B, obs), metrics (B, MET) and gains (B, NGAIN, 3) at t = 0."""
        g, u, snap = self._before(u0, states)
        if self.mode == "episodic":
            return np.stack([self._context_obs(d) for d in draws]), np.zeros((len(draws), MET)), g
        obs, met, _ = self._after(states, snap, u)
        return obs, met, g

    # --- Gymnasium API ----------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        sseed, u0 = self._parse_options(options)
        sseed, st, pv, exo, noise, draw = self._episode(self.np_random, sseed)
        self._state, self._st2, self._plant, self._draw = st, st[None], pv, draw
        n = self._n if self.render_mode is not None else 0
        self._rec = np.zeros((5, n, 3)) if n else self._no_rec
        self._tail = (exo, noise, self._ref, self._rec)
        self._done = False
        obs, met, g = self._reset_obs(self._st2, u0[None], [draw])
        self._context = obs[0]
        info = self._info(met[0], g[0])
        info["scenario_seed"] = sseed
        return obs[0].copy(), info

    def step(self, action):
        if self._done:
            raise ResetNeeded("call reset() before step(): the episode has ended")
        a = np.asarray(action)
        if a.shape != self._act_shape:
            if a.size != self._dim:
                raise ValueError(f"action must have {self._dim} entries "
                                 f"({', '.join(self.space.labels)}), got shape {a.shape}")
            a = a.reshape(self._act_shape)
        st = self._state
        g, u, snap = self._before(a[None], self._st2, self._u_buf, self._snap_buf)
        g0 = g[0]
        if self.mode == "episodic":
            self._kernel.run_segment(st, self._n, self._cfg, g0, self._plant, self._nom, *self._tail)
            self._done = True
            return (self._context.copy(), *self._episode_end(st, g0, None))
        # schedule: one decision interval
        self._kernel.run_segment(st, min(int(st[_S_K]) + self.decision_steps, self._n), self._cfg, g0,
                                 self._plant, self._nom, *self._tail)
        obs, met, status = self._after(self._st2, snap, u)
        m = met[0]
        info = self._info(m, g0)
        if status == RUNNING:
            return obs[0], -float(m[9]), False, False, info
        self._done = True
        if status == FAILED:
            _, terminated, truncated, info = self._episode_end(st, g0, info)
            return obs[0], -self._penalty, terminated, truncated, info
        info["J"] = float(self.objective.value(from_states(st, self.sim.dt)))
        return obs[0], -float(m[9]), False, True, info

    def _episode_end(self, st, g, info: dict | None) -> tuple:
        """(reward, terminated, truncated, info) of an ended episode, from its metrics.

        ``info`` is the schedule step's (kept) or None (episodic: built here).
        """
        m = from_states(st, self.sim.dt)
        j = float(self.objective.value(m))
        if info is None:
            info = {"rmse_deg": m.rmse_deg, "chattering_index": m.chattering_index,
                    "control_energy": m.control_energy,
                    "gains": {name: g[row] for name, row in self._gain_rows}, "failed": False}
        info["J"] = j
        if m.failed:
            info["failed"] = True
            info["fail_reason"] = m.fail_reason
            info["fail_time"] = float(m.fail_time)
        return -j, True, False, info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() needs render_mode='rgb_array' (e.g. gymnasium.make("
                            "'exo_gym:ExoLeg-v0', render_mode='rgb_array'))")
            return None
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        k = 0 if self._state is None else min(int(self._state[kn.S_K]), self._n)
        rec_q, _, rec_qd, rec_tau, _ = self._rec if self._rec[0].shape[0] else (np.zeros((0, 3)),) * 5
        k = min(k, rec_q.shape[0])
        t = np.arange(k) * self.sim.dt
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
        ax_q.set_xlim(0.0, self.sim.duration)
        ax_q.legend(loc="upper right", fontsize="small")
        ax_q.set_title(f"{self.sim.controller}, {self.mode}, t = {k * self.sim.dt:.2f} s")
        fig.tight_layout()
        canvas.draw()
        return np.asarray(canvas.buffer_rgba())[:, :, :3].copy()
