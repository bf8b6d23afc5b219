"""The tuning objective J: the one definition the env, the tuners and the agents use.

``J = w_rmse * sum_j RMSE_j / RMSE0_j + w_ci * sum_j CI_j / CI0_j + w_en * sum_j EN_j / EN0_j``

The scales ``RMSE0, CI0, EN0`` are the metrics of the controller's Table 3
gains on the *nominal* scenario with the same reference, duration and step,
so that the paper's gains score ``J = 3 (w_rmse + w_ci + w_en)`` there.  A
failed episode scores the bounded penalty :attr:`Objective.penalty`
(:func:`failure_penalty`: 10 x the Table 3 J on the scenario in use; the tuner's
other objectives use the same rule), and J is clipped to that value, so the
episodic reward ``-J`` lies in ``[-penalty, 0]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit

from exo_gym.sim.metrics import NROW, Metrics

__all__ = ["Weights", "Scales", "Objective", "reference_scales", "FAIL_FACTOR", "PENALTY_SEEDS",
           "failure_penalty", "table3_penalty", "J_SCALE", "J_WEIGHT", "J_PENALTY", "NJPARAM",
           "weighted_row", "objective_row", "objective_rows", "interval_cost_row", "interval_reward"]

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
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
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

    def __post_init__(self) -> None:
        # J divides by them: a reference that does not move (RMSE 0) would divide by zero
        for what, v in (("RMSE", self.rmse_deg), ("CI", self.chattering_index),
                        ("EN", self.control_energy)):
            a = np.asarray(v, dtype=float)
            if a.shape != (3,) or not np.all(np.isfinite(a)) or np.any(a <= 0):
                raise ValueError(f"J's normalisers (the Table 3 gains' RMSE, CI and EN) must be finite "
                                 f"and > 0 for each joint, got {what} {a.tolist()} (a reference that "
                                 "does not move?)")

    def as_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(RMSE0 in deg, CI0, EN0), each of shape (3,)."""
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
    # a ValueError (one line on the command line): the settings, not the code, are at fault
    settings = (f"reference {cfg.ref.name}, gait_period {gait_period:g} s, duration {duration:g} s, "
                f"dt {dt:g} s")
    if m.failed:
        raise ValueError(f"Table 3 gains fail on the nominal scenario ({m.fail_reason}) with {settings}: "
                         "no reward scales (J's normalisers) can be computed for these settings")
    return Scales(tuple(m.rmse_deg.tolist()), tuple(m.chattering_index.tolist()),
                  tuple(m.control_energy.tolist()), cfg.n_steps)


def reference_scales(config) -> Scales:
    """Scales for a :class:`~exo_gym.sim.config.SimConfig` (its plant and scenario aside)."""
    ref = config.reference if isinstance(config.reference, str) else config.ref
    return _scales_cached(config.controller, ref, config.duration, config.dt, config.substeps,
                          config.gait_period, config.irc_method, config.convention)


# --- J and the interval cost of metric rows, compiled -------------------------------------
#
# The one implementation of J's arithmetic: :meth:`Objective.value` (and so ``value_of``) calls
# :func:`objective_rows`, and the env's compiled helpers (:mod:`exo_gym.envs._compiled`) call
# :func:`objective_row` and :func:`interval_reward` on the metric rows of
# :func:`exo_gym.sim.metrics.metric_row`, so the env's J and rewards have the float bits of the
# objective's.  The constants travel in one vector (:meth:`Objective.jparams`).

#: Layout of :meth:`Objective.jparams`: the scales RMSE0 (deg), CI0, EN0 (3 each), the weights
#: w_rmse, w_ci, w_en, and the penalty.
J_SCALE, J_WEIGHT, J_PENALTY = 0, 9, 12
NJPARAM = 13


@njit(cache=True, fastmath=False)
def weighted_row(row, jparams):
    """The weighted normalised terms of one metric row ``row`` (RMSE 0:3, CI 3:6, EN 6:9), unclipped.

    Each term is the left-to-right sum over the joints of ``metric / scale`` (as numpy sums
    three entries), then ``w_rmse t_rmse + w_ci t_ci + w_en t_en``.
    """
    t0 = 0.0
    t1 = 0.0
    t2 = 0.0
    for j in range(3):
        t0 += row[j] / jparams[J_SCALE + j]
    for j in range(3):
        t1 += row[3 + j] / jparams[J_SCALE + 3 + j]
    for j in range(3):
        t2 += row[6 + j] / jparams[J_SCALE + 6 + j]
    return jparams[J_WEIGHT] * t0 + jparams[J_WEIGHT + 1] * t1 + jparams[J_WEIGHT + 2] * t2


@njit(cache=True, fastmath=False)
def objective_row(row, failed, jparams):
    """J of one metric row: :func:`weighted_row` clipped to the penalty; the penalty for a
    failure or a non-finite value."""
    penalty = jparams[J_PENALTY]
    if failed:
        return penalty
    v = weighted_row(row, jparams)
    return min(v, penalty) if math.isfinite(v) else penalty


@njit(cache=True, fastmath=False)
def objective_rows(rows, failed, jparams, clip, out):
    """:func:`objective_row` (``clip``) or :func:`weighted_row` (not ``clip``; ``failed``
    unread) of every row of ``rows`` (B, 9) into ``out`` (B,)."""
    for b in range(rows.shape[0]):
        out[b] = objective_row(rows[b], failed[b], jparams) if clip else weighted_row(rows[b], jparams)
    return 0


@njit(cache=True, fastmath=False)
def interval_cost_row(inc, coef):
    """The cost of one interval: ``sum_k coef[k] inc[k]`` over the 9 accumulator increments
    (e^2, |dtau|, |tau| dt per joint), left to right; ``coef`` from
    :meth:`Objective.accumulator_weights`."""
    c = 0.0
    for k in range(9):
        c += coef[k] * inc[k]
    return c


@njit(cache=True, fastmath=False)
def interval_reward(inc, coef, cap, steps, penalty, failed):
    """The reward of one schedule interval of ``steps`` control steps: ``-penalty`` if it
    failed, else ``-min(cost, cap * steps)`` (:func:`interval_cost_row`)."""
    if failed:
        return -penalty
    return -min(interval_cost_row(inc, coef), cap * steps)


#: A failed episode scores this many times the Table 3 value of the objective in use.
FAIL_FACTOR = 10.0
#: Scenario seeds on which :meth:`Objective.for_config` measures Table 3's J on a disturbed scenario.
PENALTY_SEEDS = (0, 1, 2, 3)


def failure_penalty(nominal: float, per_seed=None, failed=None) -> float:
    """The value of a failed episode: :data:`FAIL_FACTOR` x Table 3's value of the objective.

    Parameters
    ----------
    nominal : float
        Table 3's value on the nominal scenario.
    per_seed : array_like, optional
        Table 3's per-episode values on the scenario in use.  Disturbed scenarios raise
        Table 3's own value far above its nominal one; the penalty then follows their mean
        over the completed (finite, not failed) episodes, so that reasonable gains are not
        all clipped to it.
    failed : array_like of bool, optional
        Failure flags of those episodes (required with ``per_seed``).

    Returns
    -------
    float
        ``FAIL_FACTOR * max(nominal, mean of the completed per_seed)``.
    """
    value = nominal
    if per_seed is not None:
        per = np.asarray(per_seed, dtype=float)
        per = per[np.isfinite(per) & ~np.asarray(failed, dtype=bool)]
        value = max(nominal, float(per.mean()) if per.size else nominal)
    return FAIL_FACTOR * value


def table3_penalty(config, seeds, per_episode, nominal: float) -> float:
    """:func:`failure_penalty` of Table 3 run on ``config`` for ``seeds`` (one batch call).

    Parameters
    ----------
    config : exo_gym.sim.config.SimConfig
    seeds : list of int
    per_episode : callable
        :class:`~exo_gym.sim.metrics.Metrics` (batch) -> per-episode value, shape (B,).
    nominal : float
        Table 3's nominal value (the floor of the penalty's base).

    Returns
    -------
    float
    """
    _, garr = config.gains_array(None)
    m = config.run_batch(np.broadcast_to(garr, (len(seeds), *garr.shape)), list(seeds)).metrics
    return failure_penalty(nominal, per_episode(m), m.failed)


@dataclass(frozen=True)
class Objective:
    """J for a controller's settings, with its scales and weights.

    Parameters
    ----------
    scales : Scales
    weights : Weights
    j_fail : float, optional
        J of a failed episode and upper clip of J; default ``FAIL_FACTOR x`` the Table 3
        value (see :meth:`for_config` for disturbed scenarios).
    """

    scales: Scales
    weights: Weights = Weights()
    j_fail: float | None = None

    @classmethod
    def for_config(cls, config, weights: Weights | None = None, j_fail: float | None = None) -> Objective:
        """Objective of a :class:`~exo_gym.sim.config.SimConfig`.

        The default penalty is :func:`failure_penalty` of the J of the Table 3 gains on the
        config's own scenario (mean over :data:`PENALTY_SEEDS`; on ``nominal`` that J is
        3 (w_rmse + w_ci + w_en)), so that on a disturbed scenario, where Table 3 already
        scores far above its nominal J, reasonable gains are not all clipped to the penalty.
        """
        obj = cls(reference_scales(config), weights or Weights(), j_fail)
        if j_fail is None and not config.scenario.is_nominal:
            key = (repr(config.settings()), config.scenario, config.plant_params, config.nominal_params,
                   obj.weights)
            if key not in _PENALTY_CACHE:
                _PENALTY_CACHE[key] = table3_penalty(config, PENALTY_SEEDS, obj._unclipped,
                                                     obj.weights.table3_value)
            obj = cls(obj.scales, obj.weights, _PENALTY_CACHE[key])
        return obj

    @property
    def penalty(self) -> float:
        """J of a failed episode and the upper clip of J."""
        if self.j_fail is None:
            return failure_penalty(self.weights.table3_value)
        return float(self.j_fail)

    def terms(self, rmse_deg, chattering_index, control_energy) -> np.ndarray:
        """Normalised (rmse, ci, en) sums over the joints.

        Parameters
        ----------
        rmse_deg, chattering_index, control_energy : array_like, shape (3,) or (B, 3)

        Returns
        -------
        numpy.ndarray, shape (3,) or (B, 3)
        """
        r0, c0, e0 = self.scales.as_arrays()
        rm = np.asarray(rmse_deg) / r0
        ci = np.asarray(chattering_index) / c0
        en = np.asarray(control_energy) / e0
        return np.stack([rm.sum(-1), ci.sum(-1), en.sum(-1)], axis=-1)

    def jparams(self) -> np.ndarray:
        """The constants of the compiled J (:func:`objective_row`), layout ``J_*`` (NJPARAM,)."""
        r0, c0, e0 = self.scales.as_arrays()
        w = self.weights
        jp = np.zeros(NJPARAM)
        jp[J_SCALE:J_SCALE + 9] = np.concatenate([r0, c0, e0])
        jp[J_WEIGHT:J_WEIGHT + 3] = (w.w_rmse, w.w_ci, w.w_en)
        jp[J_PENALTY] = self.penalty
        return jp

    def _rows(self, rmse_deg, chattering_index, control_energy, failed=False, clip=False):
        """J (``clip``) or the unclipped weighted terms of metrics of shape (..., 3), through
        :func:`objective_rows`; a float for one episode."""
        parts = np.broadcast_arrays(*(np.asarray(x, dtype=np.float64) for x in
                                      (rmse_deg, chattering_index, control_energy)))
        lead = np.broadcast_shapes(parts[0].shape[:-1], np.shape(failed))
        rows = np.empty((*lead, NROW))
        for i, x in enumerate(parts):
            rows[..., 3 * i:3 * i + 3] = x
        rows = rows.reshape(-1, NROW)
        fail = np.ascontiguousarray(np.broadcast_to(np.asarray(failed, dtype=bool), lead)).reshape(-1)
        out = np.empty(rows.shape[0])
        objective_rows(rows, fail, self.jparams(), clip, out)
        return float(out[0]) if not lead else out.reshape(lead)

    def _weighted(self, rmse_deg, chattering_index, control_energy) -> np.ndarray:
        return self._rows(rmse_deg, chattering_index, control_energy)

    def _unclipped(self, metrics: Metrics) -> np.ndarray:
        return self._weighted(metrics.rmse_deg, metrics.chattering_index, metrics.control_energy)

    def value(self, rmse_deg, chattering_index, control_energy, failed) -> np.ndarray | float:
        """J per episode: the weighted terms, clipped to :attr:`penalty`; a failure scores it.

        Parameters
        ----------
        rmse_deg, chattering_index, control_energy : array_like, shape (3,) or (B, 3)
            Per-joint metrics (deg, Nm, Nm s) of one episode or a batch.
        failed : bool or array_like of bool, shape () or (B,)

        Returns
        -------
        float or numpy.ndarray
            A float for one episode, shape (B,) for a batch.
        """
        return self._rows(rmse_deg, chattering_index, control_energy, failed, clip=True)

    def value_of(self, metrics: Metrics) -> np.ndarray | float:
        """:meth:`value` of a :class:`~exo_gym.sim.metrics.Metrics` (one episode or a batch)."""
        return self.value(metrics.rmse_deg, metrics.chattering_index, metrics.control_energy,
                          metrics.failed)

    def accumulator_weights(self, steps: int) -> np.ndarray:
        """Cost per unit increment of the kernel's A_E2 (3), A_CI (3) and A_EN (3) accumulators.

        The schedule mode's interval cost is linear in those increments: ``A_E2`` sums
        ``e^2`` (rad^2), weighted so that the intervals of a whole episode add up to its
        RMSE term when the error is stationary; ``A_CI`` and ``A_EN`` add up exactly to CI
        and EN.  The e2 weights are evaluated as ``((1 / steps) / RMSE0^2) (steps / N)``
        with RMSE0 in rad, the order in which the cost was first defined, so that the
        compiled cost keeps its float bits.

        Parameters
        ----------
        steps : int
            Control steps per interval.

        Returns
        -------
        numpy.ndarray, shape (9,)
        """
        r0, c0, e0 = self.scales.as_arrays()
        w = self.weights
        e2 = (1.0 / steps) / np.radians(r0) ** 2 * (steps / self.scales.n_steps)
        return np.concatenate([w.w_rmse * e2, w.w_ci * (1.0 / c0), w.w_en * (1.0 / e0)])

    def interval_cost(self, mse_rad2: np.ndarray, sum_dtau: np.ndarray, sum_abs_tau_dt: np.ndarray,
                      steps: int) -> np.ndarray:
        """Per-decision-interval cost of the schedule mode (summed over joints).

        Parameters
        ----------
        mse_rad2 : array_like, shape (3,) or (B, 3)
            Mean squared error over the interval (rad^2).
        sum_dtau : array_like
            Chattering index accrued in the interval (Nm).
        sum_abs_tau_dt : array_like
            Energy accrued in the interval (Nm s).
        steps : int
            Control steps in the interval.

        Returns
        -------
        numpy.ndarray or float
            :func:`interval_cost_row` (the sum the env's compiled reward takes) of
            :meth:`accumulator_weights` and the increments ``(mse * steps, sum_dtau,
            sum_abs_tau_dt)``: a float for one interval, shape (B,) for a batch; the costs of a
            whole Table 3 nominal episode add up to about its J.
        """
        c = self.accumulator_weights(steps)
        parts = np.broadcast_arrays(np.asarray(mse_rad2, dtype=np.float64) * steps,
                                    np.asarray(sum_dtau, dtype=np.float64),
                                    np.asarray(sum_abs_tau_dt, dtype=np.float64))
        lead = parts[0].shape[:-1]
        inc = np.concatenate(parts, axis=-1).reshape(-1, 9)
        out = np.array([interval_cost_row(row, c) for row in inc])
        return float(out[0]) if not lead else out.reshape(lead)
