"""Uncertainty and disturbances of the paper's Table 2, as seeded scenarios.

The paper's lumped disturbance is ``d = (d_nom - d(q, dq)) + d_HRI + d_unmodel``.
A :class:`Scenario` switches each term on and sizes it:

Model mismatch (d_nom - d)
    The controller keeps the nominal model; the plant's masses, inertias and
    centre-of-mass distances are drawn per episode (uniform, +-``mass_range``
    etc.), an unknown payload is added at the foot or shank, and the plant has
    viscous and Coulomb friction the nominal model does not know.
Human-robot interaction (d_HRI)
    * Passive visco-elastic joint torque of the wearer,
      ``-k (q - q_rest) - b dq``.  Orders of magnitude from Riener & Edrich,
      "Identification of passive elastic joint moments in the lower
      extremities", J. Biomech. 32 (1999) 539-544 (a few Nm/rad near the
      middle of the range of motion, rising steeply at its ends), and from
      Amankwah, Triolo & Kirsch, "Effects of spinal cord injury on lower-limb
      passive joint moments revealed through a nonlinear viscoelastic model",
      J. Rehabil. Res. Dev. 41 (2004) 15-32 (damping of the order of
      0.1-1 Nm s/rad).
    * Active muscle torque: first-order band-limited Gaussian noise with a set
      RMS and bandwidth (RMS 2 Nm gives peaks of 5-7 Nm, the paper's 5-10 Nm).
    * Spasms: half-sine torque pulses at Poisson times, per joint.
    * Joint limits (``joint_limits``): the wearer's anatomical range of motion as a stiff,
      damped end stop beyond each joint's limits, a metric of the time and the peak beyond
      them (``rom_time_s``, ``rom_peak_deg``) and a failure (code 4) beyond them by more than
      ``rom_margin_deg``; limits drawn per episode within ``+-rom_spread_deg``.
Unmodelled dynamics (d_unmodel)
    Encoder quantisation and Gaussian noise on q, with velocity then estimated
    by a finite difference and a first-order filter; a one-sample computation
    delay; actuator torque limits; first-order actuator lag; a torque dead
    band (rigid transmission) or gear backlash (flexible transmission); and an
    optional spring-damper transmission per joint whose locked-link resonance
    ``sqrt(k_t / J_m)`` is set by ``resonance_hz``.

Presets: ``nominal`` (the paper's case: nothing on), ``realistic`` (mismatch,
HRI, sensor noise, delay, actuator limits and lag) and ``stress`` (larger
mismatch, spasms, flexible joints with backlash); the comment above
:data:`PRESETS` gives their values and sources.

Every random draw of an episode comes from ``numpy.random.default_rng(seed)``
(children spawned from it, one per channel, so switching one channel on does
not change another's realisation): the same seed gives the same episode.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields, replace
from functools import cached_property
from pathlib import Path

import numpy as np

from exo_gym import _libm as libm
from exo_gym.physics.plant import transmission_params

__all__ = ["Scenario", "PRESETS", "get_scenario", "EpisodeDraw", "ObservedDraw", "transmission_params"]

_VEC_FIELDS = ("plant_viscous", "plant_coulomb", "hri_stiffness", "hri_damping", "hri_rest_deg",
               "muscle_rms", "spasm_amplitude", "noise_std_deg", "torque_limit",
               "actuator_bandwidth_hz", "torque_deadband", "backlash_deg", "resonance_hz",
               "motor_inertia", "rom_lower_deg", "rom_upper_deg", "rom_stiffness", "rom_damping")


_FLOAT_FIELDS = ("mass_range", "inertia_range", "com_range", "payload_max", "muscle_bandwidth_hz",
                 "spasm_rate_hz", "spasm_duration_s", "velocity_cutoff_hz", "transmission_damping",
                 "error_bound_deg", "saturation_time_s", "rom_margin_deg", "rom_spread_deg")
_INT_FIELDS = ("payload_link", "encoder_counts")
MAX_ENCODER_COUNTS = 2**32
"""Encoder counts per revolution at most: a 32-bit encoder, finer than any made (a validity bound,
not a limit: 2 pi / counts is the kernel's quantisation step)."""
_BOOL_FIELDS = ("delay", "flexible", "observable", "joint_limits")


def _v3(x) -> tuple:
    items = x if isinstance(x, (list, tuple, np.ndarray)) else [x]
    # a boolean or a string is not a number here (True would run as 1, "1" as 1.0)
    if any(isinstance(v, (bool, np.bool_, str, bytes)) for v in np.ravel(np.asarray(items, dtype=object))):
        raise ValueError("not a number")
    return tuple(float(v) for v in np.broadcast_to(np.asarray(x, dtype=float), (3,)))


def _scalar(name: str, value, kind):
    """``value`` as ``kind`` (JSON gives 3.0 for 3, never a bool for a number), or ValueError."""
    bad = ValueError(f"scenario.{name} must be {'a boolean' if kind is bool else 'a number'}, "
                     f"got {value!r}")
    if kind is bool:
        if not isinstance(value, (bool, np.bool_)):
            raise bad
        return bool(value)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise bad
    if kind is int:
        if not (math.isfinite(value) and float(value).is_integer()):
            raise ValueError(f"scenario.{name} must be an integer, got {value!r}")
        return int(value)
    return float(value)


@dataclass(frozen=True)
class Scenario:
    """A configurable, serialisable disturbance scenario.  All fields off by default.

    Per-joint fields take a scalar or 3 values (hip, knee, ankle).
    """

    name: str = "custom"
    # --- model mismatch -------------------------------------------------
    mass_range: float = 0.0          #: relative half-width of the uniform mass draw
    inertia_range: float = 0.0       #: relative half-width for I1..I3
    com_range: float = 0.0           #: relative half-width for lc1..lc3
    payload_max: float = 0.0         #: payload mass drawn uniform in [0, payload_max] (kg)
    payload_link: int = 3            #: 3: at the foot's far end; 2: at the shank's
    plant_viscous: tuple = (0.0, 0.0, 0.0)   #: plant viscous friction (Nm s/rad)
    plant_coulomb: tuple = (0.0, 0.0, 0.0)   #: plant Coulomb friction (Nm)
    # --- human-robot interaction ---------------------------------------
    hri_stiffness: tuple = (0.0, 0.0, 0.0)   #: passive joint stiffness (Nm/rad)
    hri_damping: tuple = (0.0, 0.0, 0.0)     #: passive joint damping (Nm s/rad)
    hri_rest_deg: tuple = (9.092, 9.092, 9.092)  #: rest angle of the passive torque
    muscle_rms: tuple = (0.0, 0.0, 0.0)      #: active muscle torque RMS (Nm)
    muscle_bandwidth_hz: float = 2.0         #: its bandwidth (first-order, Hz)
    spasm_rate_hz: float = 0.0               #: spasm events per second per joint
    spasm_amplitude: tuple = (10.0, 10.0, 5.0)   #: peak spasm torque (Nm); drawn in [0.5, 1] x
    spasm_duration_s: float = 0.3
    # the wearer's range of motion: end stops beyond the joint limits (the comment above
    # PRESETS gives the defaults' sources and their sign convention)
    joint_limits: bool = False               #: end stops at the wearer's joint limits
    rom_lower_deg: tuple = (-30.0, -10.0, -20.0)   #: hip extension, knee hyperextension, dorsiflexion
    rom_upper_deg: tuple = (120.0, 135.0, 50.0)    #: hip and knee flexion, plantarflexion
    rom_stiffness: tuple = (200.0, 200.0, 100.0)   #: end-stop stiffness beyond a limit (Nm/rad)
    rom_damping: tuple = (1.0, 1.0, 0.5)           #: end-stop damping beyond a limit (Nm s/rad)
    rom_margin_deg: float = 5.0              #: beyond a limit by more than this fails the episode
    rom_spread_deg: float = 0.0              #: per-episode wearer's limits: each drawn +- this
    # --- unmodelled dynamics --------------------------------------------
    noise_std_deg: tuple = (0.0, 0.0, 0.0)   #: Gaussian encoder noise (deg)
    encoder_counts: int = 0                  #: counts per revolution, 0 = no quantisation
    velocity_cutoff_hz: float = 50.0         #: velocity estimate filter cut-off
    delay: bool = False                      #: one-sample computation delay
    torque_limit: tuple = (math.inf, math.inf, math.inf)   #: actuator limit (Nm)
    actuator_bandwidth_hz: tuple = (0.0, 0.0, 0.0)  #: first-order actuator lag, 0 = ideal
    torque_deadband: tuple = (0.0, 0.0, 0.0)  #: rigid transmission dead band (Nm)
    flexible: bool = False                   #: spring-damper transmission
    resonance_hz: tuple = (12.0, 12.0, 12.0)  #: locked-link resonance sqrt(k_t / J_m)
    transmission_damping: float = 0.05       #: damping ratio of that resonance
    motor_inertia: tuple = (0.02, 0.02, 0.01)  #: reflected motor inertia (kg m^2)
    backlash_deg: tuple = (0.0, 0.0, 0.0)     #: half-gap of gear backlash (flexible only)
    # --- failure criteria -------------------------------------------------
    error_bound_deg: float = 30.0            #: |e| above this fails the episode
    saturation_time_s: float = 0.25          #: torque beyond its limit longer than this fails
    # --- environment ------------------------------------------------------
    observable: bool = True                  #: env observation shows the drawn parameters

    def __post_init__(self) -> None:
        if not isinstance(self.name, str):
            raise ValueError(f"scenario.name must be a string, got {self.name!r}")
        for names, kind in ((_FLOAT_FIELDS, float), (_INT_FIELDS, int), (_BOOL_FIELDS, bool)):
            for name in names:
                object.__setattr__(self, name, _scalar(name, getattr(self, name), kind))
        for name in _VEC_FIELDS:
            try:
                object.__setattr__(self, name, _v3(getattr(self, name)))
            except (TypeError, ValueError):
                raise ValueError(f"scenario.{name} must be a number or 3 numbers, "
                                 f"got {getattr(self, name)!r}") from None
        self._validate()

    def _validate(self) -> None:
        def check(name, ok, what):
            if not ok:
                raise ValueError(f"scenario.{name} must be {what}, got {getattr(self, name)!r}")

        for name in ("mass_range", "inertia_range", "com_range"):
            v = getattr(self, name)
            check(name, math.isfinite(v) and 0 <= v < 1, "in [0, 1)")
        check("payload_max", math.isfinite(self.payload_max) and self.payload_max >= 0, "finite and >= 0")
        check("payload_link", self.payload_link in (2, 3), "2 (shank) or 3 (foot)")
        for name in ("plant_viscous", "plant_coulomb", "hri_stiffness", "hri_damping", "muscle_rms",
                     "spasm_amplitude", "noise_std_deg", "torque_deadband", "backlash_deg",
                     "actuator_bandwidth_hz"):
            a = np.array(getattr(self, name))
            check(name, np.all(np.isfinite(a)) and np.all(a >= 0), "finite and >= 0 per joint")
        check("hri_rest_deg", np.all(np.isfinite(self.hri_rest_deg)), "finite")
        for name in ("resonance_hz", "motor_inertia"):
            a = np.array(getattr(self, name))
            check(name, np.all(np.isfinite(a)) and np.all(a > 0), "finite and > 0 per joint")
        a = np.array(self.torque_limit)
        check("torque_limit", np.all(a > 0) and not np.any(np.isnan(a)), "> 0 per joint (inf = none)")
        for name in ("muscle_bandwidth_hz", "spasm_duration_s", "velocity_cutoff_hz",
                     "error_bound_deg", "saturation_time_s"):
            v = getattr(self, name)
            check(name, math.isfinite(v) and v > 0, "finite and > 0")
        check("spasm_rate_hz", math.isfinite(self.spasm_rate_hz) and self.spasm_rate_hz >= 0,
              "finite and >= 0")
        check("transmission_damping", math.isfinite(self.transmission_damping)
              and self.transmission_damping >= 0, "finite and >= 0")
        check("encoder_counts", isinstance(self.encoder_counts, (int, np.integer))
              and 0 <= self.encoder_counts <= MAX_ENCODER_COUNTS,
              f"an integer in [0, 2**{MAX_ENCODER_COUNTS.bit_length() - 1}] (counts per revolution)")
        self._validate_joint_limits(check)
        if any(b > 0 for b in self.backlash_deg) and not self.flexible:
            raise ValueError("scenario.backlash_deg needs flexible=True (use torque_deadband "
                             "for a rigid transmission)")

    def _validate_joint_limits(self, check) -> None:
        lo, hi = np.array(self.rom_lower_deg), np.array(self.rom_upper_deg)
        check("rom_lower_deg", np.all(np.isfinite(lo)), "finite")
        check("rom_upper_deg", np.all(np.isfinite(hi)) and np.all(hi > lo),
              "finite and above rom_lower_deg per joint")
        for name in ("rom_stiffness", "rom_damping"):
            a = np.array(getattr(self, name))
            check(name, np.all(np.isfinite(a)) and np.all(a >= 0), "finite and >= 0 per joint")
        check("rom_margin_deg", math.isfinite(self.rom_margin_deg) and self.rom_margin_deg > 0,
              "finite and > 0")
        check("rom_spread_deg", math.isfinite(self.rom_spread_deg)
              and 0 <= 2 * self.rom_spread_deg < float(np.min(hi - lo)),
              "finite, >= 0 and below half the narrowest range (rom_upper_deg - rom_lower_deg)")

    # --- what is on -------------------------------------------------------
    @property
    def has_mismatch(self) -> bool:
        return (self.mass_range > 0 or self.inertia_range > 0 or self.com_range > 0
                or self.payload_max > 0 or any(self.plant_viscous) or any(self.plant_coulomb))

    @property
    def has_muscle(self) -> bool:
        return any(self.muscle_rms)

    @property
    def has_spasms(self) -> bool:
        return self.spasm_rate_hz > 0 and any(self.spasm_amplitude)

    @property
    def has_sensor(self) -> bool:
        return any(self.noise_std_deg) or self.encoder_counts > 0

    @cached_property
    def is_nominal(self) -> bool:
        return self == Scenario(name=self.name, observable=self.observable)

    # --- serialisation ------------------------------------------------------
    def to_dict(self) -> dict:
        """The settings as JSON types; a channel of :data:`_LATER_CHANNELS` that is off with
        its defaults is left out, so that a record reads as before the channel existed."""
        d = asdict(self)
        for switch, names in _LATER_CHANNELS.items():
            if not d[switch] and all(getattr(self, n) == _DEFAULTS[n] for n in names):
                for n in (switch, *names):
                    del d[n]
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = [None if math.isinf(x) else x for x in v] if k == "torque_limit" else list(v)
        return d

    def to_json(self, path=None, indent: int = 2) -> str:
        text = json.dumps(self.to_dict(), indent=indent, sort_keys=True)
        if path is not None:
            from exo_gym.io import atomic_write_text
            atomic_write_text(path, text + "\n")
        return text

    @classmethod
    def from_dict(cls, data: dict) -> Scenario:
        if not isinstance(data, dict):
            raise ValueError("a scenario must be a JSON object")
        names = {f.name for f in fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ValueError(f"unknown scenario field(s): {sorted(unknown)}")
        d = dict(data)
        if "torque_limit" in d:
            tl = d["torque_limit"]
            tl = [math.inf if v is None else v for v in (tl if isinstance(tl, list) else [tl] * 3)]
            d["torque_limit"] = tl
        return cls(**d)

    @classmethod
    def from_json(cls, text_or_path) -> Scenario:
        from exo_gym.io import loads_strict, read_json

        if str(text_or_path).endswith(".json"):
            data = read_json(Path(str(text_or_path)), "scenario file")
        else:
            try:
                data = loads_strict(str(text_or_path))
            except ValueError as exc:
                raise ValueError(f"scenario is not valid JSON: {exc}") from None
        return cls.from_dict(data)

    def replace(self, **changes) -> Scenario:
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ValueError(f"unknown scenario field(s): {sorted(unknown)}")
        return replace(self, **changes)

    # --- the kernel's settings --------------------------------------------------
    def kernel_cfg(self, dt: float, substeps: int) -> dict[str, object]:
        """The compiled loop's ``cfg`` slots this scenario sets (:data:`exo_gym.fields.CFG_FIELDS`
        by name; a scalar fills every slot of a field), for control period ``dt`` and
        ``substeps`` RK4 steps per period.  Slots not named stay 0."""
        c: dict[str, object] = {
            "delay": float(self.delay),
            "sensor": float(self.has_sensor),
            "vel_alpha": math.exp(-2 * math.pi * self.velocity_cutoff_hz * dt),
            "tau_max": self.torque_limit,
            "act_bw": 2 * math.pi * np.array(self.actuator_bandwidth_hz),
            "flex": float(self.flexible),
            "hri_k": self.hri_stiffness,
            "hri_b": self.hri_damping,
            "hri_rest": np.radians(self.hri_rest_deg),
            "err_bound": math.radians(self.error_bound_deg),
            "sat_steps": self.saturation_time_s / dt,
        }
        if self.encoder_counts > 0:
            c["quant"] = 2 * math.pi / self.encoder_counts
        if self.joint_limits:
            c.update(rom=1.0, rom_k=self.rom_stiffness, rom_b=self.rom_damping,
                     rom_margin=math.radians(self.rom_margin_deg))
        if self.flexible:
            # RK4 is stable only for |w h| < 2.8; keep the transmission mode (which the
            # link raises above sqrt(kt / Jm)) well inside, else a numerical blow-up
            # would pass for a physical failure
            h = dt / substeps
            if 2 * math.pi * max(self.resonance_hz) * h > 1.5:
                need = math.ceil(2 * math.pi * max(self.resonance_hz) * dt / 1.5)
                raise ValueError(f"scenario.resonance_hz {max(self.resonance_hz):g} Hz is too high for "
                                 f"dt={dt:g} with substeps={substeps} (use substeps >= {need})")
            c["kt"], c["bt"], c["jm"] = transmission_params(self.resonance_hz, self.motor_inertia,
                                                            self.transmission_damping)
            c["backlash"] = np.radians(self.backlash_deg)
        else:
            c["jm"] = 1.0
            c["backlash"] = self.torque_deadband
        return c

    # --- per-episode draws -------------------------------------------------
    def _spasm_width(self, n_steps: int, dt: float) -> tuple[float, int]:
        """(a spasm's width in control steps, the samples of it kept: at most ``n_steps``)."""
        ratio = self.spasm_duration_s / dt
        width = max(1.0, float(round(ratio))) if math.isfinite(ratio) else math.inf
        return width, int(min(width, n_steps))

    def check_size(self, n_steps: int, dt: float) -> None:
        """Refuse, before any draw, spasms over the documented limits (:mod:`exo_gym.sim.limits`):
        the events of one episode (``spasm_rate_hz`` x duration x 3 joints) and the torque samples
        they add (events x pulse width)."""
        from exo_gym.sim import limits

        if not self.has_spasms:
            return
        events = self.spasm_rate_hz * n_steps * dt * 3
        limits.check(events, "spasm_events",
                     "scenario.spasm_rate_hz x duration x 3 joints (spasm events of one episode)")
        limits.check(events * self._spasm_width(n_steps, dt)[1], "spasm_samples",
                     "scenario.spasm_rate_hz x duration x 3 x spasm_duration_s / dt "
                     "(torque samples of one episode's spasms)")

    def draw(self, seed, base_params, n_steps: int, dt: float) -> EpisodeDraw:
        """Sample one episode's plant parameters and exogenous signals."""
        from exo_gym.physics.model import LegParams  # local: keep module import light

        if not isinstance(base_params, LegParams):
            raise ValueError("base_params must be a LegParams")
        rng = np.random.default_rng(seed)
        r_mis, r_mus, r_spa, r_sen = rng.spawn(4)
        # mismatch: always 13 draws, so the realisation does not depend on which are on
        u = r_mis.uniform(-1.0, 1.0, size=9)
        pay = r_mis.uniform(0.0, 1.0)
        factors = np.concatenate([1 + self.mass_range * u[0:3], 1 + self.inertia_range * u[3:6],
                                  1 + self.com_range * u[6:9]])
        payload = self.payload_max * pay
        p = base_params
        plant = p.replace(
            m1=p.m1 * factors[0], m2=p.m2 * factors[1], m3=p.m3 * factors[2],
            I1=p.I1 * factors[3], I2=p.I2 * factors[4], I3=p.I3 * factors[5],
            lc1=p.lc1 * factors[6], lc2=p.lc2 * factors[7], lc3=p.lc3 * factors[8],
            fv=tuple(np.add(p.fv, self.plant_viscous)), fc=tuple(np.add(p.fc, self.plant_coulomb)))
        plant = plant.with_payload(payload, link=self.payload_link)
        exo = None
        if self.has_muscle:
            from scipy.signal import lfilter

            a = math.exp(-2 * math.pi * self.muscle_bandwidth_hz * dt)
            xi = r_mus.standard_normal((n_steps, 3))
            rms = np.array(self.muscle_rms)
            # AR(1) y[k] = a y[k-1] + sqrt(1 - a^2) rms xi[k] with stationary variance
            # rms^2, started in its stationary law: y[0] = rms xi[0], and the filter
            # state for y[1] is a y[0]
            exo = np.empty((n_steps, 3))
            exo[0] = rms * xi[0]
            exo[1:] = lfilter([math.sqrt(1 - a * a)], [1.0, -a], xi[1:] * rms, axis=0,
                              zi=(a * exo[0])[None, :])[0]
        if self.has_spasms:
            duration = n_steps * dt
            sp = np.zeros((n_steps, 3))
            width, kept = self._spasm_width(n_steps, dt)
            # only the first n_steps samples of a pulse can fall inside the episode
            shape = libm.sin(np.pi * (np.arange(kept) + 0.5) / width)
            for j in range(3):
                count = r_spa.poisson(self.spasm_rate_hz * duration)
                starts = r_spa.integers(0, n_steps, size=count)
                amps = self.spasm_amplitude[j] * r_spa.uniform(0.5, 1.0, size=count)
                signs = r_spa.choice([-1.0, 1.0], size=count)
                for s0, amp, sg in zip(starts, amps, signs, strict=True):
                    stop = min(n_steps, s0 + kept)
                    sp[s0:stop, j] += sg * amp * shape[: stop - s0]
            exo = sp if exo is None else exo + sp
        noise = None
        if any(self.noise_std_deg):
            noise = r_sen.standard_normal((n_steps, 3)) * np.radians(self.noise_std_deg)
        observation = [factors - 1.0, [payload]]
        state = {}
        if self.joint_limits:
            # this wearer's limits: each drawn uniform within +-rom_spread_deg (a child of its own,
            # so the other channels' draws do not move)
            shift = rng.spawn(1)[0].uniform(-1.0, 1.0, size=6) * self.rom_spread_deg
            state = {"rom_lo": np.radians(np.add(self.rom_lower_deg, shift[:3])),
                     "rom_hi": np.radians(np.add(self.rom_upper_deg, shift[3:]))}
            observation.append(shift)
        return EpisodeDraw(plant, exo, noise, np.concatenate(observation), state)

    def observed_draws(self) -> tuple[ObservedDraw, ...]:
        """The groups of :attr:`EpisodeDraw.observation`, in order: what an environment's context
        observation shows of a draw (when :attr:`observable`).  A channel that draws per episode
        adds its group here and in :meth:`draw` and :meth:`observation_scale`, nowhere else."""
        return (
            ObservedDraw("plant_draw", 9, -1.0, 1.0,
                         "drawn m1..m3, I1..I3, lc1..lc3: (value / nominal - 1) / scenario range"),
            ObservedDraw("payload", 1, 0.0, 1.0, "drawn payload / payload_max"),
        ) + ((ObservedDraw("joint_limits", 6, -1.0, 1.0,
                           "drawn lower (hip, knee, ankle) then upper joint limits: "
                           "(value - rom_*_deg) / rom_spread_deg"),) if self.joint_limits else ())

    def observation_scale(self) -> np.ndarray:
        """Scale that maps :attr:`EpisodeDraw.observation` to about [-1, 1]."""
        r = np.array([self.mass_range] * 3 + [self.inertia_range] * 3 + [self.com_range] * 3
                     + [self.payload_max] + [self.rom_spread_deg] * (6 if self.joint_limits else 0))
        return np.where(r > 0, r, 1.0)


#: Channels added after results were first recorded, by their switch: their fields.
_LATER_CHANNELS = {"joint_limits": ("rom_lower_deg", "rom_upper_deg", "rom_stiffness", "rom_damping",
                                    "rom_margin_deg", "rom_spread_deg")}
_DEFAULTS = {f.name: f.default for f in fields(Scenario)}


@dataclass(frozen=True)
class ObservedDraw:
    """One group of entries of :attr:`EpisodeDraw.observation` (see :meth:`Scenario.observed_draws`)."""

    name: str
    width: int
    low: float            #: bounds of the entries once divided by :meth:`Scenario.observation_scale`
    high: float
    meaning: str


@dataclass
class EpisodeDraw:
    """What one seed of a scenario produced."""

    plant: object               #: LegParams of the plant
    exo: np.ndarray | None      #: (n_steps, 3) exogenous joint torque (muscle + spasm), Nm
    noise: np.ndarray | None    #: (n_steps, 3) encoder noise, rad
    observation: np.ndarray     #: the groups of :meth:`Scenario.observed_draws`, in order
    #: kernel state fields (by name, :data:`exo_gym.fields.STATE_FIELDS`) this episode starts with
    state: dict = field(default_factory=dict)


# Joint limits.  Defaults: the normal active ranges of motion of the American Academy of
# Orthopaedic Surgeons, "Joint Motion: Method of Measuring and Recording" (AAOS, 1965), as
# reproduced by Norkin & White, "Measurement of Joint Motion: A Guide to Goniometry" (F. A. Davis):
# hip flexion 120 deg and extension 30 deg, knee flexion 135 deg and hyperextension 10 deg, ankle
# dorsiflexion 20 deg and plantarflexion 50 deg.  The paper does not say which sign of its joint
# angles is flexion; the defaults read its reference as flexion-positive at hip and knee (its knee
# swings from 6 deg of hyperextension to 28 deg of flexion, its hip from 17 deg of extension to 29 deg
# of flexion) and plantarflexion-positive at the ankle (0 to 30 deg), the one reading under which
# the paper's gait stays inside every normal range; set rom_lower_deg / rom_upper_deg for another.
# End stops: passive joint moments rise steeply at the ends of the range, by tens of Nm within
# about 10 deg (Riener & Edrich 1999, cited above): 200 / 200 / 100 Nm/rad (17 / 17 / 9 Nm at
# 5 deg) with light damping; at the model's smallest joint inertia (Table 1's foot about the
# ankle, I3 + m3 lc3^2 = 0.063 kg m^2) the stop's frequency sqrt(k / I) is 40 rad/s, far inside
# RK4's stable step at the default dt / substeps.  A joint 5 deg past its limit fails the episode.
#
# Presets.  ``realistic``: the hardware a rehabilitation exoskeleton of this size
# plausibly has, all channels of the issue but spasms and flexible joints.
# * mismatch +-20% (the paper's K sizing assumes it), a payload up to 0.5 kg at
#   the foot, joint friction the nominal model lacks;
# * wearer: passive stiffness/damping of the orders cited in the module
#   docstring; muscle torque of RMS 2 Nm at hip and knee (peaks of 5-7 Nm, the
#   paper's 5-10 Nm), 0.5 Nm at the ankle, 2 Hz wide;
# * sensing: a 14-bit absolute encoder (0.022 deg/LSB) with 0.05 deg RMS noise:
#   the ams AS5048A/B 14-bit magnetic encoder's datasheet (2014, v1-06) gives
#   up to 0.06 deg RMS output noise; velocity by finite difference and a 50 Hz
#   filter; a one-sample (2 ms) computation delay;
# * actuation: first-order torque bandwidth 30 Hz, below the 62 Hz measured on
#   a quasi-direct-drive hip exoskeleton actuator (Yu et al., "Quasi-direct
#   drive actuation for a lightweight hip exoskeleton with high backdrivability
#   and high bandwidth", IEEE/ASME Trans. Mechatronics, 2020, arXiv:2004.00467),
#   which notes that series-elastic actuators trade bandwidth for compliance;
#   torque limits 40/30/15 Nm, about twice the Table 3 peaks on the nominal
#   scenario (``nominal.max_torque`` in the robustness report) and of the order
#   of the 23.9 Nm peak of a backdrivable knee orthosis actuator (Zhu et al.,
#   "Design principles for compact, backdrivable actuation in partial-assist
#   powered knee orthoses", IEEE/ASME Trans. Mechatronics 26 (2021) 3104-3115).
# With these values Table 3 gains survive every episode but the encoder noise,
# amplified by the velocity estimate and Lambda, drives all three controllers'
# hip torque to the limit at times, and ST-SMC with the delay and the actuator
# lag chatters between the knee and ankle limits (see the robustness report).
#
# ``stress``: larger mismatch (+-30%, payload up to 1.5 kg), stronger muscle
# torque, spasms (0.2 per second per joint, up to 10 Nm), and a soft flexible
# transmission with backlash.  Its locked-link resonance of 23 Hz (spring
# k_t = J_m (2 pi 23 Hz)^2 = 418/418/209 Nm/rad, series-elastic-like) sits just
# above the frequency, near 20 Hz, below which the Table 3 SMC and SMC+IRC
# lose stability with this actuator, so the draws decide: some episodes fail.
# At the paper's IRC frequency (wn = 60 rad/s, 9.5 Hz) every Table 3 controller
# diverges within a second (README, "Scenarios").
_REALISTIC = dict(
    mass_range=0.2, inertia_range=0.2, com_range=0.2, payload_max=0.5, payload_link=3,
    plant_viscous=(0.5, 0.5, 0.2), plant_coulomb=(0.3, 0.3, 0.1),
    hri_stiffness=(5.0, 3.0, 2.0), hri_damping=(0.3, 0.2, 0.1),
    muscle_rms=(2.0, 2.0, 0.5), muscle_bandwidth_hz=2.0,
    noise_std_deg=0.05, encoder_counts=16384, velocity_cutoff_hz=50.0, delay=True,
    torque_limit=(40.0, 30.0, 15.0), actuator_bandwidth_hz=30.0,
)

PRESETS = {
    "nominal": Scenario(name="nominal"),
    "realistic": Scenario(name="realistic", **_REALISTIC),
    "stress": Scenario(name="stress", **{
        **_REALISTIC, "mass_range": 0.3, "inertia_range": 0.3, "com_range": 0.3,
        "payload_max": 1.5, "muscle_rms": (3.0, 3.0, 1.0), "spasm_rate_hz": 0.2,
        "spasm_amplitude": (10.0, 10.0, 5.0), "flexible": True, "resonance_hz": 23.0,
        "backlash_deg": 0.05}),
}


def get_scenario(spec) -> Scenario:
    """A scenario from a preset name, a JSON file path, a dict or a Scenario."""
    if isinstance(spec, Scenario):
        return spec
    if spec is None:
        return PRESETS["nominal"]
    if isinstance(spec, dict):
        return Scenario.from_dict(spec)
    spec = str(spec)
    if spec in PRESETS:
        return PRESETS[spec]
    if spec.endswith(".json"):
        return Scenario.from_json(spec)
    raise ValueError(f"scenario must be one of {list(PRESETS)} or a .json file, got {spec!r}")
