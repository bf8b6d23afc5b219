"""The tuning objective J: the one definition the env, the tuners and the agents use.

``J = w_rmse * sum_j RMSE_j / RMSE0_j + w_ci * sum_j CI_j / CI0_j + w_en * sum_j EN_j / EN0_j``

The scales ``RMSE0, CI0, EN0`` are the metrics of the controller's Table 3
gains on the *nominal* scenario with the same reference, duration and step,
so that the paper's gains score ``J = 3 (w_rmse + w_ci + w_en)`` there.  A
failed episode scores the bounded penalty :attr:`Objective.penalty` (10 x the
Table 3 J on the scenario in use), and J is clipped to that value, so the
episodic reward ``-J`` lies in ``[-penalty, 0]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from exo_gym.sim.metrics import Metrics

__all__ = ["Weights", "Scales", "Objective", "reference_scales"]

_PENALTY_CACHE: dict = {}


@dataclass(frozen=True)
class Weights:
    """Weights of the three normalised terms of J."""

    w_rmse: float = 1.0
    w_ci: float = 1.0
    w_en: float = 0.0

    def __post_init__(self) -> None:
        for name in ("w_rmse", "w_ci", "w_en"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if self.w_rmse + self.w_ci + self.w_en <= 0:
            raise ValueError("at least one of w_rmse, w_ci, w_en must be > 0")

    @property
    def table3_value(self) -> float:
        """J of the Table 3 gains on the nominal scenario."""
        return 3.0 * (self.w_rmse + self.w_ci + self.w_en)


@dataclass(frozen=True)
class Scales:
    """Per-joint normalisers (Table 3 gains, nominal scenario)."""

    rmse_deg: tuple
    chattering_index: tuple
    control_energy: tuple
    n_steps: int

    def as_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (np.array(self.rmse_deg), np.array(self.chattering_index),
                np.array(self.control_energy))


@lru_cache(maxsize=64)
def _scales_cached(controller, reference, duration, dt, substeps, gait_period, irc_method,
                   convention) -> Scales:
    from exo_gym.sim.config import SimConfig

    cfg = SimConfig(controller=controller, reference=reference, duration=duration, dt=dt,
                    substeps=substeps, gait_period=gait_period, irc_method=irc_method,
                    scenario="nominal", convention=convention)
    m = cfg.run(None, record=False).metrics
    if m.failed:
        raise RuntimeError(f"Table 3 gains fail on the nominal scenario ({m.fail_reason}); "
                           "no reward scales can be computed for these settings")
    return Scales(tuple(m.rmse_deg.tolist()), tuple(m.chattering_index.tolist()),
                  tuple(m.control_energy.tolist()), cfg.n_steps)


def reference_scales(config) -> Scales:
    """Scales for a :class:`~exo_gym.sim.config.SimConfig` (its plant and scenario aside)."""
    ref = config.reference if isinstance(config.reference, str) else config.ref
    return _scales_cached(config.controller, ref, config.duration, config.dt, config.substeps,
                          config.gait_period, config.irc_method, config.convention)


@dataclass(frozen=True)
class Objective:
    """J for a controller's settings, with its scales and weights.

    Parameters
    ----------
    scales : Scales
    weights : Weights
    j_fail : float, optional
        J of a failed episode and upper clip of J; default ``10 x`` the Table 3
        value (see :meth:`for_config` for disturbed scenarios).
    """

    scales: Scales
    weights: Weights = Weights()
    j_fail: float | None = None

    @classmethod
    def for_config(cls, config, weights: Weights | None = None, j_fail: float | None = None) -> Objective:
        """Objective of a :class:`~exo_gym.sim.config.SimConfig`.

        The default penalty is 10 x the J of the Table 3 gains on the config's
        own scenario (mean over its seeds 0-3; on ``nominal`` that J is
        3 (w_rmse + w_ci + w_en)), so that on a disturbed scenario, where
        Table 3 already scores far above its nominal J, reasonable gains are
        not all clipped to the penalty.
        """
        obj = cls(reference_scales(config), weights or Weights(), j_fail)
        if j_fail is None and not config.scenario.is_nominal:
            key = (repr(config.settings()), config.scenario, config.plant_params, config.nominal_params,
                   obj.weights)
            if key not in _PENALTY_CACHE:
                _PENALTY_CACHE[key] = cls._table3_penalty(config, obj)
            obj = cls(obj.scales, obj.weights, _PENALTY_CACHE[key])
        return obj

    @staticmethod
    def _table3_penalty(config, obj) -> float:
        """10 x the mean unclipped J of Table 3 on the config's seeds 0-3."""
        seeds = [0, 1, 2, 3]
        _, garr = config.gains_array(None)
        m = config.run_batch(np.broadcast_to(garr, (len(seeds), *garr.shape)), seeds).metrics
        t = obj.terms(m)
        w = obj.weights
        j = w.w_rmse * t[:, 0] + w.w_ci * t[:, 1] + w.w_en * t[:, 2]
        j = j[np.isfinite(j) & ~np.asarray(m.failed)]
        base = max(w.table3_value, float(j.mean()) if j.size else w.table3_value)
        return 10.0 * base

    @property
    def penalty(self) -> float:
        return 10.0 * self.weights.table3_value if self.j_fail is None else float(self.j_fail)

    def terms(self, metrics: Metrics) -> np.ndarray:
        """Normalised (rmse, ci, en) sums, shape (3,) or (B, 3)."""
        r0, c0, e0 = self.scales.as_arrays()
        rm = np.asarray(metrics.rmse_deg) / r0
        ci = np.asarray(metrics.chattering_index) / c0
        en = np.asarray(metrics.control_energy) / e0
        return np.stack([rm.sum(-1), ci.sum(-1), en.sum(-1)], axis=-1)

    def value(self, metrics: Metrics) -> np.ndarray | float:
        """J per episode (scalar for one episode, (B,) for a batch)."""
        t = self.terms(metrics)
        w = self.weights
        j = w.w_rmse * t[..., 0] + w.w_ci * t[..., 1] + w.w_en * t[..., 2]
        j = np.where(np.asarray(metrics.failed) | ~np.isfinite(j), self.penalty,
                     np.minimum(j, self.penalty))
        return float(j) if np.ndim(j) == 0 else j

    def interval_cost(self, mse_rad2: np.ndarray, sum_dtau: np.ndarray, sum_abs_tau_dt: np.ndarray,
                      steps: int) -> np.ndarray:
        """Per-decision-interval cost of the schedule mode (summed over joints).

        ``mse_rad2`` is the mean squared error over the interval (rad^2),
        ``sum_dtau`` the chattering index accrued in it and ``sum_abs_tau_dt``
        the energy.  Scaled so that the interval costs of a whole Table 3
        nominal episode add up to about its J (the RMSE term exactly when the
        error is stationary).
        """
        r0, c0, e0 = self.scales.as_arrays()
        n = self.scales.n_steps
        frac = steps / n
        w = self.weights
        rm = np.asarray(mse_rad2) / np.radians(r0) ** 2 * frac
        ci = np.asarray(sum_dtau) / c0
        en = np.asarray(sum_abs_tau_dt) / e0
        return w.w_rmse * rm.sum(-1) + w.w_ci * ci.sum(-1) + w.w_en * en.sum(-1)
