"""The C export against the simulator: compiled with the system compiler, driven through ctypes.

Equality is measured per joint relative to the joint's peak torque over the episode,
``max_k |tau_C - tau_kernel| / max_k |tau_kernel|``, on the kernel's 10 s episodes:

* replay: the C controller is fed the measurements the kernel's controller saw, as
  ``exo-gym simulate --trace`` writes them (``q_meas``, ``dq_meas``: noisy, quantised and
  filtered on ``realistic``), and its command, clipped to the scenario's torque limit as
  the kernel clips, must equal the trace's command to 1e-9 (float64), for every built-in
  controller, from the default start (exactly on the reference) and 0.5 deg off it;
* closed loop (:func:`exo_gym.export.loop.closed_loop`): the simulator's plant, sensor
  and actuator around the compiled C controller;
* float32: closed-loop metrics within the tolerances below.

An episode that starts exactly on the reference has s = 0.0 exactly at step 0, where
sign(s) is decided by the last bit of dq_d(0): the kernel computes the reference and s
without fused multiply-adds, as the C does (``exo_gym._jit.NO_CONTRACT``), so both have
s(0) = 0.0 (:func:`test_stsmc_from_the_reference_equals_the_kernel`; the rounding itself is
held to plain IEEE arithmetic in ``test_rounding.py``).  The other comparisons start 0.5 deg off.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from exo_gym import fields as fl
from exo_gym.cli import main
from exo_gym.control.gainspace import GainSpace
from exo_gym.control.registry import controller_names, get_controller
from exo_gym.export.c import FAST_FLAGS, STRICT_FLAGS, CController, build_library, export_c, find_compiler
from exo_gym.export.check import peak_relative
from exo_gym.export.loop import closed_loop
from exo_gym.physics.model import LegParams
from exo_gym.sim.config import SimConfig

pytestmark = pytest.mark.skipif(find_compiler() is None, reason="no C compiler on this machine (set CC)")

#: the package's own controllers (a plug-in registered by another test is not ours to export)
BUILTIN = [c for c in controller_names()
           if getattr(get_controller(c).law, "py_func", get_controller(c).law).__module__
           .startswith("exo_gym.control.")]
SCENARIOS = ("nominal", "realistic")
#: the starts of the replay: on the reference (the default) and 0.5 deg off
STARTS = (0.0, 0.5)
EQ_FLAGS = STRICT_FLAGS + ("-O2",)
OFFSET = 0.5
SEED = 3
#: float32 closed loop against the float64 kernel: |dRMSE| per joint (deg), relative CI and EN
F32_RMSE_DEG = 0.1
F32_CI_REL = 0.05
F32_EN_REL = 0.02


def _limit(cfg) -> np.ndarray:
    return cfg.cfg[fl.cfg_slice("tau_max")]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """(controller, float32) -> library of the default export (Table 3, Fourier, Ts 2 ms)."""
    cache = {}

    def get(ctrl: str, f32: bool = False):
        if (ctrl, f32) not in cache:
            d = tmp_path_factory.mktemp(f"{ctrl}_{'f32' if f32 else 'f64'}")
            export_c(SimConfig(controller=ctrl), None, float32=f32).write(d)
            cache[ctrl, f32] = build_library(d, EQ_FLAGS)
        return cache[ctrl, f32]

    return get


@pytest.fixture(scope="module")
def episode():
    cache = {}

    def get(ctrl: str, scenario: str):
        if (ctrl, scenario) not in cache:
            cfg = SimConfig(controller=ctrl, scenario=scenario, initial_offset_deg=OFFSET)
            cache[ctrl, scenario] = cfg, cfg.run(None, seed=SEED, record=True)
        return cache[ctrl, scenario]

    return get


def _trace(tmp_path, ctrl: str, scenario: str, offset: float, duration: float = 10.0):
    """``exo-gym simulate --trace``: (columns t, q_meas (3), dq_meas (3), tau (3); its sidecar)."""
    trace = tmp_path / f"{ctrl}-{scenario}-{offset}.csv"
    argv = ["simulate", "--controller", ctrl, "--scenario", scenario, "--seed", str(SEED), "--duration",
            str(duration), "--initial-offset", str(offset), "--trace", str(trace)]
    assert main(argv) == 0
    with trace.open() as fh:
        rows = list(csv.reader(fh))
    side = json.loads(trace.with_suffix(".json").read_text())
    return np.array([[float(v) for v in r] for r in rows[1:]]), side


def test_every_builtin_controller_has_c_code_and_exports_from_the_cli(tmp_path):
    from exo_gym.control.registry import PAPER_CONTROLLERS

    assert set(PAPER_CONTROLLERS) < set(BUILTIN)
    assert {"smc_lpf", "irc", "ctc"} <= set(BUILTIN)
    for c in BUILTIN:
        assert get_controller(c).c_code is not None, c
        out = tmp_path / c
        assert main(["export", "--target", "c", "--controller", c, "--out", str(out)]) == 0
        assert json.loads((out / "export.json").read_text())["controller"] == c
        build_library(out, EQ_FLAGS)


def test_cli_refuses_a_controller_without_c_code_in_one_line(tmp_path, capsys, monkeypatch):
    """A plug-in that brings no C (here smc with its C taken away) is refused: exit 2, one line."""
    from exo_gym.control import registry

    spec = registry.get_controller("smc")
    monkeypatch.setitem(registry._REGISTRY, "smc", dataclasses.replace(spec, c_code=None))
    assert main(["export", "--target", "c", "--controller", "smc", "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "smc" in err and "C" in err, err
    assert not (tmp_path / "c").exists() or not any((tmp_path / "c").iterdir())   # nothing written


@pytest.mark.parametrize("f32", [False, True], ids=["float64", "float32"])
@pytest.mark.parametrize("ctrl", BUILTIN)
def test_compiles_warning_free_strict_and_fast_math(ctrl, f32, tmp_path):
    cfg = SimConfig(controller=ctrl, irc_method="euler" if f32 else "zoh")
    export_c(cfg, None, float32=f32).write(tmp_path)
    for i, flags in enumerate((STRICT_FLAGS, FAST_FLAGS)):
        build_library(tmp_path, flags, name=f"lib{i}.so")   # raises on any compiler output


@pytest.mark.parametrize("f32", [False, True], ids=["float64", "float32"])
def test_generated_code_is_self_contained(f32, tmp_path):
    ex = export_c(SimConfig(controller="smc_irc", reference="sine"), None, float32=f32)
    ex.write(tmp_path)
    includes = re.findall(r"#include\s*(\S+)", ex.header + ex.source)
    assert includes == ["<math.h>", '"exo_controller.h"']
    # at file scope, `static` only for read-only tables and functions: no mutable globals
    for line in ex.source.splitlines():
        if line.startswith("static"):
            assert line.startswith("static const") or "(" in line, line
    if f32:
        assert not re.search(r"\bdouble\b", ex.header + ex.source)
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("no nm to list the object's undefined symbols")
    obj = tmp_path / "exo_controller.o"
    src = str(tmp_path / "exo_controller.c")
    subprocess.run([find_compiler(), *STRICT_FLAGS, "-O2", "-c", "-o", str(obj), src], check=True,
                   capture_output=True)
    undefined = set(subprocess.run([nm, "-u", str(obj)], capture_output=True, text=True, check=True)
                    .stdout.split()) - {"U"}
    # libm only (the compiler merges sin and cos of one angle into libm's sincos)
    allowed = {f + s for f in ("sin", "cos", "sincos", "sqrt", "fabs", "floor", "tanh", "exp")
               for s in ("", "f")}
    assert undefined <= allowed, undefined - allowed


@pytest.mark.parametrize("offset", STARTS, ids=["on-reference", "0.5deg-off"])
@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("ctrl", BUILTIN)
def test_simulate_trace_replay_equals_kernel_float64(ctrl, scenario, offset, built, tmp_path):
    """The C controller on an ``exo-gym simulate --trace``'s measurements gives its torques."""
    data, side = _trace(tmp_path, ctrl, scenario, offset)
    cfg = SimConfig(controller=ctrl, scenario=scenario)
    assert data.shape == (cfg.n_steps, 10)          # the whole 10 s episode, no failure
    assert side["controller"] == ctrl and side["scenario"] == scenario
    tau = CController(built(ctrl)).replay(data[:, 1:4], data[:, 4:7], cfg.dt)
    lim = _limit(cfg)
    # ST-SMC chatters between the limits on realistic: still, most samples compare the law itself
    assert np.mean(np.abs(tau) < lim) > 0.4
    assert peak_relative(np.clip(tau, -lim, lim), data[:, 7:10]) < 1e-9


def test_stsmc_from_the_reference_equals_the_kernel(built):
    """Started exactly on the reference, the kernel's s(0) is exactly 0.0, so sign(s(0)) = 0 and the
    integrator's first step is 0.  The C's s(0) is 0.0 too: had it been +-1e-16 (a fused multiply-add
    in dq_d(0) on one side only), v would keep an offset of Ts k2 = 0.04-0.06 Nm for the whole run."""
    cfg = SimConfig(controller="stsmc")
    res = cfg.run(None, seed=SEED, record=True)
    assert np.all(res.s[0] == 0.0)
    c = CController(built("stsmc"))
    tau = c.replay(res.q_meas, res.dq_meas, cfg.dt)
    k2 = get_controller("stsmc").table3().per_joint("k2")
    tie = cfg.dt * k2 / np.max(np.abs(res.tau), axis=0)    # what a first step of +-Ts k2 would leave
    assert np.all(tie > 1e-4)
    assert peak_relative(tau, res.tau) < 1e-12


def test_irc_inner_loop_on_a_flexible_transmission(tmp_path):
    """``stress`` (series-elastic transmission): the inner loop acts; the device writes the
    transmission and the motor encoder into ``c->in`` and the C equals the kernel to 1e-9."""
    cfg = SimConfig(controller="irc", scenario="stress", duration=2.0, initial_offset_deg=OFFSET)
    st, pv, exo, noise, _ = cfg.episode_inputs(SEED)
    rec = np.zeros((len(fl.REC_FIELDS), cfg.n_steps, 3))
    motor = np.zeros((cfg.n_steps, 6))
    g = cfg.gains_array(None)[1]
    for k in range(cfg.n_steps):      # one step at a time: the motor encoder the law reads at k
        motor[k] = st[fl.S_X + 9:fl.S_X + 15]
        cfg.kernel.run_segment(st, k + 1, cfg.cfg, g, pv, cfg.nom_vec, exo, noise, cfg.ref_args(), rec)
    assert st[fl.S_FAIL] == 0.0
    export_c(cfg, None).write(tmp_path)
    c = CController(build_library(tmp_path, EQ_FLAGS))
    assert c.inputs.shape == (15,)          # kt, bt, jm, theta_m, dtheta_m per joint
    trans = np.concatenate([cfg.cfg[fl.cfg_slice(n)] for n in ("kt", "bt", "jm")])
    assert np.all(trans > 0.0)
    c.inputs[0:9] = trans
    tau = np.empty((cfg.n_steps, 3))
    for k in range(cfg.n_steps):
        c.inputs[9:15] = motor[k]
        tau[k] = c.step(k * cfg.dt, rec[5, k], rec[6, k])
    lim = _limit(cfg)
    assert peak_relative(np.clip(tau, -lim, lim), rec[3]) < 1e-9
    # the inner loop did act: after exo_ctrl_init (kt = 0, rigid) the outer SMC alone differs
    c.init()
    assert np.all(c.inputs == 0.0)
    rigid = np.array([c.step(k * cfg.dt, rec[5, k], rec[6, k]) for k in range(cfg.n_steps)])
    assert peak_relative(np.clip(rigid, -lim, lim), rec[3]) > 1e-2


@pytest.mark.parametrize("ctrl", BUILTIN)
def test_closed_loop_float64(ctrl, built, episode):
    """Realistic: the encoder's quantisation keeps the loops in step, torques equal to 1e-9.
    Nominal: the boundary-layer loop amplifies rounding (the kernel perturbed by 1e-12 deg
    moves as much), so only the metrics are compared, to 1e-4."""
    c = CController(built(ctrl))
    for scenario, tol in (("realistic", 1e-9), ("nominal", 1e-4)):
        cfg, res = episode(ctrl, scenario)
        c.init()
        out = closed_loop(cfg, c.step, seed=SEED)
        m, m0 = out["metrics"], res.metrics
        assert not m.failed and out["tau"].shape == res.tau.shape
        for key in ("rmse_deg", "chattering_index", "control_energy"):
            np.testing.assert_allclose(getattr(m, key), getattr(m0, key), rtol=tol,
                                       err_msg=f"{scenario} {key}")
        if scenario == "realistic":
            assert peak_relative(out["tau"], res.tau) < 1e-9


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("ctrl", BUILTIN)
def test_float32_metrics_within_tolerance(ctrl, scenario, built, episode):
    cfg, res = episode(ctrl, scenario)
    c = CController(built(ctrl, True), float32=True)
    lim = _limit(cfg)
    assert peak_relative(np.clip(c.replay(res.q_meas, res.dq_meas, cfg.dt), -lim, lim), res.tau) < 1e-2
    c.init()
    m, m0 = closed_loop(cfg, c.step, seed=SEED)["metrics"], res.metrics
    assert not m.failed
    assert np.all(np.abs(m.rmse_deg - m0.rmse_deg) < F32_RMSE_DEG)
    assert np.all(np.abs(m.chattering_index / m0.chattering_index - 1) < F32_CI_REL)
    assert np.all(np.abs(m.control_energy / m0.control_energy - 1) < F32_EN_REL)


def test_gains_changed_on_the_device_match_the_kernel_schedule(tmp_path):
    """New gains every 10 steps (the env's decision interval): the kernel recomputes the IRC filter
    per segment, the C code in exo_ctrl_set_gains; filter state carries over in both."""
    cfg = SimConfig(controller="smc_irc", scenario="realistic", duration=2.0, initial_offset_deg=OFFSET)
    space = GainSpace("smc_irc", params="all")
    rng = np.random.default_rng(0)
    schedule = space.to_array(rng.uniform(-0.6, 0.6, (cfg.n_steps // 10, space.dim)))
    st, pv, exo, noise, _ = cfg.episode_inputs(SEED)
    rec = np.zeros((len(fl.REC_FIELDS), cfg.n_steps, 3))
    for i, g in enumerate(schedule):
        cfg.kernel.run_segment(st, 10 * (i + 1), cfg.cfg, g, pv, cfg.nom_vec, exo, noise, cfg.ref_args(), rec)
    assert st[fl.S_FAIL] == 0.0
    export_c(cfg, None).write(tmp_path)
    c = CController(build_library(tmp_path, EQ_FLAGS))
    tau = np.empty((cfg.n_steps, 3))
    for k in range(cfg.n_steps):
        if k % 10 == 0:
            c.set_gains(schedule[k // 10])
        tau[k] = c.step(k * cfg.dt, rec[5, k], rec[6, k])
    lim = _limit(cfg)
    assert peak_relative(np.clip(tau, -lim, lim), rec[3]) < 1e-9


def _table_csv(path):
    """A tabulated gait (degrees) sampled from the Fourier reference, 40 rows."""
    phase = np.arange(40) / 40
    q = np.degrees(SimConfig().ref.evaluate(phase * 2.0)[0])
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["phase", "hip", "knee", "ankle"])
        w.writerows([[p, *row] for p, row in zip(phase, q, strict=True)])
    return path


def test_cli_export_of_a_tuning_result_with_its_settings(tmp_path):
    """exo-gym export --gains result.json: controller, reference and dt from the result's settings."""
    result = tmp_path / "result.json"
    gains = {"lam": [50.0, 55.0, 45.0], "k1": 8.0, "k2": [15.0, 25.0, 18.0]}
    result.write_text(json.dumps({"gains": gains, "settings": {
        "controller": "stsmc", "reference": {"kind": "sine"}, "dt": 0.002, "irc_method": "zoh"}}))
    out = tmp_path / "c"
    assert main(["export", "--gains", str(result), "--target", "c", "--out", str(out)]) == 0
    meta = json.loads((out / "export.json").read_text())
    assert meta["controller"] == "stsmc" and meta["reference"]["kind"] == "sine"
    assert meta["gains"]["k1"] == 8.0
    c = CController(build_library(out, EQ_FLAGS))
    cfg = SimConfig(controller="stsmc", reference="sine", scenario="realistic", initial_offset_deg=OFFSET)
    res = cfg.run(gains, seed=SEED, record=True)
    lim = _limit(cfg)
    assert peak_relative(np.clip(c.replay(res.q_meas, res.dq_meas, cfg.dt), -lim, lim), res.tau) < 1e-9


def test_cli_export_spline_reference_nominal_model_euler_filter(tmp_path):
    """Tabulated (spline) reference, a nominal model with friction and payload, the Euler filter,
    the anatomical convention and Ts = 1 ms: all baked in, all equal."""
    csv_path = _table_csv(tmp_path / "gait.csv")
    nominal = LegParams(fv=(0.3, 0.2, 0.1), fc=(0.4, 0.2, 0.1)).with_payload(0.4)
    nom_file = tmp_path / "nominal.json"
    nom_file.write_text(json.dumps(nominal.to_dict()))
    out = tmp_path / "c"
    args = ["export", "--target", "c", "--controller", "smc_irc", "--reference", str(csv_path), "--nominal",
            str(nom_file), "--irc-method", "euler", "--convention", "anatomical", "--dt", "0.001",
            "--wn", "80", "--out", str(out)]
    assert main(args) == 0
    c = CController(build_library(out, EQ_FLAGS))
    cfg = SimConfig(controller="smc_irc", reference=str(csv_path), nominal=nominal, irc_method="euler",
                    convention="anatomical", dt=0.001, duration=3.0, scenario="realistic",
                    initial_offset_deg=OFFSET)
    res = cfg.run({"wn": 80.0}, seed=SEED, record=True)
    assert res.tau.shape == (cfg.n_steps, 3)
    lim = _limit(cfg)
    assert peak_relative(np.clip(c.replay(res.q_meas, res.dq_meas, cfg.dt), -lim, lim), res.tau) < 1e-9


def test_controller_without_c_code_is_refused_in_one_line():
    cfg = SimConfig(controller="smc")
    cfg.spec = dataclasses.replace(cfg.spec, c_code=None)      # a plug-in that brings no C
    with pytest.raises(ValueError, match=r"^controller smc has no C code \(ControllerSpec.c_code\)") as exc:
        export_c(cfg)
    assert "\n" not in str(exc.value)


def test_simulate_trace_replays_in_c(tmp_path, built):
    """exo-gym simulate --trace: t = k dt exactly, every number round-trips, and the exported
    controller run on the trace's measurements gives the trace's torques."""
    trace = tmp_path / "trace.csv"
    argv = ["simulate", "--controller", "smc_irc", "--scenario", "realistic", "--seed", str(SEED),
            "--duration", "2", "--initial-offset", str(OFFSET), "--trace", str(trace)]
    assert main(argv) == 0
    with trace.open() as fh:
        rows = list(csv.reader(fh))
    header, data = rows[0], np.array([[float(v) for v in r] for r in rows[1:]])
    assert header[:2] == ["t", "q_meas_hip"] and len(header) == 10
    cfg = SimConfig(controller="smc_irc", scenario="realistic", duration=2.0, initial_offset_deg=OFFSET)
    res = cfg.run(None, seed=SEED, record=True)
    assert data.shape == (cfg.n_steps, 10)
    assert all(data[k, 0] == k * cfg.dt for k in range(cfg.n_steps))
    np.testing.assert_array_equal(data[:, 1:4], res.q_meas)
    np.testing.assert_array_equal(data[:, 4:7], res.dq_meas)
    np.testing.assert_array_equal(data[:, 7:10], res.tau)
    side = json.loads(trace.with_suffix(".json").read_text())
    assert side["controller"] == "smc_irc" and side["seed"] == SEED and side["dt"] == cfg.dt
    assert side["scenario"] == "realistic" and side["rows"] == cfg.n_steps and side["columns"] == header
    c = CController(built("smc_irc"))
    tau = np.array([c.step(data[k, 0], data[k, 1:4], data[k, 4:7]) for k in range(cfg.n_steps)])
    lim = _limit(cfg)
    assert peak_relative(np.clip(tau, -lim, lim), data[:, 7:10]) < 1e-9


@pytest.mark.parametrize("f32", [False, True], ids=["float64", "float32"])
def test_docs_interrupt_example_compiles(f32, tmp_path):
    """The 500 Hz interrupt of docs/deploying.md compiles against an export, warning-free."""
    text = (Path(__file__).resolve().parents[2] / "docs" / "deploying.md").read_text()
    block = re.search(r"```c\n(/\* isr_example\.c.*?)```", text, re.S).group(1)
    export_c(SimConfig(controller="smc_irc"), None, float32=f32).write(tmp_path)
    (tmp_path / "isr_example.c").write_text(block)
    done = subprocess.run([find_compiler(), *STRICT_FLAGS, "-c", "-o", str(tmp_path / "isr.o"),
                           str(tmp_path / "isr_example.c")], capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 0 and not done.stderr.strip(), done.stderr


def test_cli_check_reports_the_equality(tmp_path):
    out = tmp_path / "c"
    assert main(["export", "--controller", "smc", "--target", "c", "--out", str(out), "--check"]) == 0
    res = json.loads((out / "check.json").read_text())
    for scenario in ("nominal", "realistic"):
        assert res[scenario]["replay_tau_rel"] < 1e-9 and not res[scenario]["failed"]
    assert res["realistic"]["loop_tau_rel"] < 1e-9


def test_cli_check_with_a_relative_out(tmp_path, monkeypatch):
    """The compiler runs inside the output folder: a relative --out must still resolve."""
    monkeypatch.chdir(tmp_path)
    assert main(["export", "--controller", "stsmc", "--target", "c", "--out", "rel/c", "--check"]) == 0
    check = json.loads((tmp_path / "rel" / "c" / "check.json").read_text())
    assert check["realistic"]["replay_tau_rel"] < 1e-9
