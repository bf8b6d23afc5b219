"""Opening a run folder runs no code from it, and writes nowhere but the folder the command line names.

Crafted payloads: a ``vecnormalize.pkl`` whose unpickling would create a marker file, a
cloudpickled "callable" in a model zip's ``data`` entry, a ``config.json`` whose ``run_dir``
points elsewhere; and broken files (empty or truncated zip, ``[]`` config, corrupt statistics),
each one line naming the file.
"""

from __future__ import annotations

import base64
import json
import pickle
import shutil
import zipfile

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.episodes import make_predict  # noqa: E402
from agents.files import (  # noqa: E402
    STATS_FILE,
    read_stats,
    restore_vecnormalize,
    vecnormalize_state,
)
from agents.trained_policy import load_policy  # noqa: E402
from exo_gym.cli import main  # noqa: E402

from .conftest import Payload, payload_bytes  # noqa: E402


def _copy(run, tmp_path, name="run"):
    dst = tmp_path / name
    shutil.copytree(run, dst, ignore=shutil.ignore_patterns("tb", "figures", "evaluate-*"))
    return dst


def _one_line_error(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def _rewrite_zip(path, **entries) -> None:
    with zipfile.ZipFile(path) as z:
        members = {n: z.read(n) for n in z.namelist()}
    data = json.loads(members["data"])
    data.update(entries)
    members["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(path, "w") as z:
        for n, b in members.items():
            z.writestr(n, b)


def _evil(marker, **readable) -> dict:
    """An SB3 ``data`` entry as SB3 writes a cloudpickled object, holding the payload."""
    return {":type:": "<class 'function'>", ":serialized:": base64.b64encode(payload_bytes(marker)).decode(),
            **readable}


# --- VecNormalize statistics -------------------------------------------------------------

def test_statistics_are_plain_json_and_round_trip(norm_run):
    from agents.train import make_venv

    p = norm_run / "best" / STATS_FILE
    raw = json.loads(p.read_text())
    assert raw["norm_obs"] is True and len(raw["obs_rms"]["mean"]) == len(raw["obs_rms"]["var"]) > 0
    conf = json.loads((norm_run / "config.json").read_text())
    venv = make_venv(conf["env_kwargs"], 1, 0, "dummy")
    vn = restore_vecnormalize(venv, read_stats(p), p)
    state = vecnormalize_state(vn)
    venv.close()
    assert {k: v for k, v in state.items() if k != "training"} == {k: v for k, v in raw.items()
                                                                    if k != "training"}


def test_malicious_pickle_in_a_run_runs_no_code(norm_run, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run = _copy(norm_run, tmp_path)
    marker = tmp_path / "pwned"
    for folder in (run / "best", run / "checkpoint"):
        (folder / STATS_FILE).unlink()
        evil = pickle.dumps({"obs_rms": Payload(marker), "norm_obs": True})
        (folder / "vecnormalize.pkl").write_bytes(evil)
    err = _one_line_error(capsys, ["evaluate", "--model", str(run), "--episodes", "1", "--no-figures"])
    assert "--trust-pickle" in err and "vecnormalize.pkl" in err
    err = _one_line_error(capsys, ["evaluate", "--model", str(run), "--episodes", "1", "--no-figures",
                                   "--trust-pickle"])
    assert "does not hold VecNormalize" in err
    # train --resume used VecNormalize.load (pickle.load): the marker would appear here
    err = _one_line_error(capsys, ["train", "--resume", str(run), "--quiet"])
    assert "--trust-pickle" in err
    err = _one_line_error(capsys, ["train", "--resume", str(run), "--quiet", "--trust-pickle"])
    assert "does not hold VecNormalize" in err
    assert not marker.exists()
    assert not list(run.glob("evaluate-*"))


def test_legacy_pickled_statistics_read_with_trust_pickle(norm_run, tmp_path, capsys):
    """An older run's real ``VecNormalize`` pickle: evaluate and resume read it (arrays only)
    with ``--trust-pickle``, with the same normalisation as the JSON file; resume then writes JSON."""
    from agents.train import make_venv

    run = _copy(norm_run, tmp_path)
    conf = json.loads((run / "config.json").read_text())
    venv = make_venv(conf["env_kwargs"], 1, 0, "dummy")
    for folder in (run / "best", run / "checkpoint"):
        p = folder / STATS_FILE
        vn = restore_vecnormalize(venv, read_stats(p), p)
        (folder / "vecnormalize.pkl").write_bytes(pickle.dumps(vn))    # what earlier versions wrote
        p.unlink()
    venv.close()
    model, vn_json, _, _ = load_policy(norm_run)
    model2, vn_pkl, _, _ = load_policy(run, trust_pickle=True)
    assert "warning: read pickled VecNormalize statistics" in capsys.readouterr().err
    obs = np.random.default_rng(0).uniform(0, 1, (20, vn_json.mean.size)).astype(np.float32)
    np.testing.assert_array_equal(make_predict(model, vn_json)(obs), make_predict(model2, vn_pkl)(obs))
    assert main(["train", "--resume", str(run), "--timesteps", "192", "--quiet", "--trust-pickle"]) == 0
    assert (run / "checkpoint" / STATS_FILE).is_file()
    assert not (run / "checkpoint" / "vecnormalize.pkl").exists()
    assert json.loads((run / "checkpoint" / "state.json").read_text())["num_timesteps"] == 192


# --- model zips -----------------------------------------------------------------------------

def test_cloudpickled_entries_of_a_model_zip_are_never_deserialised(norm_run, tmp_path):
    run = _copy(norm_run, tmp_path)
    marker = tmp_path / "pwned"
    zp = run / "best" / "model.zip"
    with zipfile.ZipFile(zp) as z:
        data = json.loads(z.read("data"))
    _rewrite_zip(zp, learning_rate=_evil(marker), lr_schedule=_evil(marker), clip_range=_evil(marker),
                 policy_class=_evil(marker, __module__="stable_baselines3.common.policies"),
                 observation_space=_evil(marker, _shape=data["observation_space"]["_shape"]),
                 action_space=_evil(marker, _shape=data["action_space"]["_shape"]),
                 rollout_buffer_class=_evil(marker))
    model, vn, _, _ = load_policy(run)        # old code: PPO.load -> cloudpickle.loads -> marker
    assert not marker.exists()
    ref, vn_ref, _, _ = load_policy(norm_run)
    obs = np.random.default_rng(1).uniform(0, 1, (5, vn.mean.size)).astype(np.float32)
    np.testing.assert_array_equal(make_predict(model, vn)(obs), make_predict(ref, vn_ref)(obs))
    # an entry nothing can stand in for is refused, by name
    _rewrite_zip(zp, mystery=_evil(marker))
    with pytest.raises(ValueError, match=r"model\.zip: data entry 'mystery' is a pickled Python object"):
        load_policy(run)
    # a pickled policy_kwargs whose readable fields name something else than a torch activation
    _rewrite_zip(zp, mystery=None, policy_kwargs=_evil(marker, activation_fn="<class 'os.system'>"))
    with pytest.raises(ValueError, match="activation_fn"):
        load_policy(run)
    assert not marker.exists()


@pytest.mark.parametrize("damage, needle", [
    ("empty", "is not a readable zip"),
    # (torch's .pth members are zips themselves: half an SB3 zip may show one of them)
    ("truncated", ("is not a readable zip", "is not a stable-baselines3 model")),
    ("no_data", "is not a stable-baselines3 model"),
    ("bad_weights", "policy.pth is not a tensors-only file"),
])
def test_broken_model_zip_is_one_line_naming_the_file(norm_run, tmp_path, capsys, damage, needle):
    run = _copy(norm_run, tmp_path)
    zp = run / "best" / "model.zip"
    blob = zp.read_bytes()
    if damage == "empty":
        zp.write_bytes(b"")
    elif damage == "truncated":
        zp.write_bytes(blob[: len(blob) // 2])
    else:
        with zipfile.ZipFile(zp) as z:
            members = {n: z.read(n) for n in z.namelist()}
        if damage == "no_data":
            del members["data"]
        else:
            members["policy.pth"] = payload_bytes(tmp_path / "pwned")   # a plain pickle, not tensors
        with zipfile.ZipFile(zp, "w") as z:
            for n, b in members.items():
                z.writestr(n, b)
    err = _one_line_error(capsys, ["evaluate", "--model", str(run), "--episodes", "1", "--no-figures"])
    assert any(n in err for n in ((needle,) if isinstance(needle, str) else needle)), err
    assert str(zp) in err, err
    assert not (tmp_path / "pwned").exists()


@pytest.mark.parametrize("which, content, needle", [
    ("config.json", "[]", "must hold a JSON object"),
    ("config.json", "{not json", "is not valid JSON"),
    ("config.json", '{"env_kwargs": 3}', "env_kwargs must be a non-empty JSON object"),
    ("best/vecnormalize.json", "", "is not valid JSON"),
    ("best/vecnormalize.json", "[]", "not an 'exo-gym VecNormalize statistics' file"),
    ("best/vecnormalize.json", "CORRUPT_VAR", "var must be finite"),
    ("best/model.json", "[1, 2]", None),            # metadata only: ignored, the zip's step is used
])
def test_broken_run_files_are_one_line_naming_the_file(norm_run, tmp_path, capsys, which, content, needle):
    run = _copy(norm_run, tmp_path)
    if content == "CORRUPT_VAR":
        d = json.loads((run / which).read_text())
        d["obs_rms"]["var"][0] = -1.0
        content = json.dumps(d)
    (run / which).write_text(content)
    argv = ["evaluate", "--model", str(run), "--episodes", "1", "--no-figures", "--baseline", ""]
    if needle is None:
        assert main(argv) == 0
        return
    err = _one_line_error(capsys, argv)
    assert needle in err and str(run / which) in err, err


# --- output paths ------------------------------------------------------------------------------

def test_config_run_dir_does_not_decide_where_evaluate_writes(norm_run, tmp_path, capsys, monkeypatch):
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    run = _copy(norm_run, tmp_path)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    conf = json.loads((run / "config.json").read_text())
    conf["run_dir"] = str(elsewhere)
    (run / "config.json").write_text(json.dumps(conf))
    assert main(["evaluate", "--model", str(run), "--episodes", "1", "--no-figures", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert not any(elsewhere.iterdir()) and not any(cwd.iterdir())
    out = next(run.glob("evaluate-*"))
    assert res["out"] == str(out) and (out / "evaluation.json").is_file() and res["run"] == str(run)
    # a model.zip on the command line: its own folder
    assert main(["evaluate", "--model", str(run / "model.zip"), "--episodes", "1", "--no-figures"]) == 0
    assert len(list(run.glob("evaluate-*"))) == 2 and not any(elsewhere.iterdir())
    # --out: the results go there and nowhere else
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    out2 = tmp_path / "out2"
    assert main(["evaluate", "--model", str(run), "--episodes", "1", "--no-figures", "--out", str(out2)]) == 0
    after = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    assert [p for p in after if p not in before and not str(p).startswith("out2")] == []


def test_evaluate_out_follows_the_shared_output_policy(norm_run, tmp_path, capsys):
    out = tmp_path / "ev"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    argv = ["evaluate", "--model", str(norm_run), "--episodes", "1", "--no-figures", "--out", str(out)]
    err = _one_line_error(capsys, argv)
    assert "already holds results" in err and "--overwrite" in err
    assert main(argv + ["--overwrite"]) == 0
    assert (out / "evaluation.json").is_file()
    f = tmp_path / "file"
    f.write_text("x")
    assert "is a file" in _one_line_error(capsys, argv[:-1] + [str(f)])
