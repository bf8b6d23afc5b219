"""Python API of the simulator: settings, single episodes and parallel batches.

:class:`SimConfig` turns user-facing settings into the arrays the compiled
kernel (:mod:`exo_gym.sim.kernel`) reads; :func:`simulate` runs one episode and
:func:`simulate_batch` many (gain sets x seeds) in one parallel kernel call.
The Gymnasium environment and the tuners build on the same class.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from exo_gym import fields as fl
from exo_gym.control.gains import Gains
from exo_gym.control.registry import get_controller, make_gains, method_code
from exo_gym.physics.model import NPAR, LegModel, LegParams, gravity_terms, pack
from exo_gym.physics.reference import Reference, make_reference
from exo_gym.sim import limits
from exo_gym.sim.backend import current_backend
from exo_gym.sim.compiled import kernel_for
from exo_gym.sim.metrics import Metrics, from_states, highpass_sos
from exo_gym.sim.scenario import EpisodeDraw, get_scenario

#: Largest |initial q - q_d(0)| per joint, deg (a quarter turn: no leg starts further off).
MAX_OFFSET_DEG = 90.0

__all__ = ["SimConfig", "SimResult", "BatchResult", "simulate", "simulate_batch"]

_EMPTY3 = np.zeros((0, 3))


def _params(x, name: str) -> LegParams | None:
    if x is None:
        return None
    if isinstance(x, LegModel):
        return x.params
    if isinstance(x, LegParams):
        return x
    if isinstance(x, dict):
        return LegParams(**x)
    raise ValueError(f"{name} must be a LegParams, a LegModel or a dict, got {type(x).__name__}")


#: Control periods a gait cycle must span at least: the reference's first harmonic sampled 20
#: times a cycle (faster references, e.g. a gait period of 1e-320 s, blow up at the first step).
MIN_CYCLE_STEPS = 20


@dataclass
class SimConfig:
    """Everything about an episode except the gains and the seed.

    Parameters
    ----------
    controller : {"smc", "stsmc", "smc_irc"}
    reference : {"fourier", "sine"}, a shipped gait name (``winter``, ``schwartz:free``, ...), a CSV path
        or a :class:`~exo_gym.physics.reference.Reference`
    duration : float
        Simulated time (s); default 10 s (N = 5000 steps of 2 ms).
    dt : float
        Control period Ts (s); the torque is held between samples.
    substeps : int
        RK4 steps of the plant per control period.
    gait_period : float
        Seconds per gait cycle of the Fourier reference, a CSV phase table and the Schwartz gaits
        (the other shipped gaits keep their own stride time).
    irc_method : {"zoh", "euler"}
        Discretisation of the IRC filter (exact zero-order hold by default).
    scenario : Scenario, preset name or JSON path
        Disturbances (default ``nominal``: none).
    plant, nominal : LegParams or LegModel, optional
        Plant parameters before the scenario's draws, and the controller's
        model.  Both default to Table 1; ``nominal`` defaults to ``plant``.
    convention : {"paper", "anatomical"}
    initial_offset_deg : float or 3 floats
        Initial q minus q_d(0), deg; finite and within +-:data:`MAX_OFFSET_DEG` (90: a quarter
        turn).  A start beyond the scenario's ``error_bound_deg`` (30 by default) is a failed
        episode at t = 0.
    hf_cutoff_hz : float
        Cut-off of the high-frequency torque share metric.
    """

    controller: str = "smc_irc"
    reference: object = "fourier"
    duration: float = 10.0
    dt: float = 0.002
    substeps: int = 4
    gait_period: float = 2.0
    irc_method: str = "zoh"
    scenario: object = "nominal"
    plant: object = None
    nominal: object = None
    convention: str = "paper"
    initial_offset_deg: object = 0.0
    hf_cutoff_hz: float = 25.0
    _cache: OrderedDict = field(default_factory=OrderedDict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.spec = get_controller(self.controller)
        for name in ("duration", "dt", "gait_period", "hf_cutoff_hz"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if not isinstance(self.substeps, (int, np.integer)) or isinstance(self.substeps, bool) \
                or self.substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {self.substeps!r}")
        method_code(self.irc_method)
        ratio = self.duration / self.dt
        if not math.isfinite(ratio) or ratio >= limits.MAX_EXACT_INT:
            raise ValueError(f"duration / dt = {ratio:.4g} control steps is beyond what the kernel can "
                             "count (2**53)")
        self.n_steps = int(round(ratio))
        if self.n_steps < 2:
            raise ValueError("duration must cover at least 2 control steps")
        if self.gait_period < MIN_CYCLE_STEPS * self.dt:   # a cycle the controller cannot follow
            raise ValueError(f"gait_period must be at least {MIN_CYCLE_STEPS} control periods "
                             f"({MIN_CYCLE_STEPS} x dt = {MIN_CYCLE_STEPS * self.dt:g} s), "
                             f"got {self.gait_period!r}")
        limits.check_steps(self.n_steps, int(self.substeps))
        self.substeps = int(self.substeps)
        self.scenario = get_scenario(self.scenario)
        self.scenario.check_size(self.n_steps, self.dt)
        self.plant_params = _params(self.plant, "plant") or LegParams()
        self.nominal_params = _params(self.nominal, "nominal") or self.plant_params
        self.ref: Reference = make_reference(self.reference, gait_period=self.gait_period)
        self.ref.check_duration(self.duration)     # a non-periodic time series covers its span only
        off = np.broadcast_to(np.asarray(self.initial_offset_deg, dtype=float), (3,))
        if not np.all(np.isfinite(off)) or np.any(np.abs(off) > MAX_OFFSET_DEG):
            raise ValueError(f"initial_offset_deg must be finite and within +-{MAX_OFFSET_DEG:g} deg, "
                             f"got {off.tolist()}")
        self.offset = np.radians(off)
        self.nom_vec = pack(self.nominal_params, self.convention)
        self.cfg = self._build_cfg()

    def __getstate__(self) -> dict:
        # a config shipped to a Ray worker rebuilds its own draws: send the settings, not the cache
        state = self.__dict__.copy()
        state["_cache"] = OrderedDict()
        # numba functions pickle by value and arrive as objects kernel_for cannot find: by name
        try:
            if get_controller(self.controller) is self.spec:
                state["spec"] = None
        except ValueError:
            pass
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        if self.spec is None:
            self.spec = get_controller(self.controller)

    # --- arrays for the kernel ------------------------------------------------
    def _build_cfg(self) -> np.ndarray:
        dt = self.dt
        c = np.zeros(fl.NCFG)
        # the scenario's channels fill their own slots (exo_gym.sim.scenario.Scenario.kernel_cfg)
        for name, value in self.scenario.kernel_cfg(dt, self.substeps).items():
            c[fl.cfg_slice(name)] = value
        c[fl.C_METHOD] = method_code(self.irc_method)
        c[fl.C_TS] = dt
        c[fl.C_SUBSTEPS] = self.substeps
        one_s = int(round(1.0 / dt))
        c[fl.C_HF_START] = one_s if self.n_steps > one_s else 0
        c[fl.C_LAST_START] = max(0, self.n_steps - one_s)
        sos = highpass_sos(self.hf_cutoff_hz, dt)
        for i in range(2):
            c[fl.C_SOS + 6 * i:fl.C_SOS + 6 * i + 6] = sos[i]
        return c

    def ref_args(self) -> tuple:
        """The reference's arrays as the kernel's ``ref`` argument."""
        return self.ref.kernel_args()

    @property
    def kernel(self):
        """The compiled kernel module of this controller (:func:`exo_gym.sim.compiled.kernel_for`)."""
        return kernel_for(self.spec)

    @staticmethod
    def batch_arguments(gains_arrays, seeds) -> tuple[np.ndarray, list]:
        """A batch's gain arrays as the kernel takes them (contiguous, writeable float64: numba
        compiles a second kernel for read-only arrays) and its seeds as a list, one per gain set."""
        garr = np.ascontiguousarray(gains_arrays, dtype=float)
        if not garr.flags.writeable:
            garr = garr.copy()
        seeds = list(seeds) if seeds is not None else [None] * garr.shape[0]
        if len(seeds) != garr.shape[0]:
            raise ValueError("seeds must have one entry per gain set")
        return garr, seeds

    def batch_inputs(self, seeds) -> tuple:
        """The per-episode kernel's batch arguments for scenario seeds ``seeds``:
        ``(states, plant, nom, exo, noise, draws)``, leading axis the episode."""
        b = len(seeds)
        states = np.empty((b, fl.NSTATE))
        plant = np.empty((b, NPAR))
        draws = []
        has_exo = self.scenario.has_muscle or self.scenario.has_spasms
        has_noise = any(self.scenario.noise_std_deg)
        exo = np.zeros((b, self.n_steps if has_exo else 0, 3))
        noise = np.zeros((b, self.n_steps if has_noise else 0, 3))
        for i, s in enumerate(seeds):
            st, pv, ex, nz, d = self.episode_inputs(s)
            states[i], plant[i] = st, pv
            if has_exo:
                exo[i] = ex
            if has_noise:
                noise[i] = nz
            draws.append(d)
        nom = np.broadcast_to(self.nom_vec, (b, NPAR)).copy()
        return states, plant, nom, exo, noise, draws

    def gains_array(self, gains=None, **overrides) -> tuple[Gains, np.ndarray]:
        """Validated gains object and its (NGAIN, 3) kernel array."""
        g = make_gains(self.controller, gains, **overrides)
        self.spec.validate(g, self.dt, self.irc_method)
        return g, g.to_array()

    def draw(self, seed) -> EpisodeDraw:
        """The scenario's draw for ``seed`` (cached: tuners reuse seeds)."""
        if self.scenario.is_nominal:
            return EpisodeDraw(self.plant_params, None, None,
                               np.zeros(sum(g.width for g in self.scenario.observed_draws())))
        key = None if seed is None else int(seed)
        if key is not None and key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        d = self.scenario.draw(seed, self.plant_params, self.n_steps, self.dt)
        if key is not None:
            self._cache[key] = d
            # at most 64 draws and 256 MB (a 10 s realistic draw is ~0.24 MB; a long one is not)
            keep = max(1, min(64, (256 << 20) // max(1, self.episode_bytes())))
            while len(self._cache) > keep:
                self._cache.popitem(last=False)
        return d

    def initial_state(self, plant_vec: np.ndarray) -> np.ndarray:
        """Kernel state at t = 0: on the reference plus the initial offset."""
        qd, dqd, _ = self.ref.evaluate(0.0)
        q0 = qd[0] + self.offset
        dq0 = dqd[0]
        st = np.zeros(fl.NSTATE)
        st[fl.S_X:fl.S_X + 3] = q0
        st[fl.S_X + 3:fl.S_X + 6] = dq0
        grav = np.array(gravity_terms(plant_vec, q0[0], q0[1], q0[2]))
        st[fl.S_X + 6:fl.S_X + 9] = grav           # actuator starts holding gravity
        kt = self.cfg[fl.C_KT:fl.C_KT + 3]
        pre = np.divide(grav, kt, out=np.zeros(3), where=kt > 0)
        if self.scenario.flexible:                   # backlash gap closed on the loaded side
            pre += np.sign(grav) * self.cfg[fl.C_BACKLASH:fl.C_BACKLASH + 3]
        st[fl.S_X + 9:fl.S_X + 12] = q0 + pre       # spring preloaded against gravity
        st[fl.S_X + 12:fl.S_X + 15] = dq0
        st[fl.S_QM_PREV:fl.S_QM_PREV + 3] = q0
        st[fl.S_DQ_EST:fl.S_DQ_EST + 3] = dq0
        st[fl.A_SMIN:fl.A_SMIN + 3] = np.inf
        st[fl.A_SMAX:fl.A_SMAX + 3] = -np.inf
        return st

    def episode_inputs(self, seed) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, EpisodeDraw]:
        """(state0, plant_vec, exo, noise, draw) for one seed."""
        d = self.draw(seed)
        pv = pack(d.plant, self.convention)
        exo = _EMPTY3 if d.exo is None else d.exo
        noise = _EMPTY3 if d.noise is None else d.noise
        st = self.initial_state(pv)
        for name, value in d.state.items():     # what a scenario channel draws per episode
            st[fl.state_slice(name)] = value
        return st, pv, exo, noise, d

    def settings(self) -> dict:
        return {"controller": self.controller, "reference": self.ref.describe(),
                "duration": self.duration, "dt": self.dt, "substeps": self.substeps,
                "gait_period": self.gait_period, "irc_method": self.irc_method,
                "scenario": self.scenario.name, "convention": self.convention,
                "initial_offset_deg": np.degrees(self.offset).tolist(),
                "hf_cutoff_hz": self.hf_cutoff_hz}

    # --- size checks and chunked kernel calls ----------------------------------------
    def episode_bytes(self, record: bool = False, rows: int = len(fl.REC_FIELDS)) -> int:
        """Bytes of the arrays one episode allocates (the scenario's draws and the recording)."""
        sc = self.scenario
        per_step = 0
        if sc.has_muscle or sc.has_spasms:
            per_step += 2        # the draw and the kernel's copy
        if any(sc.noise_std_deg):
            per_step += 2
        if record:
            per_step += rows
        return 3 * 8 * self.n_steps * per_step + 8 * (fl.NSTATE + NPAR)

    def check_size(self, episodes: int, record: bool = False, rows: int = len(fl.REC_FIELDS),
                   what: str = "the run") -> None:
        """Refuse, before any work, ``episodes`` episodes over the documented limits
        (:mod:`exo_gym.sim.limits`): their RK4 steps and their arrays."""
        limits.check_work(episodes, self.n_steps, self.substeps, what)
        limits.check_memory(episodes * self.episode_bytes(record, rows), what)

    def chunk_steps(self, batch: int) -> int:
        """Control steps per kernel call for ``batch`` episodes run together: about
        :data:`~exo_gym.sim.limits.KERNEL_CHUNK_RK4` RK4 steps per core, so that Ctrl-C takes
        effect between calls (the compiled kernel does not see it).  Resumed calls are
        bit-identical to one call."""
        import numba

        per_step = max(1, batch * self.substeps // max(1, numba.get_num_threads()))
        return max(1, limits.KERNEL_CHUNK_RK4 // per_step)

    def chunk_stops(self, batch: int) -> list[int]:
        """Stop steps of successive kernel calls over a whole episode (:meth:`chunk_steps` apart).
        A 10 s episode is one call."""
        step = self.chunk_steps(batch)
        return [min(k, self.n_steps) for k in range(step, self.n_steps + step, step)]

    # --- running ------------------------------------------------------------------
    def run(self, gains=None, seed=None, record: bool = True) -> SimResult:
        """One episode."""
        g, garr = self.gains_array(gains)
        self.check_size(1, record=record, rows=len(fl.REC_FIELDS))
        st, pv, exo, noise, d = self.episode_inputs(seed)
        n = self.n_steps if record else 0
        rec = np.zeros((len(fl.REC_FIELDS), n, 3))
        kn, args = self.kernel, (self.cfg, garr, pv, self.nom_vec, exo, noise, self.ref_args(), rec)
        for k_stop in self.chunk_stops(1):
            kn.run_segment(st, k_stop, *args)
            if st[fl.S_FAIL] != 0.0:
                break
        m = from_states(st, self.dt, self.cfg)
        res = SimResult(metrics=m, gains=g, settings=self.settings(), seed=seed, draw=d)
        if record:
            k = m.steps if not m.failed else int(st[fl.S_K])
            k = int(k)
            res.t = np.arange(k) * self.dt
            res.q, res.dq, res.q_d, res.tau, res.s, res.q_meas, res.dq_meas = (r[:k] for r in rec)
        return res

    def run_batch(self, gains_arrays: np.ndarray, seeds, record: bool = False) -> BatchResult:
        """Episodes ``i`` with gains ``gains_arrays[i]`` (B, NGAIN, 3) and seed ``seeds[i]``.

        Gains are not validated here (tuners pass arrays inside their bounds);
        use :meth:`gains_array` first for user input.  Inside
        :func:`exo_gym.sim.backend.use_backend` with a remote backend, an unrecorded batch runs
        there (same numbers, in order; ``draws`` is then empty).
        """
        garr, seeds = self.batch_arguments(gains_arrays, seeds)
        b = garr.shape[0]
        be = current_backend()
        if be is not None and be.remote and not record:
            # the arrays are allocated block by block on the workers, which check their size there
            limits.check_work(b, self.n_steps, self.substeps, "the run")
            return BatchResult(metrics=be.run_batch(self, garr, seeds), seeds=seeds, gains=garr, draws=[])
        self.check_size(b, record=record, rows=5)
        states, plant, nom, exo, noise, draws = self.batch_inputs(seeds)
        n = self.n_steps if record else 0
        rec = np.zeros((b, 5, n, 3))
        kn, args = self.kernel, (self.cfg, garr, plant, nom, exo, noise, self.ref_args(), rec)
        for k_stop in self.chunk_stops(b):
            kn.run_batch(states, k_stop, *args)
            if np.all(states[:, fl.S_FAIL] != 0.0):
                break
        out = BatchResult(metrics=from_states(states, self.dt, self.cfg), seeds=seeds,
                          gains=garr, draws=draws)
        if record:
            out.q, out.dq, out.q_d, out.tau, out.s = (rec[:, i] for i in range(5))
        return out


@dataclass
class SimResult:
    """One episode: metrics, gains, settings and (if recorded) the signals.

    Signals are arrays of shape (steps, 3) sampled at the control instants
    ``t``; ``tau`` is the commanded (limited) torque; ``q_meas`` and ``dq_meas`` are
    what the controller measured (equal to ``q``, ``dq`` without a sensor channel).
    """

    metrics: Metrics
    gains: Gains
    settings: dict
    seed: object = None
    draw: EpisodeDraw | None = None
    t: np.ndarray | None = None
    q: np.ndarray | None = None
    dq: np.ndarray | None = None
    q_d: np.ndarray | None = None
    tau: np.ndarray | None = None
    s: np.ndarray | None = None
    q_meas: np.ndarray | None = None
    dq_meas: np.ndarray | None = None

    @property
    def failed(self) -> bool:
        return bool(self.metrics.failed)

    def to_dict(self) -> dict:
        """JSON form: the metrics of the CLI's ``simulate --json``."""
        m = self.metrics
        return {"rmse_deg": m.rmse_deg.tolist(), "chattering_index": m.chattering_index.tolist(),
                "control_energy": m.control_energy.tolist(), "ci_per_s": m.ci_per_s.tolist(),
                "hf_share": m.hf_share.tolist(), "s_p2p": m.s_p2p.tolist(),
                "failed": bool(m.failed), "fail_reason": m.fail_reason,
                "fail_time": None if not m.failed else float(m.fail_time),
                "gains": self.gains.to_dict(), "settings": {**self.settings, "seed": self.seed}}


@dataclass
class BatchResult:
    """Metrics of a batch (arrays with a leading batch axis)."""

    metrics: Metrics
    seeds: list
    gains: np.ndarray
    draws: list
    q: np.ndarray | None = None
    dq: np.ndarray | None = None
    q_d: np.ndarray | None = None
    tau: np.ndarray | None = None
    s: np.ndarray | None = None


def simulate(controller: str = "smc_irc", reference="fourier", duration: float = 10.0,
             dt: float = 0.002, substeps: int = 4, gait_period: float = 2.0, gains=None,
             plant=None, nominal=None, scenario="nominal", seed=None, irc_method: str = "zoh",
             initial_offset_deg=0.0, convention: str = "paper", hf_cutoff_hz: float = 25.0,
             record: bool = True, **gain_overrides) -> SimResult:
    """Simulate one closed-loop episode.

    Parameters are those of :class:`SimConfig`, plus ``gains`` (a gains
    object, a dict with keys ``lam, K, phi, k1, k2, wn, zeta``, or a tuning
    result JSON path; Table 3 by default), single-gain keyword overrides
    (``lam=...``), ``seed`` for the scenario's draws and ``record`` (keep the
    signals, or metrics only).

    Examples
    --------
    >>> r = simulate("smc_irc", duration=2.0)
    >>> r.metrics.rmse_deg.shape
    (3,)
    """
    cfg = SimConfig(controller=controller, reference=reference, duration=duration, dt=dt,
                    substeps=substeps, gait_period=gait_period, irc_method=irc_method,
                    scenario=scenario, plant=plant, nominal=nominal, convention=convention,
                    initial_offset_deg=initial_offset_deg, hf_cutoff_hz=hf_cutoff_hz)
    if gain_overrides:
        names = set(get_controller(controller).gain_names)
        unknown = set(gain_overrides) - names
        if unknown:
            raise TypeError(f"unexpected argument(s) {sorted(unknown)} "
                            f"(gains of {controller}: {sorted(names)})")
        gains = make_gains(controller, gains, **gain_overrides)
    return cfg.run(gains, seed=seed, record=record)


def simulate_batch(gains_list, seeds=None, controller: str = "smc_irc", **config) -> BatchResult:
    """Simulate several gain sets (and/or seeds) in one parallel kernel call.

    ``gains_list`` is a sequence of gains objects or dicts (validated) or an
    array of shape (B, NGAIN, 3); ``seeds`` one seed per entry (or ``None``).
    Remaining keywords go to :class:`SimConfig`.
    """
    cfg = SimConfig(controller=controller, **config)
    if isinstance(gains_list, np.ndarray) and gains_list.ndim == 3:
        arr = gains_list
    else:
        arr = np.stack([cfg.gains_array(g)[1] for g in gains_list])
    if seeds is None:
        seeds = [None] * arr.shape[0]
    return cfg.run_batch(arr, seeds)
