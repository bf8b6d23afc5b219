"""Fault injection for ``exo-gym export`` (issue 28, second round): files that are not what they
claim, numbers the chosen precision cannot hold, options that do not belong to the target.

Every case ends in ONE line ``exo-gym export: error: ...`` naming what is wrong, exit status 2,
no traceback, no "internal error", and nothing written."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from exo_gym.cli import main
from tests.cli.faults import refused

pytestmark = pytest.mark.filterwarnings("ignore")


def _refused(argv: list[str], words: list[str], tmp: Path, capsys) -> str:
    """:func:`tests.cli.faults.refused` under ``tmp`` (dot files aside): no file written, no folder made."""
    return refused(argv, words, capsys, tmp, ignore_hidden=True, no_new_paths=True)


# --- gains files: a boolean is not a number ---------------------------------------------------------

@pytest.mark.parametrize("value", [True, False, [1.0, True, 2.0]], ids=["true", "false", "per-joint"])
def test_boolean_gain_in_a_file_is_refused(value, tmp_path, capsys):
    g = tmp_path / "gains.json"
    g.write_text(json.dumps({"controller": "smc", "gains": {"lam": value}}))
    for cmd in (["export", "--target", "c", "--out", str(tmp_path / "x")], ["simulate", "--duration", "0.1"]):
        # the file and the gain named; not even an empty --out folder made
        refused([*cmd, "--controller", "smc", "--gains", str(g)], [f"gains file {g}", "gain lam"], capsys,
                tmp_path, no_new_paths=True)


@pytest.mark.parametrize("value", [True, (1.0, 2.0, False)])
def test_boolean_gain_in_the_api_is_refused(value):
    from exo_gym.control.registry import make_gains

    with pytest.raises(ValueError, match="gain lam must be a number"):
        make_gains("smc", {"lam": value})
    with pytest.raises(ValueError, match="gain lam must be a number"):
        make_gains("smc").replace(lam=value)


# --- output folder ---------------------------------------------------------------------------------

@pytest.mark.parametrize("out", ["", "  "], ids=["empty", "blank"])
def test_empty_out_is_refused_not_runs_export(out, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _refused(["export", "--target", "c", "--out", out], ["--out"], tmp_path, capsys)
    assert not (tmp_path / "runs").exists()



def test_empty_model_is_refused_not_the_working_folder(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _refused(["export", "--target", "onnx", "--model", "", "--out", str(tmp_path / "o")], ["--model"],
             tmp_path, capsys)
    assert not (tmp_path / "o").exists()

# --- options of the other target are refused, not ignored ------------------------------------------

@pytest.mark.parametrize("extra,word", [(["--float32"], "--float32"), (["--check"], "--check"),
                                        (["--K", "5"], "--K"), (["--dt", "0.001"], "--dt"),
                                        (["--controller", "smc"], "--controller")],
                         ids=["float32", "check", "gain", "dt", "controller"])
def test_c_option_with_target_onnx_is_refused(extra, word, tmp_path, capsys):
    _refused(["export", "--target", "onnx", "--model", str(tmp_path / "none"), *extra,
              "--out", str(tmp_path / "o")], [word, "--target c"], tmp_path, capsys)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("extra,word", [(["--model", "x"], "--model"),
                                        (["--trust-pickle"], "--trust-pickle")])
def test_onnx_option_with_target_c_is_refused(extra, word, tmp_path, capsys):
    _refused(["export", "--target", "c", *extra, "--out", str(tmp_path / "o")], [word, "--target onnx"],
             tmp_path, capsys)
    assert not (tmp_path / "o").exists()


# --- numbers the chosen precision cannot hold ------------------------------------------------------

@pytest.mark.parametrize("gain", [["--K", "1e300"], ["--K", "3.5e38"], ["--phi", "1e-50"], ["--phi", "1e-40"],
                                  ["--lam", "1,1e39,1"]],
                         ids=["K-1e300", "K-above-max", "phi-zero", "phi-subnormal", "lam-knee"])
def test_float32_refuses_what_float32_cannot_hold(gain, tmp_path, capsys):
    line = _refused(["export", "--target", "c", "--controller", "smc", "--float32", *gain,
                     "--out", str(tmp_path / "o")], ["--float32", f"gain {gain[0][2:]}", "float32"],
                    tmp_path, capsys)
    assert "3.402823e+38" in line and "1.175494e-38" in line       # the allowed range


def test_float32_limits_are_the_edges(tmp_path, capsys):
    """The largest and the smallest normal float32 are written, as float literals that parse back."""
    import re

    import numpy as np

    from exo_gym.export.c import build_library, find_compiler

    big, tiny = float(np.finfo(np.float32).max), float(np.finfo(np.float32).tiny)
    assert main(["export", "--target", "c", "--controller", "smc", "--float32", "--K", repr(big),
                 "--phi", repr(tiny), "--out", str(tmp_path / "o")]) == 0
    src = (tmp_path / "o" / "exo_controller.c").read_text()
    assert not re.search(r"\b(inf|INFINITY|nan)\b", src)
    lits = {float(v) for v in re.findall(r"c->gains\.(?:K|phi)\[\d\] = ([^f;]+)f;", src)}
    assert {np.float32(v).item() for v in lits} == {np.float32(big).item(), np.float32(tiny).item()}
    if find_compiler() is not None:           # and gcc takes them (-Werror)
        build_library(tmp_path / "o")


def test_float64_export_keeps_extreme_gains(tmp_path, capsys):
    """Double precision holds them: not refused."""
    assert main(["export", "--target", "c", "--controller", "smc", "--K", "1e300", "--phi", "1e-50",
                 "--out", str(tmp_path / "o")]) == 0
    assert "1e+300" in (tmp_path / "o" / "exo_controller.c").read_text()


# --- model zips whose policy.pth is not what it claims ---------------------------------------------

@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One tiny episodic run of ``exo-gym train`` (the run of tests/export/test_onnx.py)."""
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("onnx")
    from agents.train import train
    from tests.export.test_onnx import RUNS

    root = tmp_path_factory.mktemp("trained")
    return train(timesteps=256, n_envs=2, seed=0, out=root / "episodic", progress=False,
                 **RUNS["episodic"]).run_dir


def _with_state(run: Path, tmp: Path, change) -> Path:
    """A copy of ``run`` whose model.zip holds ``change(state dict)`` as its policy.pth."""
    import io
    import shutil
    import zipfile

    import torch

    dst = tmp / "run"
    shutil.copytree(run, dst, ignore=shutil.ignore_patterns("tb", "best", "checkpoint", "figures"))
    with zipfile.ZipFile(run / "model.zip") as z:
        members = {n: z.read(n) for n in z.namelist()}
    state = torch.load(io.BytesIO(members["policy.pth"]), weights_only=True)
    state = change(state) or state
    buf = io.BytesIO()
    torch.save(state, buf)
    members["policy.pth"] = buf.getvalue()
    (dst / "model.zip").unlink()
    with zipfile.ZipFile(dst / "model.zip", "w") as z:
        for n, data in members.items():
            z.writestr(n, data)
    return dst


def _drop(*keys):
    return lambda s: {k: v for k, v in s.items() if k not in keys}


def _set(key, value):
    def change(s):
        s[key] = value(s[key]) if callable(value) else value
    return change


def _nan(s):
    s["mlp_extractor.policy_net.2.weight"][3, 5] = float("nan")


def _inf(s):
    s["action_net.bias"][0] = float("inf")


def _no_layers(s):
    return {k: v for k, v in s.items() if not k.startswith("mlp_extractor.policy_net.")}


def _all_wider(s):
    """Consistent among themselves, but taking one more observation than the env gives."""
    import torch

    w = s["mlp_extractor.policy_net.0.weight"]
    s["mlp_extractor.policy_net.0.weight"] = torch.cat([w, w[:, :1]], dim=1)


STATE_CASES = [
    ("missing-bias", _drop("mlp_extractor.policy_net.0.bias"),
     ["mlp_extractor.policy_net.0.bias", "missing"]),
    ("missing-action-bias", _drop("action_net.bias"), ["action_net.bias", "missing"]),
    ("missing-action", _drop("action_net.weight", "action_net.bias"), ["action_net"]),
    ("no-layers", _no_layers, ["mlp_extractor.policy_net.0.weight", "missing"]),
    ("non-tensor", _set("action_net.weight", 1.5), ["action_net.weight", "tensor"]),
    ("int-tensor", _set("mlp_extractor.policy_net.2.bias", lambda t: t.long()),
     ["mlp_extractor.policy_net.2.bias", "floating"]),
    ("nan", _nan, ["mlp_extractor.policy_net.2.weight", "finite"]),
    ("inf", _inf, ["action_net.bias", "finite"]),
    ("1-D-weight", _set("action_net.weight", lambda t: t[0]), ["action_net.weight", "2-D"]),
    ("chain", _set("mlp_extractor.policy_net.2.weight", lambda t: t[:, :32]),
     ["mlp_extractor.policy_net.2.weight", "64"]),
    ("bias-length", _set("mlp_extractor.policy_net.0.bias", lambda t: t[:10]),
     ["mlp_extractor.policy_net.0.bias", "10"]),
    ("obs-size", _all_wider, ["mlp_extractor.policy_net.0.weight", "15", "14 observations"]),
    ("action-size", lambda s: {**s, "action_net.weight": s["action_net.weight"][:4],
                               "action_net.bias": s["action_net.bias"][:4]},
     ["action_net.weight", "9 actions"]),
    ("int-key", lambda s: {**_drop("action_net.bias")(s), 7: s["action_net.bias"]},
     ["action_net.bias", "missing"]),
    ("float64-overflow", _set("action_net.weight", lambda t: t.double() * 1e300),
     ["action_net.weight", "finite"]),
    ("extra-layer", lambda s: {
        **s, "mlp_extractor.policy_net.4.weight": s["mlp_extractor.policy_net.2.weight"],
        "mlp_extractor.policy_net.4.bias": s["mlp_extractor.policy_net.2.bias"]},
     ["mlp_extractor.policy_net.4.weight", "net_arch"]),
]


@pytest.mark.parametrize("change,words", [c[1:] for c in STATE_CASES], ids=[c[0] for c in STATE_CASES])
def test_onnx_export_validates_the_state_dict(change, words, trained, tmp_path, capsys):
    run = _with_state(trained, tmp_path, change)
    line = _refused(["export", "--target", "onnx", "--model", str(run), "--out", str(tmp_path / "o")],
                    ["model.zip", *words], tmp_path, capsys)
    assert "internal error" not in line


def test_onnx_export_of_the_unchanged_copy_still_works(trained, tmp_path):
    """The copy the cases start from exports (the refusals above are the changes')."""
    run = _with_state(trained, tmp_path, lambda s: None)
    assert main(["export", "--target", "onnx", "--model", str(run), "--out", str(tmp_path / "o")]) == 0
    assert (tmp_path / "o" / "policy.onnx").is_file()


# --- the nominal model file: a boolean or a string is not a number ---------------------------------

@pytest.mark.parametrize("field,value", [("m1", True), ("m1", "2.8"), ("fv", [0.1, False, 0.1])],
                         ids=["bool", "string", "per-joint-bool"])
def test_nominal_non_number_is_refused(field, value, tmp_path, capsys):
    nom = tmp_path / "nominal.json"
    nom.write_text(json.dumps({field: value}))
    _refused(["export", "--target", "c", "--nominal", str(nom), "--out", str(tmp_path / "o")],
             [f"LegParams.{field}", "must be a number"], tmp_path, capsys)


# --- --check with gains the simulator itself cannot run --------------------------------------------

def test_check_with_gains_that_blow_up_at_once_says_so(tmp_path, capsys):
    """The export is valid C (written), but there is no episode to compare it with: one line
    saying so, not a numpy message about a zero-size array."""
    from exo_gym.export.c import find_compiler

    if find_compiler() is None:
        pytest.skip("no C compiler")
    rc = main(["export", "--target", "c", "--controller", "smc", "--K", "1e30", "--check",
               "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and "internal error" not in err
    lines = [ln for ln in err.splitlines() if ln.startswith("exo-gym export: error: ")]
    assert len(lines) == 1 and "--check" in lines[0] and "blow-up" in lines[0], err
    assert not (tmp_path / "o" / "check.json").exists()
