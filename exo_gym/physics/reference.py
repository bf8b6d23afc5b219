"""Desired joint trajectories q_d(t) with exact derivatives.

Three kinds, all evaluated by one compiled function (:func:`ref_eval`) that the
closed-loop kernel calls every control step:

* :class:`FourierGait` - Table 4 of the paper: a 4-harmonic Fourier series in
  degrees whose argument is time in percent of the gait cycle.
* :class:`SineReference` - offset plus a sine per joint.
* :class:`TabulatedReference` - a periodic cubic spline through joint angles
  read from a CSV file; derivatives come from the spline's own polynomials.
* :class:`TimeSeriesReference` - a cubic spline through a measured time series
  (``t, hip, knee, ankle``), periodic when its last row repeats its first, else valid
  for the span it covers only.

:func:`make_reference` also takes the names of the measured gaits shipped with the package
(``winter``, ``schwartz:free``, ..., ``opensim-subject01``: :mod:`exo_gym.physics.gait`).

Derivatives are analytic (Fourier, sine) or the spline's (tabulated): never
finite differences of samples.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from exo_gym import _libm as libm
from exo_gym._jit import FASTMATH, NO_CONTRACT

__all__ = ["Reference", "FourierGait", "SineReference", "TabulatedReference", "TimeSeriesReference",
           "TABLE4", "TABLE4_W", "make_reference", "read_csv_reference"]

KIND_FOURIER = 0
KIND_SPLINE = 1

#: Table 4: theta0, a1, b1, a2, b2, a3, b3, a4, b4 per joint (degrees).
TABLE4 = np.array([
    [9.092, -20.86, 6.744, 5.021, 2.101, -0.142, 1.197, 0.130, -0.216],
    [9.092, -8.99, 7.14, -4.030, 6.110, -1.141, 1.200, 0.213, -0.220],
    [9.092, -3.99, -7.14, 8.030, 4.110, -4.141, 0.200, 0.013, 0.220],
])
#: Table 4's w, applied to time in percent of the gait cycle (1/%).
TABLE4_W = 0.0631
#: Largest |joint angle| a reference may ask for, deg (one turn; a leg's range is far smaller).
MAX_ANGLE_DEG = 360.0
#: Smallest gap between successive phases of a tabulated reference (wrap-around included), as a
#: fraction of the cycle: closer knots make the spline's rate and acceleration blow up.
MIN_PHASE_GAP = 1e-3
#: Smallest step between successive samples of a time series (s): 10 kHz sampling.
MIN_SAMPLE_GAP = 1e-4


@dataclass(frozen=True)
class RefArrays:
    """Arrays the kernel reads; unused ones have length 1."""

    kind: int
    c0: np.ndarray      # (3,) constant term (rad)
    fa: np.ndarray      # (3, H) sine amplitudes (rad)
    fb: np.ndarray      # (3, H) cosine amplitudes (rad)
    fw: np.ndarray      # (3,) base angular frequency; harmonic h has (h + 1) fw (rad/s)
    px: np.ndarray      # (n,) spline breakpoints (s), px[0] = 0, px[-1] = period
    pc: np.ndarray      # (4, n - 1, 3) spline coefficients, highest power first
    period: float


# NO_CONTRACT: q_d and dq_d feed the sliding variable, whose sign must round as in the C export
@njit(cache=True, fastmath=NO_CONTRACT, error_model="numpy", forceinline=True, _nrt=False)
def ref_eval(kind, c0, fa, fb, fw, px, pc, period, t, out):
    """Write q_d, dq_d, ddq_d at time t into rows 0, 1, 2 of ``out`` (3x3)."""
    if kind == KIND_FOURIER:
        w1 = -1.0
        s1 = 0.0
        c1 = 1.0
        for j in range(3):
            if fw[j] != w1:  # joints usually share the base frequency
                w1 = fw[j]
                s1 = math.sin(w1 * t)
                c1 = math.cos(w1 * t)
            q = c0[j]
            dq = 0.0
            ddq = 0.0
            sn = s1
            cs = c1
            for h in range(fa.shape[1]):
                w = w1 * (h + 1)
                a = fa[j, h]
                b = fb[j, h]
                q += a * sn + b * cs
                dq += w * (a * cs - b * sn)
                ddq -= w * w * (a * sn + b * cs)
                # harmonic h + 2 by angle addition
                sn, cs = sn * c1 + cs * s1, cs * c1 - sn * s1
            out[0, j] = q
            out[1, j] = dq
            out[2, j] = ddq
    else:
        tt = t - period * math.floor(t / period)
        # the last breakpoint <= tt, by bisection (np.searchsorted(side="right") - 1, clipped
        # to a segment: written out because numpy's costs a second of compilation)
        lo = 0
        hi = px.shape[0] - 1
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if px[mid] <= tt:
                lo = mid
            else:
                hi = mid
        i = lo
        x = tt - px[i]
        for j in range(3):
            c3 = pc[0, i, j]
            c2 = pc[1, i, j]
            c1 = pc[2, i, j]
            cc = pc[3, i, j]
            out[0, j] = ((c3 * x + c2) * x + c1) * x + cc
            out[1, j] = (3.0 * c3 * x + 2.0 * c2) * x + c1
            out[2, j] = 6.0 * c3 * x + 2.0 * c2


# Compiled like the kernel (which inlines ref_eval), so q_d(0) agrees with it to the bit.
@njit(cache=True, fastmath=FASTMATH)
def _ref_eval_many(kind, c0, fa, fb, fw, px, pc, period, t):
    n = t.shape[0]
    out = np.empty((3, n, 3))
    buf = np.empty((3, 3))
    for k in range(n):
        ref_eval(kind, c0, fa, fb, fw, px, pc, period, t[k], buf)
        for r in range(3):
            for j in range(3):
                out[r, k, j] = buf[r, j]
    return out


_DUMMY_PX = np.array([0.0, 1.0])
_DUMMY_PC = np.zeros((4, 1, 3))
_DUMMY_F = np.zeros((3, 1))


class Reference:
    """Base class: subclasses fill :attr:`arrays` and :attr:`name`."""

    name = "reference"
    arrays: RefArrays

    def evaluate(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(q_d, dq_d, ddq_d)`` in rad, rad/s, rad/s^2, each (len(t), 3)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = _ref_eval_many(*self.kernel_args(), t)
        return out[0], out[1], out[2]

    def kernel_args(self) -> tuple:
        """``(kind, c0, fa, fb, fw, px, pc, period)``: the kernel's ``ref`` argument."""
        a = self.arrays
        return (a.kind, a.c0, a.fa, a.fb, a.fw, a.px, a.pc, float(a.period))

    def describe(self) -> dict:
        return {"kind": self.name}

    def check_duration(self, duration: float) -> None:
        """Refuse an episode longer than the reference is defined for (periodic ones: never)."""


def _per_joint(value, name: str, positive: bool = False) -> np.ndarray:
    a = np.broadcast_to(np.asarray(value, dtype=float), (3,)).copy()
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if positive and np.any(a <= 0):
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return a


class FourierGait(Reference):
    """Table 4 gait: ``theta(t) = theta0 + sum_i a_i sin(i w x) + b_i cos(i w x)``.

    ``x = 100 t / gait_period`` is time in percent of the gait cycle and the
    coefficients are in degrees, so ``dq_d = (100 / T) f'(x)``.

    Parameters
    ----------
    gait_period : float
        Seconds per gait cycle (default 2.0 s, a slow rehabilitation pace).
    coefficients : array (3, 9), optional
        ``theta0, a1, b1, ..., a4, b4`` per joint in degrees; Table 4 default.
    w : float
        Harmonic base frequency per percent of cycle; Table 4's 0.0631.
    """

    name = "fourier"

    def __init__(self, gait_period: float = 2.0, coefficients=None, w: float = TABLE4_W) -> None:
        self.gait_period = float(gait_period)
        if not (math.isfinite(self.gait_period) and self.gait_period > 0):
            raise ValueError(f"gait_period must be finite and > 0, got {gait_period!r}")
        if not (math.isfinite(w) and w > 0):
            raise ValueError(f"w must be finite and > 0, got {w!r}")
        coef = TABLE4 if coefficients is None else np.asarray(coefficients, dtype=float)
        if coef.ndim != 2 or coef.shape[0] != 3 or coef.shape[1] % 2 != 1 or not np.all(np.isfinite(coef)):
            raise ValueError("coefficients must be a finite (3, 1 + 2H) array")
        self.coefficients = coef.copy()
        self.w = float(w)
        deg = math.pi / 180.0
        omega = self.w * 100.0 / self.gait_period  # rad/s of the first harmonic
        self.arrays = RefArrays(
            KIND_FOURIER,
            coef[:, 0] * deg,
            np.ascontiguousarray(coef[:, 1::2] * deg),
            np.ascontiguousarray(coef[:, 2::2] * deg),
            np.full(3, omega),
            _DUMMY_PX, _DUMMY_PC, self.gait_period)

    def describe(self) -> dict:
        return {"kind": self.name, "gait_period": self.gait_period, "w": self.w}


class SineReference(Reference):
    """``q_d = offset + amplitude sin(2 pi f t + phase)`` per joint (degrees, Hz).

    The paper gives no amplitude or frequency for its sine test; the defaults
    span a rehabilitation-sized range of motion at the gait frequency of a
    2 s cycle.
    """

    name = "sine"

    def __init__(self, amplitude_deg=(20.0, 30.0, 10.0), frequency_hz=(0.5, 0.5, 0.5),
                 offset_deg=(9.092, 9.092, 9.092), phase_deg=(0.0, 0.0, 0.0)) -> None:
        self.amplitude_deg = _per_joint(amplitude_deg, "amplitude_deg")
        self.frequency_hz = _per_joint(frequency_hz, "frequency_hz", positive=True)
        self.offset_deg = _per_joint(offset_deg, "offset_deg")
        self.phase_deg = _per_joint(phase_deg, "phase_deg")
        deg = math.pi / 180.0
        ph = self.phase_deg * deg
        amp = self.amplitude_deg * deg
        self.arrays = RefArrays(
            KIND_FOURIER, self.offset_deg * deg,
            (amp * libm.cos(ph))[:, None].copy(), (amp * libm.sin(ph))[:, None].copy(),
            2 * math.pi * self.frequency_hz,
            _DUMMY_PX, _DUMMY_PC, 1.0 / float(self.frequency_hz.min()))

    def describe(self) -> dict:
        return {"kind": self.name, "amplitude_deg": self.amplitude_deg.tolist(),
                "frequency_hz": self.frequency_hz.tolist(), "offset_deg": self.offset_deg.tolist()}


def _check_samples(x: np.ndarray, y: np.ndarray, what: str, angles: str) -> None:
    """The samples of a tabulated reference or a time series: finite, angles within
    +-:data:`MAX_ANGLE_DEG` (one-line errors naming ``what`` and ``angles``)."""
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError(f"{what} contains non-finite values")
    if np.any(np.abs(y) > MAX_ANGLE_DEG):
        raise ValueError(f"{angles} must lie within +-{MAX_ANGLE_DEG:g} deg, "
                         f"got {float(np.abs(y).max()):.6g}")


class TabulatedReference(Reference):
    """Periodic cubic spline through tabulated joint angles (degrees).

    Parameters
    ----------
    phase : array (n,)
        Sample positions in [0, 1) of the cycle (or in percent, if ``percent``), increasing,
        successive ones (and the last and the first, around the cycle) at least
        :data:`MIN_PHASE_GAP` (0.1 %) apart.
    angles_deg : array (n, 3)
        Hip, knee and ankle angles at those positions, finite and within +-:data:`MAX_ANGLE_DEG`.
    gait_period : float
        Seconds per cycle.
    """

    name = "tabulated"

    def __init__(self, phase, angles_deg, gait_period: float = 2.0, percent: bool = False) -> None:
        from scipy.interpolate import CubicSpline

        x = np.asarray(phase, dtype=float) * (0.01 if percent else 1.0)
        y = np.asarray(angles_deg, dtype=float)
        if y.ndim != 2 or y.shape[1] != 3 or y.shape[0] != x.shape[0] or x.shape[0] < 4:
            raise ValueError("angles_deg must be (n, 3) with n >= 4 matching phase")
        _check_samples(x, y, "tabulated reference", "angles_deg")
        if not (math.isfinite(gait_period) and gait_period > 0):
            raise ValueError(f"gait_period must be finite and > 0, got {gait_period!r}")
        if np.any(np.diff(x) <= 0) or x[0] < 0 or x[-1] > 1:
            raise ValueError("phase must increase strictly within [0, 1]")
        gaps = np.diff(x) if x[-1] >= 1.0 else np.append(np.diff(x), x[0] + 1.0 - x[-1])
        if gaps.min() < MIN_PHASE_GAP:
            raise ValueError(f"phase: successive samples must be at least {MIN_PHASE_GAP:g} of a cycle "
                             f"apart (0.1 %), got {float(gaps.min()):.3g}")
        if x[-1] < 1.0:  # close the cycle for a periodic spline
            x = np.append(x, x[0] + 1.0)
            y = np.vstack([y, y[:1]])
        elif not np.allclose(y[0], y[-1]):
            raise ValueError("first and last rows must be equal when the table covers the full cycle")
        self.gait_period = float(gait_period)
        t = (x - x[0]) * self.gait_period
        spline = CubicSpline(t, y * math.pi / 180.0, bc_type="periodic", axis=0)
        self.spline = spline
        self._t0 = x[0] * self.gait_period
        self.arrays = RefArrays(KIND_SPLINE, np.zeros(3), _DUMMY_F, _DUMMY_F, np.ones(3),
                                np.ascontiguousarray(t), np.ascontiguousarray(spline.c),
                                self.gait_period)

    @classmethod
    def from_csv(cls, path, gait_period: float = 2.0) -> TabulatedReference:
        """Read a CSV with a header and columns ``phase, hip, knee, ankle``.

        ``phase`` is in [0, 1) or, if its header is ``percent``, in [0, 100); a first column
        ``t`` makes it a time series (:func:`read_csv_reference`).
        """
        return read_csv_reference(path, gait_period)

    #: the shipped gait's name (``winter``, ...) when it is one, else None
    label: str | None = None

    def describe(self) -> dict:
        out = {"kind": self.name, "gait_period": self.gait_period, "knots": int(self.arrays.px.size)}
        return out if self.label is None else {**out, "name": self.label}


class TimeSeriesReference(TabulatedReference):
    """Cubic spline through a sampled time series of joint angles (degrees), any sampling rate.

    Periodic (a periodic spline, period ``t[-1] - t[0]``) when the last row's angles equal the
    first's; otherwise a not-a-knot spline defined on ``[0, t[-1] - t[0]]`` only, and
    :meth:`check_duration` refuses a longer episode.  Time is shifted so the first sample is
    at ``t = 0``.  Cubic, so q_d, dq_d and ddq_d are continuous and exact for the spline.

    Parameters
    ----------
    t : array (n,)
        Sample times (s), strictly increasing, successive ones at least :data:`MIN_SAMPLE_GAP` apart.
    angles_deg : array (n, 3)
        Hip, knee and ankle angles, finite and within +-:data:`MAX_ANGLE_DEG`.
    """

    def __init__(self, t, angles_deg, label: str | None = None) -> None:
        from scipy.interpolate import CubicSpline

        t = np.asarray(t, dtype=float)
        y = np.asarray(angles_deg, dtype=float)
        if y.ndim != 2 or y.shape[1] != 3 or t.ndim != 1 or y.shape[0] != t.shape[0] or t.shape[0] < 4:
            raise ValueError("a time series needs columns t, hip, knee, ankle and at least 4 rows")
        _check_samples(t, y, "time series", "angles")
        if np.diff(t).min() < MIN_SAMPLE_GAP:
            raise ValueError(f"t must increase by at least {MIN_SAMPLE_GAP:g} s per row, got a step of "
                             f"{float(np.diff(t).min()):.3g} s")
        self.periodic = bool(np.allclose(y[0], y[-1], rtol=0.0, atol=1e-9))
        self.gait_period = float(t[-1] - t[0])
        self.label = label
        self.source: str | None = None       # the CSV file it was read from, for messages
        ts = t - t[0]
        spline = CubicSpline(ts, y * math.pi / 180.0, bc_type="periodic" if self.periodic else "not-a-knot",
                             axis=0)
        self.spline = spline
        self._t0 = 0.0
        self.arrays = RefArrays(KIND_SPLINE, np.zeros(3), _DUMMY_F, _DUMMY_F, np.ones(3),
                                np.ascontiguousarray(ts), np.ascontiguousarray(spline.c), self.gait_period)

    def check_duration(self, duration: float) -> None:
        """Raise ValueError if ``duration`` (s) exceeds a non-periodic series' span."""
        if not self.periodic and duration > self.gait_period * (1.0 + 1e-12):
            what = self.label or self.source or "the time series"
            raise ValueError(f"reference {what}: covers {self.gait_period:g} s, shorter than the episode's "
                             f"duration {duration:g} s (give a duration <= {self.gait_period:g} s, or a "
                             f"periodic series, whose last row repeats its first)")

    def describe(self) -> dict:
        out = {"kind": self.name, "format": "timeseries", "periodic": self.periodic,
               "span": self.gait_period, "knots": int(self.arrays.px.size)}
        return out if self.label is None else {**out, "name": self.label}


def _read_rows(path: Path) -> tuple[list[str], np.ndarray]:
    """(lower-case header, float rows) of a CSV with a header; one-line errors name the file."""
    from exo_gym.sim import limits

    try:
        limits.check_file_size(path, "reference_mib", "reference")
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except FileNotFoundError:
        raise ValueError(f"reference {path} does not exist") from None
    except IsADirectoryError:
        raise ValueError(f"reference {path} is a folder, not a CSV file") from None
    except UnicodeDecodeError:
        raise ValueError(f"reference {path} is not a UTF-8 text file") from None
    except csv.Error as exc:
        raise ValueError(f"reference {path} is not a valid CSV file ({exc})") from None
    except OSError as exc:
        raise ValueError(f"reference {path} cannot be read ({exc.strerror or type(exc).__name__})") from None
    if len(rows) < 5:
        raise ValueError(f"{path}: need a header and at least 4 rows")
    header = [h.strip().lower() for h in rows[0]]
    try:
        data = np.array([[float(v) for v in r[:4]] for r in rows[1:] if r])
    except ValueError as exc:
        raise ValueError(f"reference {path}: {exc}") from None
    if data.ndim != 2 or data.shape[1] != 4:
        raise ValueError(f"reference {path}: every row needs 4 columns ({', '.join(header[:4])})")
    return header, data


def read_csv_reference(path, gait_period: float = 2.0, label: str | None = None) -> TabulatedReference:
    """A CSV reference: a phase table (first column ``phase`` in [0, 1) or ``percent``) or, when
    the first column is ``t`` or ``time``, a time series (:class:`TimeSeriesReference`).

    Columns after ``ankle`` (e.g. the SDs of a normative table) are ignored.
    """
    path = Path(path)
    header, data = _read_rows(path)
    try:
        if header[0] in ("t", "time"):
            series = TimeSeriesReference(data[:, 0], data[:, 1:4], label=label)
            series.source = str(path)
            return series
        ref = TabulatedReference(data[:, 0], data[:, 1:4], gait_period, percent=header[0] == "percent")
    except ValueError as exc:
        raise ValueError(f"reference {label or path}: {exc}") from None
    ref.label = label
    return ref


def make_reference(kind: str = "fourier", gait_period: float = 2.0, **kwargs) -> Reference:
    """Build a reference by name: ``fourier``, ``sine``, a shipped gait (``winter``,
    ``schwartz:<speed>``, ``opensim-subject01``: :func:`exo_gym.physics.gait.reference_names`)
    or a CSV path."""
    from exo_gym.physics import gait

    if isinstance(kind, Reference):
        return kind
    if kind == "fourier":
        return FourierGait(gait_period=gait_period, **kwargs)
    if kind == "sine":
        return SineReference(**kwargs)
    if isinstance(kind, str) and kind in gait.reference_names():
        return gait.named_reference(kind, gait_period)
    if isinstance(kind, (str, Path)) and str(kind).endswith(".csv"):
        return read_csv_reference(kind, gait_period=gait_period)
    raise ValueError(f"reference must be 'fourier', 'sine', one of {', '.join(gait.reference_names())} "
                     f"or a .csv path, got {kind!r}")
