"""``exo-gym export``: a controller as dependency-free C, or a trained gain policy as ONNX.

* ``--target c``: ``exo_controller.h`` and ``exo_controller.c`` (:mod:`exo_gym.export.c`)
  for ``--controller`` with ``--gains`` (a tuning result or a gains file; Table 3 by
  default) and ``--nominal`` (the controller's model, a JSON of
  :class:`~exo_gym.physics.model.LegParams` fields; Table 1 by default).  Settings a
  tuning result records (controller, reference, dt, gait period, IRC discretisation,
  convention) are its defaults; options given on the command line win.
* ``--target onnx``: ``policy.onnx`` and ``policy.json`` for ``--model RUN``
  (:mod:`exo_gym.export.onnx_policy`).

``DIR/export.json`` records what was exported and how.
"""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

from exo_gym.cli.options import (
    add_gain_options,
    add_out_option,
    check_run_dir,
    gains_from_args,
    positive_float,
    run_dir,
)
from exo_gym.control.registry import CONTROLLERS
from exo_gym.io import atomic_write_json

__all__ = ["add_arguments", "run"]

_DEFAULTS = {"controller": "smc_irc", "reference": "fourier", "dt": 0.002, "gait_period": 2.0,
             "irc_method": "zoh", "convention": "paper"}


def add_arguments(name: str, p) -> None:
    p.add_argument("--target", choices=["c", "onnx"], required=True,
                   help="c: the controller as dependency-free C99; onnx: a trained gain policy")
    add_out_option(p, None)
    c = p.add_argument_group("--target c")
    c.add_argument("--controller", choices=list(CONTROLLERS), default=None,
                   help="default: the --gains file's, else smc_irc")
    c.add_argument("--nominal", default=None, metavar="FILE",
                   help="JSON of the nominal model's LegParams fields (default Table 1)")
    c.add_argument("--reference", default=None, help="fourier, sine or a CSV file (default: the "
                   "--gains file's, else fourier)")
    c.add_argument("--dt", type=positive_float, default=None, help="control period Ts (default 0.002 s)")
    c.add_argument("--gait-period", type=positive_float, default=None,
                   help="seconds per gait cycle (default: the --gains file's, else 2)")
    c.add_argument("--irc-method", choices=["zoh", "euler"], default=None,
                   help="discretisation of the IRC filter (default: the --gains file's, else zoh)")
    c.add_argument("--convention", choices=["paper", "anatomical"], default=None,
                   help="joint-angle sign convention of the model (default: the --gains file's, else paper)")
    c.add_argument("--float32", action="store_true", help="single precision (MCUs without a double FPU)")
    c.add_argument("--check", action="store_true",
                   help="compile the export here and compare it with the simulator (10 s, nominal and "
                        "realistic: replay and closed loop)")
    add_gain_options(p)
    o = p.add_argument_group("--target onnx")
    o.add_argument("--trust-pickle", action="store_true",
                   help="read a legacy vecnormalize.pkl of an older run (arrays only, no code is run)")
    o.add_argument("--model", default=None, metavar="RUN",
                   help="run folder of exo-gym train or a model.zip (required with --target onnx; "
                        "no default)")


_C_ONLY = ("controller", "nominal", "reference", "dt", "gait_period", "irc_method", "convention", "float32",
           "check", "gains")
_ONNX_ONLY = ("model", "trust_pickle")


def _check_target(args) -> None:
    """An option of the other target is refused (it would be silently ignored)."""
    from exo_gym.control.registry import all_gain_names

    if args.target == "onnx":
        given = [k for k in (*_C_ONLY, *all_gain_names()) if getattr(args, k, None) not in (None, False)]
    else:
        given = [k for k in _ONNX_ONLY if getattr(args, k, None) not in (None, False)]
    if args.target == "onnx" and args.model is not None and not args.model.strip():
        raise ValueError(f"--model must name a run folder of exo-gym train or a model.zip, "
                         f"got {args.model!r}")
    if given:
        opt = "--" + given[0].replace("_", "-")
        raise ValueError(f"{opt} belongs to --target {'c' if args.target == 'onnx' else 'onnx'}, "
                         f"not --target {args.target}")


def run(name: str, args) -> int:
    _check_target(args)
    # checked before any work, made only when there is something to write: a refused gains file
    # or model leaves no empty folder behind
    args.out_given = args.out
    args.out = str(check_run_dir(args.out, "export", args.overwrite))
    command = "exo-gym " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == ["export"] \
        else None
    if args.target == "onnx":
        return _onnx(args, command)
    return _c(args, command)


def _file_settings(path) -> dict:
    """Settings a gains file records (a tuning result's ``settings``), as SimConfig arguments."""
    if path is None:
        return {}
    from exo_gym.control.gains import read_gains_json

    s = read_gains_json(path).get("settings") or {}
    out = {k: s[k] for k in ("controller", "dt", "gait_period", "irc_method", "convention") if k in s}
    from exo_gym.physics.gait import reference_names

    ref = s.get("reference")
    kind = ref.get("kind") if isinstance(ref, dict) else ref
    name = ref.get("name") if isinstance(ref, dict) else None
    if kind in ("fourier", "sine"):
        out["reference"] = kind
    elif name in reference_names():       # a measured gait that ships with exo-gym
        out["reference"] = name
    elif kind is not None:
        out["reference_kind"] = kind      # a tabulated reference: its CSV must be given again
    return out


def _nominal(path):
    if path is None:
        return None
    from exo_gym.io import read_json
    from exo_gym.physics.model import LegParams

    p = Path(path)
    d = read_json(p, "--nominal:")
    d = d.get("nominal", d) if isinstance(d, dict) else d
    if not isinstance(d, dict):
        raise ValueError(f"--nominal: {p} must hold an object of LegParams fields")
    try:
        return LegParams(**d)
    except TypeError as exc:
        raise ValueError(f"--nominal: {exc}") from None


def _c(args, command) -> int:
    from exo_gym.export.c import export_c
    from exo_gym.sim.config import SimConfig

    fs = _file_settings(args.gains)
    given = {k: getattr(args, k) for k in _DEFAULTS if getattr(args, k) is not None}
    kw = {**_DEFAULTS, **{k: v for k, v in fs.items() if k in _DEFAULTS}, **given}
    if "reference" not in given and "reference_kind" in fs:
        raise ValueError(f"--gains {args.gains} was tuned on a {fs['reference_kind']} reference: "
                         f"give its CSV with --reference")
    cfg = SimConfig(controller=kw["controller"], reference=kw["reference"], dt=kw["dt"],
                    gait_period=kw["gait_period"], irc_method=kw["irc_method"], convention=kw["convention"],
                    nominal=_nominal(args.nominal))
    gains = gains_from_args(cfg.controller, args)
    ex = export_c(cfg, gains, float32=args.float32, command=command)
    run_dir(args.out_given, "export", args.overwrite)
    written = ex.write(args.out)
    g, _ = cfg.gains_array(gains)
    written.append(atomic_write_json(Path(args.out) / "export.json", {
        "target": "c", "controller": cfg.controller, "gains": g.to_dict(), "reference": cfg.ref.describe(),
        "dt": cfg.dt, "irc_method": cfg.irc_method, "convention": cfg.convention,
        "nominal": cfg.nominal_params.to_dict(), "precision": "float32" if args.float32 else "float64",
        "gains_file": args.gains, "command": command}))
    print(f"{cfg.controller} ({'float32' if args.float32 else 'float64'}), reference {cfg.ref.name}, "
          f"Ts {cfg.dt:g} s: wrote")
    for p in written:
        print(f"  {p}")
    if args.check:
        _print_check(cfg, gains, args)
    return 0


def _print_check(cfg, gains, args) -> None:
    from exo_gym.export.check import check_export

    try:
        res = check_export(cfg, gains, args.out, float32=args.float32)
    except RuntimeError as exc:       # no compiler, or it complained
        raise ValueError(f"--check: {str(exc).strip().splitlines()[-1]}") from None
    atomic_write_json(Path(args.out) / "check.json", res)
    print("compiled warning-free with: " + "; ".join(res["compiled"]))
    print("against the simulator, 10 s from 0.5 deg off the reference (torque: max per-joint difference / "
          "peak torque):")
    print("| scenario | replay torque | closed-loop torque | dRMSE deg (hip, knee, ankle) | CI | EN |")
    print("|---|---|---|---|---|---|")
    for sc in ("nominal", "realistic"):
        r = res[sc]
        d = ", ".join(f"{v:+.1e}" for v in r["d_rmse_deg"])
        print(f"| {sc} | {r['replay_tau_rel']:.1e} | {r['loop_tau_rel']:.1e} | {d} | {r['ci_rel']:.1e} | "
              f"{r['en_rel']:.1e} |")


def _onnx(args, command) -> int:
    from exo_gym.export.onnx_policy import export_onnx

    if args.model is None:
        raise ValueError("--target onnx needs --model RUN (a run folder of exo-gym train)")
    ex = export_onnx(args.model, args.out, trust_pickle=args.trust_pickle)
    written = [ex.onnx_path, ex.json_path,
               atomic_write_json(Path(args.out) / "export.json", {"target": "onnx", "model": args.model,
                                                                   "command": command, **ex.metadata})]
    m = ex.metadata
    print(f"{m['mode']} policy of {m['controller']}: observation ({m['n_obs']},) -> action ({m['dim']},) "
          f"-> gains of {', '.join(m['gain_rows'])}; wrote")
    for p in written:
        print(f"  {p}")
    return 0
