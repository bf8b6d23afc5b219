"""Per-joint performance metrics: the one definition the whole project uses.

The kernel accumulates running sums; :func:`from_states` turns them into the
metrics below.  The ``*_signal`` functions compute the same quantities from
recorded signals with numpy (for users with their own data and for tests).

* ``rmse_deg``          sqrt(mean(e^2)) of the true tracking error, degrees
* ``chattering_index``  CI = sum_k |tau[k] - tau[k-1]|, Nm (grows with 1/Ts:
  compare runs at one Ts only)
* ``control_energy``    EN = sum_k |tau[k]| Ts, Nm s
* ``ci_per_s``          CI divided by the simulated time, Nm/s
* ``hf_share``          share of the torque's fluctuation power (variance)
  above ``hf_cutoff_hz``, measured after the first second through a
  4th-order Butterworth high-pass: separates chattering from the torque the
  motion itself needs
* ``s_p2p``             peak-to-peak sliding variable over the last second

A scenario channel's own metrics (``rom_time_s`` of the joint limits, ...) are declared with
their accumulators in the field table (:attr:`exo_gym.fields.Field.metric`) and appear in
:attr:`Metrics.channels` (and as attributes) when the channel is on in the run's ``cfg``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numba import njit

from exo_gym import fields as fl
from exo_gym.sim.stats import cvar  # noqa: F401  (old import path; defined in exo_gym.sim.stats)

__all__ = ["Metrics", "from_states", "metric_fields", "metric_row", "metric_rows", "NROW",
           "rmse_deg_signal", "chattering_index_signal",
           "control_energy_signal", "hf_share_signal", "highpass_sos", "METRIC_KEYS"]

METRIC_KEYS = ("rmse_deg", "chattering_index", "control_energy", "ci_per_s", "hf_share", "s_p2p")


@dataclass
class Metrics:
    """Metrics of one episode (arrays of shape (3,)) or a batch ((B, 3))."""

    rmse_deg: np.ndarray
    chattering_index: np.ndarray
    control_energy: np.ndarray
    ci_per_s: np.ndarray
    hf_share: np.ndarray
    s_p2p: np.ndarray
    max_error_deg: np.ndarray
    max_torque: np.ndarray
    steps: np.ndarray
    failed: np.ndarray
    fail_reason: list | str
    fail_time: np.ndarray

    # ``channels``: the metrics of the scenario channels that are on, by name
    # (:func:`exo_gym.fields.declared_metrics`); an attribute, not a field, so that a run without
    # them reads and serialises as before
    def __post_init__(self) -> None:
        if "channels" not in self.__dict__:
            self.channels: dict = {}

    def __getattr__(self, name: str):
        # only called for names that are not attributes: a channel's metric, as m.rom_time_s
        channels = self.__dict__.get("channels", {})
        if name in channels:
            return channels[name]
        raise AttributeError(f"{type(self).__name__} has no metric {name!r}")

    def __len__(self) -> int:
        return 1 if self.rmse_deg.ndim == 1 else self.rmse_deg.shape[0]

    def __getitem__(self, i) -> Metrics:
        """Episode ``i`` of a batch."""
        kw = {}
        for f in fields(self):
            v = getattr(self, f.name)
            kw[f.name] = v[i]
        out = Metrics(**kw)
        out.channels = {k: a[i] for k, a in self.channels.items()}
        return out

    @classmethod
    def concat(cls, parts) -> Metrics:
        """Batches ``parts`` (in order) as one batch."""
        parts = list(parts)
        if len(parts) == 1:
            return parts[0]
        kw = {}
        for f in fields(cls):
            vals = [getattr(p, f.name) for p in parts]
            kw[f.name] = sum(vals, []) if isinstance(vals[0], list) else np.concatenate(vals)
        out = cls(**kw)
        out.channels = {k: np.concatenate([p.channels[k] for p in parts]) for k in parts[0].channels}
        return out

    def to_dict(self) -> dict:
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.tolist() if isinstance(v, np.ndarray) else v
        out.update({k: np.asarray(a).tolist() for k, a in self.channels.items()})
        return out


def highpass_sos(cutoff_hz: float, dt: float) -> np.ndarray:
    """Second-order sections of the 4th-order Butterworth high-pass used by ``hf_share``."""
    from scipy.signal import butter

    fs = 1.0 / dt
    if not 0 < cutoff_hz < fs / 2:
        raise ValueError(f"hf_cutoff_hz (--hf-cutoff) {cutoff_hz:g} Hz must be below the Nyquist "
                         f"frequency {fs / 2:g} Hz of dt={dt:g} s: lower it (e.g. --hf-cutoff "
                         f"{0.4 * fs:g}) or shorten dt")
    return butter(4, cutoff_hz, btype="highpass", fs=fs, output="sos")


def _channel_metrics(st: np.ndarray, cfg) -> dict:
    """The declared metrics (:func:`exo_gym.fields.declared_metrics`) of the channels on in ``cfg``."""
    out = {}
    if cfg is None:
        return out
    for f in fl.declared_metrics():
        if not f.switch or cfg[fl.offset("cfg", f.switch)] > 0.0:
            out[f.metric] = st[:, fl.state_slice(f.name)] * f.metric_scale
    return out


# --- the metric row: RMSE, CI, EN from the accumulators, compiled -----------------------
#
# The one implementation of the three metrics J and the env read: :func:`from_states` calls it,
# and so do the env's compiled per-step helpers (:mod:`exo_gym.envs._compiled`), so the env's
# infos and J have the float bits of :class:`Metrics`.  The kernel fields come in as an
# argument (:func:`metric_fields`): numba freezes globals into its cached code and would not
# notice the field table changing.

#: Entries of a metric row: RMSE (deg) of joints 0..2, then CI (3), then EN (3).
NROW = 9


def metric_fields() -> np.ndarray:
    """The ``fields`` vector of :func:`metric_row`: the state fields A_E2, A_CI, A_EN, A_N (int64)."""
    return np.array([fl.A_E2, fl.A_CI, fl.A_EN, fl.A_N], dtype=np.int64)


@njit(cache=True, fastmath=False)
def metric_row(st, fields, out):
    """RMSE (deg), CI and EN of one kernel state ``st`` (NSTATE,) into ``out[0:9]``.

    ``fields`` holds the state fields A_E2, A_CI, A_EN, A_N in that order (int64, or float64
    holding them exactly): :func:`metric_fields`.  RMSE = degrees(sqrt(sum e^2 / max(N, 1))),
    evaluated as ``sqrt(x / n) * (180 / pi)``, numpy's ``degrees(sqrt(x / n))`` to the bit.
    """
    e2 = int(fields[0])
    ci = int(fields[1])
    en = int(fields[2])
    n = max(st[int(fields[3])], 1.0)
    for j in range(3):
        out[j] = math.sqrt(st[e2 + j] / n) * (180.0 / math.pi)
        out[3 + j] = st[ci + j]
        out[6 + j] = st[en + j]


@njit(cache=True, fastmath=False)
def metric_rows(states, fields, out):
    """:func:`metric_row` of every row of ``states`` (B, NSTATE) into ``out`` (B, >= 9)."""
    for b in range(states.shape[0]):
        metric_row(states[b], fields, out[b])
    return 0


def from_states(states: np.ndarray, dt: float, cfg: np.ndarray | None = None) -> Metrics:
    """Metrics from kernel state vector(s), shape (NSTATE,) or (B, NSTATE); with the run's
    kernel ``cfg`` (NCFG,), also the metrics of the scenario channels that are on."""
    st = np.asarray(states)
    single = st.ndim == 1
    st = np.atleast_2d(st)

    def j3(idx):
        return st[:, idx:idx + 3]

    rows = np.empty((st.shape[0], NROW))
    metric_rows(np.asarray(st, dtype=np.float64), metric_fields(), rows)
    n = np.maximum(st[:, fl.A_N], 1.0)[:, None]
    nhf = st[:, fl.A_NHF][:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        var = j3(fl.A_TM2)
        hf = np.where((nhf > 0) & (var > 0), j3(fl.A_HP2) / np.where(var > 0, var, 1.0), 0.0)
    # a share by definition; the filter's start-up transient can carry a little more power
    # than a short, nearly constant window has variance
    hf = np.clip(np.nan_to_num(hf, nan=0.0), 0.0, 1.0)
    p2p = j3(fl.A_SMAX) - j3(fl.A_SMIN)
    p2p = np.where(np.isfinite(p2p), p2p, 0.0)
    fail = st[:, fl.S_FAIL].astype(int)
    m = Metrics(
        rmse_deg=rows[:, 0:3].copy(),
        chattering_index=rows[:, 3:6].copy(),
        control_energy=rows[:, 6:9].copy(),
        ci_per_s=rows[:, 3:6] / (n * dt),
        hf_share=hf,
        s_p2p=p2p,
        max_error_deg=np.degrees(j3(fl.A_EMAX)),
        max_torque=j3(fl.A_TMAX).copy(),
        steps=st[:, fl.A_N].astype(int),
        failed=fail != 0,
        fail_reason=[fl.FAIL_REASONS[c] for c in fail],
        fail_time=np.where(fail != 0, st[:, fl.S_FAIL_T], np.nan),
    )
    m.channels = _channel_metrics(st, cfg)
    return m[0] if single else m


# --- the same metrics from recorded signals --------------------------------


def rmse_deg_signal(q, q_d) -> np.ndarray:
    e = np.asarray(q_d) - np.asarray(q)
    return np.degrees(np.sqrt(np.mean(e * e, axis=0)))


def chattering_index_signal(tau) -> np.ndarray:
    return np.sum(np.abs(np.diff(np.asarray(tau), axis=0)), axis=0)


def control_energy_signal(tau, dt: float) -> np.ndarray:
    return np.sum(np.abs(np.asarray(tau)), axis=0) * dt


def hf_share_signal(tau, dt: float, cutoff_hz: float = 25.0, start_s: float = 1.0) -> np.ndarray:
    """Share of the torque variance above ``cutoff_hz`` after ``start_s``."""
    from scipy.signal import sosfilt

    tau = np.asarray(tau, dtype=float)
    hp = sosfilt(highpass_sos(cutoff_hz, dt), tau, axis=0)
    k0 = int(round(start_s / dt)) if tau.shape[0] * dt > start_s else 0
    var = np.var(tau[k0:], axis=0) * (tau.shape[0] - k0)
    return np.sum(hp[k0:] ** 2, axis=0) / var
