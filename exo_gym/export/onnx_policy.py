"""Export a trained gain policy (``exo-gym train``) as one ONNX graph: raw observation -> gains.

The graph is what happens between the env's observation and the gains the env
applies, with nothing left to Python:

1. VecNormalize's observation normalisation, ``clip((obs - mean) / sqrt(var + eps), -c, c)``,
   in float64 as numpy computes it (stable-baselines3 ``VecNormalize.normalize_obs``);
2. the policy's deterministic action: the mean of its Gaussian (the actor MLP and
   ``action_net``, in float32 as torch runs it), clipped to ``[-1, 1]`` as SB3's
   ``predict`` clips actions to the Box;
3. the env's action-to-gain map (:func:`exo_gym.control.gainspace.map_row`, with the
   coefficients of the run's :class:`~exo_gym.control.gainspace.GainSpace`), in float64.

Inputs and outputs: ``observation`` float32 (batch, n_obs) in; ``action`` float32
(batch, dim) and ``gains`` float64 (batch, NGAIN, 3) out: the full gain array, rows in
the controller's gain order (``exo_ctrl_set_gains`` of the C export takes its first rows).

Nothing pickled is executed: the SB3 zip's ``data`` is read as JSON (readable fields
only), ``policy.pth`` with ``torch.load(weights_only=True)``, and the statistics from
``vecnormalize.json`` (:mod:`exo_gym.runfiles`); a legacy ``vecnormalize.pkl`` only with
``trust_pickle``, and then with an unpickler that builds numpy arrays and nothing else.
"""

from __future__ import annotations

import io
import json
import pickle
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from exo_gym.fields import NGAIN
from exo_gym.io import atomic_write_bytes, atomic_write_json, first_line
from exo_gym.runfiles import read_run_config, read_stats, stats_path
from exo_gym.sim import limits

__all__ = ["PolicyExport", "find_run", "read_policy", "read_obs_norm", "export_onnx", "OPSET"]

OPSET = 17
#: torch activation class name -> (ONNX op, attributes)
_ACTIVATIONS = {"Tanh": ("Tanh", {}), "ReLU": ("Relu", {}), "ELU": ("Elu", {"alpha": 1.0}),
                "Sigmoid": ("Sigmoid", {}), "LeakyReLU": ("LeakyRelu", {"alpha": 0.01})}


# --- reading a run without executing pickled code ------------------------------------

def find_run(path, trust_pickle: bool = False) -> tuple[Path, Path | None, Path]:
    """(model.zip, its statistics file or None, the run folder holding config.json).

    A run folder gives the model ``exo-gym evaluate --model RUN`` evaluates: ``best/``,
    else the final ``model.zip``, else ``checkpoint/``.  The statistics are ``vecnormalize.json``
    beside the model; a legacy ``vecnormalize.pkl`` only with ``trust_pickle``
    (:func:`exo_gym.runfiles.stats_path`).
    """
    path = Path(path)
    if path.is_dir():
        model = next((c for c in (path / "best" / "model.zip", path / "model.zip",
                                  path / "checkpoint" / "model.zip") if c.is_file()), path / "model.zip")
    else:
        model = path
    if not model.is_file():
        raise ValueError(f"{path}: no model.zip (give a run folder of exo-gym train or a model.zip)")
    run = next((d for d in (model.parent, model.parent.parent) if (d / "config.json").is_file()), None)
    if run is None:
        raise ValueError(f"{model}: no config.json beside it or one folder up (not an exo-gym train run)")
    return model, stats_path(model.parent, trust_pickle), run


@dataclass
class _Policy:
    layers: list            # [(W (out, in), b (out,)), ...] of the actor MLP, float32
    action: tuple           # (W, b) of action_net
    activation: str         # torch class name


def _activation(policy_kwargs) -> str:
    if not isinstance(policy_kwargs, dict):
        return "Tanh"
    act = policy_kwargs.get("activation_fn")
    if act is None:
        return "Tanh"              # SB3's default for ActorCriticPolicy
    m = re.search(r"\.(\w+)'>$", str(act))
    name = m.group(1) if m else str(act)
    if name not in _ACTIVATIONS:
        raise ValueError(f"policy activation {name} has no ONNX export here "
                         f"(known: {', '.join(_ACTIVATIONS)})")
    return name


def read_policy(model_zip) -> _Policy:
    """The deterministic actor of an SB3 PPO ``MlpPolicy`` zip (weights only)."""
    import torch

    try:
        with zipfile.ZipFile(model_zip) as z:
            limits.check_zip_members(z, model_zip)
            data = json.loads(z.read("data"))
            state = torch.load(io.BytesIO(z.read("policy.pth")), map_location="cpu", weights_only=True)
    except limits.LimitError:
        raise
    except (zipfile.BadZipFile, KeyError, OSError, ValueError, RuntimeError, EOFError,
            pickle.UnpicklingError) as exc:
        # weights_only=True refuses anything but tensors (UnpicklingError); an empty, truncated
        # or foreign zip is one line naming the file
        msg = first_line(exc)
        raise ValueError(f"{model_zip}: not a readable SB3 model.zip ({msg})") from None
    if not isinstance(data, dict) or not isinstance(state, dict):
        raise ValueError(f"{model_zip}: not an SB3 model.zip (no data object or state dict)")
    if data.get("use_sde"):
        raise ValueError(f"{model_zip}: a gSDE policy (use_sde) is not supported")
    pk = data.get("policy_kwargs") or {}
    for key in ("features_extractor_class", "squash_output"):
        if isinstance(pk, dict) and pk.get(key) not in (None, False, "False"):
            raise ValueError(f"{model_zip}: policy_kwargs.{key} is not supported by the ONNX export")
    layers, action = _actor_arrays(model_zip, state, _n_hidden(pk))
    return _Policy(layers, action, _activation(pk))


def _n_hidden(policy_kwargs) -> int:
    """How many hidden layers the actor has by ``policy_kwargs.net_arch`` (SB3's default: 2)."""
    arch = policy_kwargs.get("net_arch") if isinstance(policy_kwargs, dict) else None
    if isinstance(arch, list) and len(arch) == 1 and isinstance(arch[0], dict):
        arch = arch[0]                             # SB3 < 1.8: [dict(pi=..., vf=...)]
    if isinstance(arch, dict):
        arch = arch.get("pi", [])
    if isinstance(arch, list) and all(isinstance(n, int) and not isinstance(n, bool) for n in arch):
        return len(arch)
    return 2


def _actor_arrays(model_zip, state: dict, n_hidden: int) -> tuple[list, tuple]:
    """The actor's (W, b) pairs and action_net's, checked before a graph is built: every key
    present, a floating-point tensor of finite values, W 2-D and b its rows, each layer taking
    the previous one's outputs.  One line naming the file and the key otherwise."""
    import torch

    if "action_net.weight" not in state:
        raise ValueError(f"{model_zip}: not an SB3 ActorCriticPolicy (no action_net)")
    layer_key = re.compile(r"mlp_extractor\.policy_net\.(\d+)\.weight")
    found = sorted({int(m.group(1)) for k in state if isinstance(k, str) and (m := layer_key.fullmatch(k))})
    prefixes = [f"mlp_extractor.policy_net.{2 * i}" for i in range(n_hidden)] + ["action_net"]
    extra = [i for i in found if i % 2 or i // 2 >= n_hidden]
    if extra:
        raise ValueError(f"{model_zip}: policy.pth has mlp_extractor.policy_net.{extra[0]}.weight, "
                         f"beyond the {n_hidden} hidden layers of its net_arch")
    pairs, width = [], None
    for pre in prefixes:
        pair = []
        for part, ndim in (("weight", 2), ("bias", 1)):
            key = f"{pre}.{part}"
            t = state.get(key)
            where = f"{model_zip}: policy.pth key {key}"
            if t is None:
                raise ValueError(f"{where} is missing (an actor of {n_hidden} hidden layers needs it)")
            if not isinstance(t, torch.Tensor) or not t.dtype.is_floating_point:
                raise ValueError(f"{where} must be a floating-point tensor, got {type(t).__name__}"
                                 + (f" of {t.dtype}" if isinstance(t, torch.Tensor) else ""))
            a = t.detach().cpu().numpy().astype(np.float32)
            if a.ndim != ndim or a.size == 0:
                raise ValueError(f"{where} must be a non-empty {ndim}-D tensor, got shape {tuple(a.shape)}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{where} holds non-finite values (NaN or inf; allowed: finite float32)")
            pair.append(a)
        w, b = pair
        if width is not None and w.shape[1] != width:
            raise ValueError(f"{model_zip}: policy.pth key {pre}.weight takes {w.shape[1]} inputs, "
                             f"the layer before gives {width}")
        if b.shape[0] != w.shape[0]:
            raise ValueError(f"{model_zip}: policy.pth key {pre}.bias has {b.shape[0]} entries, "
                             f"{pre}.weight has {w.shape[0]} rows")
        pairs.append((w, b))
        width = w.shape[0]
    return pairs[:-1], pairs[-1]


def read_obs_norm(path, trust_pickle: bool = False) -> tuple[np.ndarray, np.ndarray, float] | None:
    """(mean, sqrt(var + epsilon), clip_obs) of saved VecNormalize statistics
    (:func:`exo_gym.runfiles.read_stats`), or None if they do not normalise observations."""
    s = read_stats(path, trust_pickle)
    if not s["norm_obs"]:
        return None
    rms = s["obs_rms"]
    return np.asarray(rms["mean"], np.float64), np.sqrt(rms["var"] + s["epsilon"]), s["clip_obs"]


def _open_env(run: Path):
    import gymnasium as gym

    conf = read_run_config(run / "config.json")
    kw = dict(conf["env_kwargs"])
    if isinstance(kw.get("gains"), str) and (run / "base_gains.json").is_file():
        kw["gains"] = str(run / "base_gains.json")   # the run's own copy of its base gains
    return gym.make("exo_gym:ExoLeg-v0", disable_env_checker=True, **kw), conf


# --- the graph ---------------------------------------------------------------------------

def _gain_map_nodes(h, table: np.ndarray, base: np.ndarray, nodes: list, inits: list) -> None:
    """ONNX nodes of :func:`~exo_gym.control.gainspace.map_row` from "u64" (batch, dim) to "gains"."""
    def const(name, value, dtype=np.float64):
        inits.append(_tensor(name, value, dtype))

    c, lo, hi, log, rows, joints = table
    const("gm_c", c)
    const("gm_lo_ratio", lo / c)
    const("gm_hi_ratio", hi / c)
    const("gm_lo_span", c - lo)
    const("gm_hi_span", hi - c)
    const("gm_log", log > 0.0, bool)
    const("gm_zero", 0.0)
    # every gain-array entry is set by at most one coordinate (per joint: v; shared: base * v)
    idx = np.zeros(NGAIN * 3, np.int64)
    mult = np.ones(NGAIN * 3)
    covered = np.zeros(NGAIN * 3, bool)
    for k in range(c.size):
        r, jt = int(rows[k]), int(joints[k])
        for j in ([jt] if jt >= 0 else [0, 1, 2]):
            idx[3 * r + j], covered[3 * r + j] = k, True
            mult[3 * r + j] = 1.0 if jt >= 0 else base[r, j]
    const("gm_idx", idx, np.int64)
    const("gm_mult", mult)
    const("gm_covered", covered, bool)
    const("gm_base", base.ravel())
    const("gm_shape", [-1, NGAIN, 3], np.int64)
    n = h.make_node
    nodes += [
        n("Neg", ["u64"], ["gm_negu"]),
        # log scale: c (lo/c)^(-u) for u < 0, c (hi/c)^u for u > 0
        n("Pow", ["gm_lo_ratio", "gm_negu"], ["gm_p_lo"]), n("Mul", ["gm_c", "gm_p_lo"], ["gm_log_neg"]),
        n("Pow", ["gm_hi_ratio", "u64"], ["gm_p_hi"]), n("Mul", ["gm_c", "gm_p_hi"], ["gm_log_pos"]),
        # linear: c + (c - lo) u for u < 0, c + (hi - c) u for u > 0
        n("Mul", ["gm_lo_span", "u64"], ["gm_l_lo"]), n("Add", ["gm_c", "gm_l_lo"], ["gm_lin_neg"]),
        n("Mul", ["gm_hi_span", "u64"], ["gm_l_hi"]), n("Add", ["gm_c", "gm_l_hi"], ["gm_lin_pos"]),
        n("Where", ["gm_log", "gm_log_neg", "gm_lin_neg"], ["gm_neg"]),
        n("Where", ["gm_log", "gm_log_pos", "gm_lin_pos"], ["gm_pos"]),
        n("Less", ["u64", "gm_zero"], ["gm_is_neg"]),
        n("Where", ["gm_is_neg", "gm_neg", "gm_pos"], ["gm_v1"]),
        n("Equal", ["u64", "gm_zero"], ["gm_is_zero"]),
        n("Where", ["gm_is_zero", "gm_c", "gm_v1"], ["gm_v"]),
        # scatter into the (NGAIN, 3) array over the fixed base gains
        n("Gather", ["gm_v", "gm_idx"], ["gm_g"], axis=1), n("Mul", ["gm_g", "gm_mult"], ["gm_gm"]),
        n("Where", ["gm_covered", "gm_gm", "gm_base"], ["gm_flat"]),
        n("Reshape", ["gm_flat", "gm_shape"], ["gains"]),
    ]


def _tensor(name: str, value, dtype):
    from onnx import numpy_helper

    return numpy_helper.from_array(np.asarray(value, dtype=dtype), name)


def build_graph(policy: _Policy, norm, table: np.ndarray, base: np.ndarray, n_obs: int, metadata: dict):
    """The ONNX model (see the module docstring)."""
    import onnx
    from onnx import TensorProto
    from onnx import helper as h

    nodes, inits = [], []

    def const(name, value, dtype):
        inits.append(_tensor(name, value, dtype))

    x = "observation"
    if norm is not None:
        mean, std, clip = norm
        const("obs_mean", mean, np.float64)
        const("obs_std", std, np.float64)
        const("obs_lo", -clip, np.float64)
        const("obs_hi", clip, np.float64)
        nodes += [h.make_node("Cast", [x], ["obs64"], to=TensorProto.DOUBLE),
                  h.make_node("Sub", ["obs64", "obs_mean"], ["obs_c"]),
                  h.make_node("Div", ["obs_c", "obs_std"], ["obs_s"]),
                  h.make_node("Clip", ["obs_s", "obs_lo", "obs_hi"], ["obs_n64"]),
                  h.make_node("Cast", ["obs_n64"], ["obs_n"], to=TensorProto.FLOAT)]
        x = "obs_n"
    op, attrs = _ACTIVATIONS[policy.activation]
    for i, (w, b) in enumerate(policy.layers):
        const(f"pi_w{i}", w, np.float32)
        const(f"pi_b{i}", b, np.float32)
        nodes += [h.make_node("Gemm", [x, f"pi_w{i}", f"pi_b{i}"], [f"pi_z{i}"], transB=1),
                  h.make_node(op, [f"pi_z{i}"], [f"pi_a{i}"], **attrs)]
        x = f"pi_a{i}"
    const("act_w", policy.action[0], np.float32)
    const("act_b", policy.action[1], np.float32)
    const("act_lo", -1.0, np.float32)
    const("act_hi", 1.0, np.float32)
    nodes += [h.make_node("Gemm", [x, "act_w", "act_b"], ["act_mean"], transB=1),
              h.make_node("Clip", ["act_mean", "act_lo", "act_hi"], ["action"]),
              h.make_node("Cast", ["action"], ["u64"], to=TensorProto.DOUBLE)]
    _gain_map_nodes(h, table, base, nodes, inits)
    dim = policy.action[0].shape[0]
    graph = h.make_graph(
        nodes, "exo_gym_policy",
        [h.make_tensor_value_info("observation", TensorProto.FLOAT, ["batch", n_obs])],
        [h.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", dim]),
         h.make_tensor_value_info("gains", TensorProto.DOUBLE, ["batch", NGAIN, 3])], inits)
    model = h.make_model(graph, opset_imports=[h.make_opsetid("", OPSET)], producer_name="exo-gym")
    model.ir_version = 8
    for k, v in metadata.items():
        model.metadata_props.add(key=str(k), value=v if isinstance(v, str) else json.dumps(v))
    onnx.checker.check_model(model)
    return model


@dataclass(frozen=True)
class PolicyExport:
    """The written ``policy.onnx`` and ``policy.json`` and what they map."""

    onnx_path: Path
    json_path: Path
    metadata: dict


def export_onnx(run, out, trust_pickle: bool = False) -> PolicyExport:
    """Write ``out/policy.onnx`` (and ``out/policy.json``, its metadata) for a trained run.

    ``run`` is a run folder of ``exo-gym train`` (see :func:`find_run` for which model),
    or a ``model.zip`` in one or in its ``best/`` or ``checkpoint/``.
    """
    model_zip, vn_path, run_dir = find_run(run, trust_pickle)
    policy = read_policy(model_zip)
    norm = read_obs_norm(vn_path, trust_pickle) if vn_path is not None else None
    env, conf = _open_env(run_dir)
    try:
        space = env.unwrapped.space
        n_obs = int(env.observation_space.shape[0])
        dim = int(env.action_space.shape[0])
        sim = env.unwrapped.sim
        metadata = {"controller": space.controller, "mode": conf.get("mode"),
                    "gain_rows": list(space.spec.gain_names), "action_labels": list(space.labels),
                    "n_obs": n_obs, "dim": dim, "dt": sim.dt,
                    "decision_steps": getattr(env.unwrapped, "decision_steps", None),
                    "gain_space": space.describe(), "source": str(model_zip),
                    "obs_normalisation": norm is not None, "activation": policy.activation,
                    "hidden": [int(w.shape[0]) for w, _ in policy.layers]}
        first = (policy.layers[0] if policy.layers else policy.action)[0]
        if first.shape[1] != n_obs or policy.action[0].shape[0] != dim:
            key = "mlp_extractor.policy_net.0.weight" if policy.layers else "action_net.weight"
            raise ValueError(f"{model_zip}: the policy's shapes do not match the run's env: "
                             f"{key} takes {first.shape[1]} inputs (allowed: {n_obs} observations), "
                             f"action_net.weight gives {policy.action[0].shape[0]} (allowed: {dim} actions)")
        if norm is not None and (norm[0].shape != (n_obs,) or norm[1].shape != (n_obs,)):
            raise ValueError(f"{vn_path}: observation statistics of shape {norm[0].shape}, "
                             f"the run's env has {n_obs} observations")
        table, base = space.table.copy(), space.base_array.copy()
    finally:
        env.close()
    model = build_graph(policy, norm, table, base, n_obs, metadata)
    out = Path(out)
    onnx_path = atomic_write_bytes(out / "policy.onnx", model.SerializeToString())
    json_path = atomic_write_json(out / "policy.json", {
        **metadata, "inputs": {"observation": ["batch", n_obs, "float32"]},
        "outputs": {"action": ["batch", dim, "float32"], "gains": ["batch", NGAIN, 3, "float64"]}})
    return PolicyExport(onnx_path, json_path, metadata)
