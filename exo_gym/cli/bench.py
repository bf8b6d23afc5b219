"""``exo-gym bench``: collects the speed harnesses of a source checkout's ``benchmarks/``.

The harnesses are not part of the installed package: :func:`find_harnesses` looks for the
``benchmarks/`` folder beside the package's own folder (a source checkout, an editable install),
then on ``sys.path``; without one the command refuses in one line (exit 2).  Sections, each a
function returning a JSON-ready dict, imported by name only when it runs (so ``exo_gym`` never
imports ``tuning``, ``agents`` or ``benchmarks``):

* ``compile`` - :func:`benchmarks.kernel_speed.bench_compile` (``compile_s`` per controller: a fresh
  process with an empty kernel folder; ``compile_shared_s``: with every cache empty),
* ``kernel``  - :func:`benchmarks.kernel_speed.bench_kernel` (per controller, batch, realistic),
* ``python``  - :func:`benchmarks.kernel_speed.bench_python` (plain-Python reference loop),
* ``simd``    - :func:`benchmarks.simd_speed.bench_simd` (the SIMD batch kernel of
  ``benchmarks/simd/`` per core against a scalar C build of the same loop, compiled by the bench,
  and against the per-episode kernel),
* ``env``     - :func:`benchmarks.env_speed.bench_env` (single and vector env),
* ``tuning``  - :func:`benchmarks.tuning_speed.bench_tuning` (one DE generation),
* ``export``  - :func:`benchmarks.export_speed.bench_export` (the C controller's step, the ONNX policy),
* ``agents``  - :func:`benchmarks.agents_speed.bench` (the SB3 vector-env adapter),
* ``ray``     - :func:`benchmarks.kernel_speed.bench_ray` (robustness-style episodes/s on
  ``--backend ray`` against ``local``: ``ray_over_local``; needs the ``cluster`` extra).

Timings are medians of repeated runs after a warm-up; targets are ratios measured
in one run, never asserted in tests.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

from exo_gym.cli.options import positive_int, print_json
from exo_gym.progress import bar, ticking

#: section -> (module, function); ``kernel`` always runs (the others use its figures).
SECTIONS = {
    "compile": ("benchmarks.kernel_speed", "bench_compile"),
    "python": ("benchmarks.kernel_speed", "bench_python"),
    "simd": ("benchmarks.simd_speed", "bench_simd"),
    "env": ("benchmarks.env_speed", "bench_env"),
    "tuning": ("benchmarks.tuning_speed", "bench_tuning"),
    "export": ("benchmarks.export_speed", "bench_export"),
    "agents": ("benchmarks.agents_speed", "bench"),
    "ray": ("benchmarks.kernel_speed", "bench_ray"),
}

#: The figures every run has (the per-controller kernel), which the sections read.
KERNEL = ("benchmarks.kernel_speed", "bench_kernel")

#: What ``exo-gym bench`` says where there are no harnesses (a pip-installed package).
MISSING = ("the speed harnesses are not installed with the package: they live in benchmarks/ of a "
           "source checkout of exo-gym (run exo-gym bench there)")

#: The source checkout's package of speed harnesses, looked up at run time (never installed).
HARNESSES = "benchmarks"
_MARKER = Path(HARNESSES) / "kernel_speed.py"


def find_harnesses() -> Path | None:
    """The folder that holds ``benchmarks/`` (so ``benchmarks`` imports from it), or None.

    First the folder above the ``exo_gym`` package in use (the root of a source checkout or of
    an editable install), so the harnesses match the package; then every ``sys.path`` entry.
    A folder counts if it has ``benchmarks/kernel_speed.py`` (another project's ``benchmarks``
    package does not)."""
    import exo_gym

    candidates = [Path(exo_gym.__file__).resolve().parent.parent]
    candidates += [Path(p or ".").resolve() for p in sys.path if isinstance(p, str)]
    for root in candidates:
        if (root / _MARKER).is_file():
            return root
    return None


def _use_harnesses() -> Path:
    """Make ``benchmarks`` importable from :func:`find_harnesses`'s folder; ``ValueError``
    (:data:`MISSING`: one line, exit 2) where there is none or another ``benchmarks`` is loaded."""
    root = find_harnesses()
    if root is None:
        raise ValueError(MISSING)
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    pkg = importlib.import_module(HARNESSES)
    where = Path(getattr(pkg, "__file__", None) or "").resolve().parent
    if where != root / "benchmarks":
        raise ValueError(f"another 'benchmarks' package ({where}) shadows exo-gym's speed harnesses "
                         f"in {root / 'benchmarks'}")
    return root


def add_arguments(name: str, p) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--repeats", type=positive_int, default=7, metavar="N",
                   help="timed repeats per figure (default: 7)")
    p.add_argument("--skip", default="", metavar="LIST",
                   help=f"comma-separated sections to skip, from {', '.join(SECTIONS)} (default: none)")
    p.add_argument("--ray-episodes", type=positive_int, default=1000, metavar="N",
                   help="realistic 10 s episodes per measurement of the ray section, run on each "
                        "backend twice (default: 1000, ~10 s each here; the issue's figure is 20000)")


def _section(name: str, res: dict, args):
    module_name, func = SECTIONS[name]
    try:
        if name == "ray":
            importlib.import_module("ray")       # the cluster extra
        fn = getattr(importlib.import_module(module_name), func)
    except ImportError as exc:
        print(f"bench: {name} section skipped ({exc})", file=sys.stderr)
        return None
    if name == "python":
        return fn(res["kernel_ms_per_episode"]["smc_irc"])
    if name == "tuning":
        return fn(quick=True)
    if name == "ray":
        return fn(episodes=args.ray_episodes)
    if name == "simd":
        return fn(repeats=args.repeats)
    return fn()


def _stage(sections, what: str, fn, *args):
    """``fn(*args)`` as the bar's section ``what``: named while it runs, counted when done."""
    sections.set_description_str(f"bench: {what}")
    with ticking(sections):         # the elapsed time moves through a section of minutes
        out = fn(*args)
    sections.update()
    return out


def run(name: str, args) -> int:
    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    unknown = skip - set(SECTIONS)
    if unknown:
        raise ValueError(f"--skip: unknown section(s) {sorted(unknown)} ({', '.join(SECTIONS)})")
    if args.repeats > 1000:     # each repeat times every figure: 1000 is already an hour
        raise ValueError(f"--repeats must be <= 1000, got {args.repeats}")
    if args.ray_episodes > 1_000_000:
        raise ValueError(f"--ray-episodes must be <= 1000000 (hours of simulation), got {args.ray_episodes}")
    _use_harnesses()
    # by name, as every section: the package never imports benchmarks/ (it runs above it)
    bench_kernel = getattr(importlib.import_module(KERNEL[0]), KERNEL[1])

    # a bar of the sections, each named as it starts (the compile section alone takes minutes
    # on a cold cache), on a terminal only
    todo = [s for s in SECTIONS if s not in skip]
    sections = bar(len(todo) + 1, "bench", unit="section", bar_format="{desc} {n}/{total} sections "
                   "[{elapsed}]")
    # compile times first, in child processes, before this one's compiles load the machine
    first = None
    if "compile" in todo:
        first = _stage(sections, "compile: one fresh process per controller (minutes on a cold cache)",
                       _section, "compile", {}, args)
    res = _stage(sections, "kernel", bench_kernel, args.repeats)
    if first is not None:
        res["compile"] = first
    for section in todo:
        if section == "compile":
            continue
        out = _stage(sections, section, _section, section, res, args)
        if out is None:
            continue
        if section == "python":
            res.update(out)
        else:
            res[section] = out
    sections.close()
    if args.json:
        print_json(res)
        return 0
    _print_text(res)
    return 0


def _print_text(res: dict) -> None:
    print("exo-gym bench (medians; 10 s episode, dt 2 ms, 4 RK4 substeps, Fourier, Table 3)")
    for c, v in res["ms_per_episode"].items():
        print(f"  {c:<8} {v:7.2f} ms/episode (kernel alone {res['kernel_ms_per_episode'][c]:.2f} ms)")
    print(f"  batch of 64: {res['single_episodes_per_s']:.0f} episodes/s on 1 thread, "
          f"{res['batch_episodes_per_s']:.0f} on {res['batch_threads']} ({res['batch_speedup']:.2f}x)")
    print(f"  realistic scenario: {res['realistic_ms_per_episode']:.2f} ms/episode "
          f"({res['realistic_cost_ratio']:.2f}x nominal)")
    if "compile" in res:
        r = res["compile"]
        print(f"  compile ({r['cpu_target']}), fresh process, empty kernel folder: "
              + ", ".join(f"{c} {v:.1f} s" for c, v in r["compile_s"].items())
              + f"; first ever (every cache empty) {r['compile_shared_s']:.1f} s")
    if "speedup_vs_python" in res:
        print(f"  plain-Python reference: {res['python_ms_per_episode']:.0f} ms/episode "
              f"(kernel {res['speedup_vs_python']:.0f}x faster)")
    if "ray" in res:
        r = res["ray"]
        print(f"  ray vs local ({r['episodes']} realistic episodes, blocks of {r['block']}): "
              f"{r['ray_episodes_per_s']:.0f} vs {r['local_episodes_per_s']:.0f} episodes/s, "
              f"ray_over_local {r['ray_over_local']:.2f} ({r['ray_over_local_min']:.2f}-"
              f"{r['ray_over_local_max']:.2f}); startup {r['ray_startup_s']:.1f} s "
              f"({r['ray_over_local_with_startup']:.2f} with it)")
    if "simd" in res:
        r = res["simd"]
        for name in ("nominal", "realistic"):
            row = r[name]
            vs_c = (f", {row['simd_batch_over_c']:.2f}x the scalar C build ({row['c_steps_per_s']:.3g}/s)"
                    if r.get("available") else "")
            print(f"  SIMD batch kernel, {name}, 1 thread: {row['simd_batch_steps_per_s']:.3g} control "
                  f"steps/s, {row['simd_over_episode_batch']:.2f}x the per-episode batch kernel{vs_c}")
    for section in ("env", "tuning", "export", "agents"):
        if section in res:
            print(f"  {section}: " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                              for k, v in res[section].items()))
