"""The shipped measured gaits and CSV time series: names, stride times, sign conventions,
joint limits, the spline through the samples, and the refusals."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from exo_gym.physics.gait import (
    DATA_DIR,
    SCHWARTZ_SPEEDS,
    expand_reference_set,
    named_reference,
    reference_names,
    sources,
)
from exo_gym.physics.reference import TimeSeriesReference, make_reference, read_csv_reference
from exo_gym.sim.config import SimConfig
from exo_gym.sim.scenario import Scenario

ROOT = Path(__file__).resolve().parents[2]
NAMES = ["winter", *[f"schwartz:{s}" for s in SCHWARTZ_SPEEDS], "opensim-subject01"]


def _csv(name):
    """The shipped file of ``name`` read by numpy, independently of the package's reader."""
    return np.loadtxt(DATA_DIR / sources()[name]["file"], delimiter=",", skiprows=1)


def _cycle(ref, n=4000):
    """Phase in [0, 1) and q_d (deg) over one period (the span of a time series)."""
    period = ref.arrays.period
    t = np.linspace(0.0, period, n, endpoint=False)
    return t / period, np.degrees(ref.evaluate(t)[0])


def test_names_are_the_shipped_files():
    assert list(reference_names()) == NAMES
    for name in NAMES:
        s = sources()[name]
        assert (DATA_DIR / s["file"]).is_file()
        for key in ("source", "licence", "citation", "units", "convention", "stride_time_s"):
            assert key in s, (name, key)


@pytest.mark.parametrize("name", NAMES)
def test_period_is_the_stated_stride_time(name):
    ref = make_reference(name, gait_period=1.3)
    stated = sources()[name]["stride_time_s"]
    if name == "opensim-subject01":         # a time series: its own span, 60 Hz
        t = _csv(name)[:, 0]
        assert ref.arrays.period == pytest.approx(t[-1] - t[0], abs=1e-12)
        assert np.allclose(np.diff(t), 1 / 60, atol=1e-5)
    elif stated is None:                    # Schwartz: no stride time in the source
        assert ref.arrays.period == 1.3
    else:
        assert ref.arrays.period == stated
    if name == "winter":                    # the 1.14 s stride at 1.325 m/s
        assert abs(stated - 1.14) < 0.01 and sources()[name]["speed_m_s"] == pytest.approx(1.325)


@pytest.mark.parametrize("name", NAMES)
def test_spline_passes_through_the_samples(name):
    data = _csv(name)
    ref = make_reference(name, gait_period=1.2)
    if name == "opensim-subject01":     # t = span is the kernel's wrap to 0: the last sample from below
        data, t = data[:-1], data[:-1, 0]
        last = np.degrees(ref.evaluate([_csv(name)[-1, 0] * (1 - 1e-14)])[0][0])
        np.testing.assert_allclose(last, _csv(name)[-1, 1:4], atol=1e-6)
    else:
        t = data[:, 0] / 100 * ref.arrays.period
    np.testing.assert_allclose(np.degrees(ref.evaluate(t)[0]), data[:, 1:4], atol=1e-9)


@pytest.mark.parametrize("name", NAMES)
def test_derivatives_match_finite_differences(name):
    ref = make_reference(name, gait_period=1.2)
    t = np.random.default_rng(1).uniform(0.01, ref.arrays.period - 0.01, 300)
    h = 1e-6
    q, dq, ddq = ref.evaluate(t)
    qp, dqp, _ = ref.evaluate(t + h)
    qm, dqm, _ = ref.evaluate(t - h)
    np.testing.assert_allclose(dq, (qp - qm) / (2 * h), atol=1e-5 * np.abs(dq).max())
    np.testing.assert_allclose(ddq, (dqp - dqm) / (2 * h), atol=1e-4 * np.abs(ddq).max())


def test_winter_knee_flexes_60_to_70_deg_in_swing():
    phase, q = _cycle(make_reference("winter"))
    k = int(np.argmax(q[:, 1]))
    assert 60.0 <= q[k, 1] <= 70.0 and 0.60 <= phase[k] <= 0.75
    # the loading-response flexion of stance (about 15 % of the cycle), then near-extension
    early = phase < 0.3
    assert 10.0 < q[early, 1].max() < 25.0 and q[:, 1].min() > -10.0
    # plantarflexion positive: the ankle's largest value is push-off, just after 60 %
    a = int(np.argmax(q[:, 2]))
    assert 15.0 < q[a, 2] and 0.55 <= phase[a] <= 0.70
    # hip flexion positive: flexed at heel strike, extended at the end of stance
    assert q[0, 0] > 15.0 and 0.4 <= phase[int(np.argmin(q[:, 0]))] <= 0.6


@pytest.mark.parametrize("speed", SCHWARTZ_SPEEDS)
def test_schwartz_signs(speed):
    phase, q = _cycle(make_reference(f"schwartz:{speed}"))
    k = int(np.argmax(q[:, 1]))
    assert 40.0 <= q[k, 1] <= 70.0 and 0.65 <= phase[k] <= 0.80
    # dorsiflexion negative: the most dorsiflexed ankle is in stance, the shank rolling over the foot
    a = int(np.argmin(q[:, 2]))
    assert q[a, 2] < -5.0 and 0.25 <= phase[a] <= 0.55
    assert q[0, 0] > 25.0                                      # flexed hip (with pelvic tilt) at contact


def test_schwartz_knee_swing_grows_with_speed():
    peaks = [_cycle(make_reference(f"schwartz:{s}"))[1][:, 1].max() for s in SCHWARTZ_SPEEDS]
    assert peaks[0] < peaks[1] < peaks[2]


def test_opensim_knee_flexes_in_swing():
    _, q = _cycle(make_reference("opensim-subject01"))
    assert 60.0 <= q[:, 1].max() <= 75.0 and q[:, 1].min() > -10.0


@pytest.mark.parametrize("name", NAMES)
def test_within_the_default_joint_limits(name):
    sc = Scenario()
    _, q = _cycle(make_reference(name, gait_period=1.2), 20000)
    assert np.all(q >= np.array(sc.rom_lower_deg)) and np.all(q <= np.array(sc.rom_upper_deg))


def test_reference_sets():
    assert expand_reference_set("schwartz:*") == [f"schwartz:{s}" for s in SCHWARTZ_SPEEDS]
    assert expand_reference_set("winter, fourier") == ["winter", "fourier"]
    with pytest.raises(ValueError, match="matches none"):
        expand_reference_set("nope:*")
    with pytest.raises(ValueError, match="at least one"):
        expand_reference_set("winter,")


def test_unknown_name_lists_the_names():
    with pytest.raises(ValueError, match="winter, schwartz:very-slow"):
        make_reference("schwartz:brisk")
    with pytest.raises(ValueError, match="one of winter"):
        named_reference("fourier")


# --- CSV time series ---------------------------------------------------------------------------

def _series(path: Path, t, y, header="t"):
    rows = [",".join(repr(float(v)) for v in (ti, *yi)) for ti, yi in zip(t, y, strict=True)]
    path.write_text("\n".join([f"{header},hip,knee,ankle", *rows]) + "\n")
    return path


def _smooth(t, period):
    x = 2 * math.pi * np.asarray(t) / period
    return np.stack([10 + 20 * np.sin(x), 30 - 25 * np.cos(x), -5 + 8 * np.sin(2 * x)], axis=1)


def test_time_series_periodic_when_last_row_repeats_first(tmp_path):
    t = np.linspace(0.0, 1.25, 126)          # 100 Hz, one whole period of a smooth gait
    ref = read_csv_reference(_series(tmp_path / "p.csv", t + 3.0, _smooth(t, 1.25), "time"))
    assert isinstance(ref, TimeSeriesReference) and ref.periodic and ref.arrays.period == pytest.approx(1.25)
    tt = np.linspace(0.0, 10.0, 777)
    # periodic: beyond its span it repeats, and it follows the sampled function closely
    np.testing.assert_allclose(ref.evaluate(tt)[0], ref.evaluate(tt % 1.25)[0], atol=1e-12)
    np.testing.assert_allclose(np.degrees(ref.evaluate(tt)[0]), _smooth(tt, 1.25), atol=2e-3)
    SimConfig(controller="smc", reference=str(tmp_path / "p.csv"), duration=10.0)   # accepted


def test_time_series_not_periodic_refuses_a_longer_episode(tmp_path):
    t = np.linspace(0.0, 1.0, 61)
    path = _series(tmp_path / "n.csv", t, _smooth(t, 1.7))
    ref = read_csv_reference(path)
    assert not ref.periodic and ref.arrays.period == pytest.approx(1.0)
    SimConfig(controller="smc", reference=str(path), duration=1.0)
    with pytest.raises(ValueError, match=r"covers 1 s, shorter than the episode's duration 2 s"):
        SimConfig(controller="smc", reference=str(path), duration=2.0)
    with pytest.raises(ValueError, match="opensim-subject01: covers 2.5 s"):
        SimConfig(controller="smc", reference="opensim-subject01", duration=10.0)


@pytest.mark.parametrize("t, msg", [
    ([0.0, 0.1, 0.1, 0.3, 0.4], "increase by at least"),
    ([0.0, 0.1, 0.2], "at least 4 rows"),
    ([0.0, 0.1, float("nan"), 0.3, 0.4], "non-finite"),
])
def test_time_series_refusals(tmp_path, t, msg):
    path = _series(tmp_path / "bad.csv", t, np.zeros((len(t), 3)))
    with pytest.raises(ValueError, match=msg):
        read_csv_reference(path)


# --- the converter -----------------------------------------------------------------------------

def _converter():
    spec = importlib.util.spec_from_file_location("gait_data", ROOT / "scripts" / "gait_data.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_converter_signs_opensim_and_schwartz(tmp_path):
    conv = _converter()
    mot = tmp_path / "walk.mot"
    mot.write_text("Coordinates\nversion=1\nendheader\n"
                   "time\tpelvis_tilt\thip_flexion_r\tknee_angle_r\tankle_angle_r\n"
                   "0.5\t1\t20\t-60\t10\n0.6\t1\t-10\t-5\t-15\n")
    np.testing.assert_allclose(conv.opensim(mot), [[0.0, 20, 60, -10], [0.1, -10, 5, 15]])
    curve = {"X": [[p, -p - 1.0, -p + 1.0] for p in range(0, 102, 2)]}   # mean -p, SD 1
    js = tmp_path / "s.json"
    js.write_text(json.dumps({"Schwartz2008": {"Free": {"HipAngles": curve, "KneeAngles": curve,
                                                        "AnkleAngles": curve}}}))
    rows = conv.schwartz(js, "free")
    assert rows.shape == (50, 7) and rows[-1, 0] == 98.0            # the 100 % row dropped
    p = rows[:, 0]
    np.testing.assert_allclose(rows[:, 1:4], np.stack([-p, -p, p], 1))   # ankle dorsiflexion -> -
    np.testing.assert_allclose(rows[:, 4:], 1.0)


@pytest.mark.parametrize("name", NAMES)
def test_tracked_within_the_joint_limits(name):
    """The joint-limit channel at its defaults: the leg tracking each measured gait never reaches an
    end stop (time beyond the limits 0 on every joint)."""
    wearer = Scenario(name="wearer", joint_limits=True)
    m = SimConfig("smc", scenario=wearer, reference=name, duration=2.5, gait_period=1.1).run(seed=0).metrics
    assert not m.failed and np.all(m.rom_time_s == 0.0) and np.all(m.rom_peak_deg == 0.0)


def test_converter_reads_winter_table(tmp_path, monkeypatch):
    """Winter's MATLAB table through a stand-in for the mat-io reader: OpenSim signs to the model's,
    the 50 samples at 0, 2, ..., 98 % of the stride, the stride time and speed from the table."""
    import sys
    import types

    n = 50
    phase = np.arange(n) / n
    rad = {"hip_flexion_r": 0.3 * np.cos(2 * np.pi * phase), "knee_angle_r": -1.1 * np.sin(np.pi * phase),
           "ankle_angle_r": 0.2 * np.sin(2 * np.pi * phase), "dur": np.array([1.25]),
           "speed": np.array([1.4])}
    table = {"name": [[k] for k in rad], "mean": [v[:, None] for v in rad.values()]}
    variables = np.empty((1, 1), dtype=object)
    variables[0, 0] = table
    fake = types.SimpleNamespace(load_from_mat=lambda path: {"dataStruct": {"variables": variables}})
    monkeypatch.setitem(sys.modules, "matio", fake)
    rows, stride, speed = _converter().winter(tmp_path / "Winter_normal.mat")
    assert (stride, speed) == (1.25, 1.4)
    np.testing.assert_allclose(rows[:, 0], 100 * phase)
    np.testing.assert_allclose(rows[:, 1:], np.degrees(np.stack(
        [rad["hip_flexion_r"], -rad["knee_angle_r"], -rad["ankle_angle_r"]], 1)))
