"""Golden outputs of exo-gym's public entry points, for the package-layout refactor.

Every case below calls only entry points that survive the move of the modules into
``exo_gym/{physics,control,sim,envs,analysis,cli}``: the command line ``main`` of
``exo_gym.cli`` (called in-process, stdout captured), ``exo_gym.simulate``,
``exo_gym.SimConfig``, ``exo_gym.LegParams``, ``gymnasium.make("ExoLeg-v0")`` and
``gymnasium.make_vec("ExoLeg-v0", vectorization_mode="vector_entry_point")``.  Each case
returns a JSON-ready tree; :func:`normalise` turns it into the canonical form that is both
stored (``tests/golden/<case>.json``) and compared by ``tests/test_golden.py``, which runs
this same file, so there is one definition of every case.

Canonical form: floats exactly (JSON writes ``repr``, which round-trips); non-finite
floats as the strings ``"nonfinite:inf"``, ``"nonfinite:-inf"``, ``"nonfinite:nan:0x<bits>"``;
numpy arrays as ``{"ndarray": dtype, "shape": [...], "data": nested lists}``; numpy
scalars as Python scalars; tuples as lists; text outputs as lists of lines.  The comparison
(:func:`first_difference`) is by type, by bit pattern for floats and by key order for dicts.

Left out because they are not functions of the inputs: wall-clock times (``wall_time_s``;
the ``timing.json`` of robustness, tune and pareto) and the temporary output folder, replaced by ``<TMP>``
wherever a path to it is printed or written.

Order of compilation and CPU.  Every numba function the kernel reaches declares its floating-point
flags (:mod:`exo_gym._jit`), so which controller compiles first no longer changes any bit (numba
gives an undeclared callee the flags of whichever caller compiles it first, numba#7168: that made
the last bits of SMC + IRC depend on the history of numba's cache until the flags were declared).
The kernels are built for one instruction set, x86-64-v3, whatever the host, and what feeds a
simulation from numpy uses the C library's sin/cos/exp/log rather than numpy's CPU-dispatched
ones (:mod:`exo_gym._libm`), so the goldens hold on every x86-64-v3 machine (Intel with AVX-512
or AMD Zen alike).  ``tests/test_golden.py`` computes the cases once per session in a child process
on the session's warm caches; its slow tier checks both claims: a child with an empty numba
cache that compiles ``--first-compile smc`` first (the goldens were written with ``smc_irc``
first), and a child with numpy's SIMD dispatch turned off (``NPY_DISABLE_CPU_FEATURES``).
By default this script computes in a child process whose numba cache starts empty;
``--use-current-cache`` computes in this process with the caches as they are.

Regenerate only for a deliberate change of the outputs, from a clean checkout of the code whose
outputs become the reference, and say in the commit which cases changed and by how much::

    PYTHONPATH=$PWD python tests/golden/make_golden.py            # or --only CASE [CASE ...]

The goldens were first written from the pre-refactor code.  Changed deliberately since: the
kernel built for x86-64-v3 with callees inlined by LLVM instead of numba's IR inliner (issue 23:
compile in seconds, the same bits on every CPU) moved the last bits of most floats: SMC + IRC
on the nominal plant by up to 7 % (its limit cycle amplifies a last-bit change: hip RMSE
0.21977 -> 0.20987 deg) and what is computed from it (its tuning, Pareto and convergence rows),
the tuners' other results by at most 6e-7 relative, everything else by at most 2e-9 and mostly
below 1e-12; the
torque variance of ``hf_share`` is accumulated by Welford's update (every ``hf_share`` moved by
at most 5.5e-13 relative; nothing else moved); ``compare`` prints the paths it wrote (tables with
``--print``); ``tune``/``pareto`` keep timings and paths out of their result files
(``timing.json``); the episodic vector case asks for next-step autoreset explicitly; ``robustness``
streams (issue 14): its mean and std are Welford's sequential update (means moved by at most
3.5e-16 relative, stds by 1.8e-14; worst, CVaR, counts and episode rows not at all), ``results.json``
gains Clopper-Pearson failure intervals and loses the ``episode_seeds`` list, and ``episodes.csv``
is written with ``--save-episodes`` only (two of the three cases pass it).  The reference q_d, dq_d
and the sliding variable s computed without fused multiply-adds (issue 25: the C export rounds what
feeds sign(s) as the kernel does; :data:`exo_gym._jit.NO_CONTRACT`) moved the last bits again: SMC +
IRC on the nominal plant by up to 5.7 % (its limit cycle; ``hf_share`` 5.3 %, env rewards 5.7 %) and
what is computed from it (the convergence table's differences to the finest step, its Pareto front's
held-out percentages; its 30-episode tune stops at wn 18.78, zeta 9.88, objective 342.99, where it
stopped at wn 18.55, zeta 10 (at the bound), 342.19; its 2 s grid tune by at most 7.4e-5), SMC on
the nominal plant by at most 4.8e-5, everything else by at most 2e-7 and mostly below 1e-11 (every
float of the old and new files compared).

``--only NAME [NAME ...]`` regenerates some cases, ``--list`` lists them, ``--out DIR``
writes elsewhere (default: this folder), ``--check`` compares with the goldens instead of
writing, ``--keep-going`` records a case that raises as ``<case>.error.txt`` and goes on.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import importlib.util
import io
import json
import math
import os
import platform
import struct
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np

GOLDEN_DIR = Path(__file__).resolve().parent
META_FILE = "_meta.json"
ERROR_SUFFIX = ".error.txt"
COLD_ENV = "EXO_GOLDEN_COLD_CACHE"   # set in the child process that computes with an empty numba cache
FIRST_COMPILE = ("smc_irc", "smc")
_RUN: dict = {}
CONTROLLERS = ("smc", "stsmc", "smc_irc")
TMP = "<TMP>"
DROP_KEYS = frozenset({"wall_time_s"})   # wall-clock time: not a function of the inputs


# --- canonical form ---------------------------------------------------------------------------


def _float(x: float):
    if math.isfinite(x):
        return float(x)
    if math.isnan(x):
        return "nonfinite:nan:0x" + struct.pack(">d", x).hex()
    return "nonfinite:inf" if x > 0 else "nonfinite:-inf"


def normalise(obj):
    """The canonical JSON-ready form of ``obj`` (see the module docstring)."""
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, np.ndarray):
        return {"ndarray": str(obj.dtype), "shape": list(obj.shape), "data": normalise(obj.tolist())}
    if isinstance(obj, np.generic):
        return normalise(obj.item())
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return _float(obj)
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            key = k if isinstance(k, str) else str(normalise(k))
            if key in out:
                raise ValueError(f"duplicate key {key!r} after normalisation")
            out[key] = normalise(v)
        return out
    if isinstance(obj, (list, tuple)):
        return [normalise(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: normalise(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    raise TypeError(f"cannot normalise {type(obj).__name__}: {obj!r}")


def _pretty(x, depth: int = 0) -> str:
    """JSON, one key per line, lists of scalars on one line (floats as ``repr``, like json)."""
    if isinstance(x, dict) and x:
        pad = " " * (depth + 1)
        body = ",\n".join(f"{pad}{json.dumps(k)}: {_pretty(v, depth + 1)}" for k, v in x.items())
        return "{\n" + body + "\n" + " " * depth + "}"
    if isinstance(x, list) and any(isinstance(v, (dict, list)) for v in x):
        pad = " " * (depth + 1)
        return "[\n" + ",\n".join(pad + _pretty(v, depth + 1) for v in x) + "\n" + " " * depth + "]"
    return json.dumps(x, allow_nan=False)


def dumps(obj) -> str:
    """The stored text of a canonical tree."""
    return _pretty(normalise(obj)) + "\n"


def canonical(obj):
    """``obj`` as it reads back from its golden file (JSON round trip of :func:`normalise`)."""
    return json.loads(dumps(obj))


def load_golden(name: str, directory: Path = GOLDEN_DIR):
    return json.loads((Path(directory) / f"{name}.json").read_text(encoding="utf-8"))


def _show(v) -> str:
    text = json.dumps(v) if not isinstance(v, float) else f"{v!r} (0x{struct.pack('>d', v).hex()})"
    return text if len(text) <= 200 else text[:200] + "..."


def first_difference(expected, actual, path: str = "$") -> str | None:
    """None if the canonical trees are identical (types, float bits, key order), else where not."""
    if type(expected) is not type(actual):
        return (f"{path}: type {type(expected).__name__} -> {type(actual).__name__} "
                f"(golden {_show(expected)}, now {_show(actual)})")
    if isinstance(expected, dict):
        ek, ak = list(expected), list(actual)
        if ek != ak:
            missing = [k for k in ek if k not in actual]
            extra = [k for k in ak if k not in expected]
            if missing or extra:
                return f"{path}: keys missing {missing}, unexpected {extra}"
            return f"{path}: key order {ek} -> {ak}"
        for k in ek:
            d = first_difference(expected[k], actual[k], f"{path}[{k!r}]")
            if d:
                return d
        return None
    if isinstance(expected, list):
        for i, (e, a) in enumerate(zip(expected, actual, strict=False)):
            d = first_difference(e, a, f"{path}[{i}]")
            if d:
                return d
        if len(expected) != len(actual):
            return f"{path}: length {len(expected)} -> {len(actual)}"
        return None
    if isinstance(expected, float):
        if struct.pack(">d", expected) != struct.pack(">d", actual):
            return f"{path}: golden {_show(expected)}, now {_show(actual)}"
        return None
    if expected != actual:
        return f"{path}: golden {_show(expected)}, now {_show(actual)}"
    return None


def _lines(text: str) -> list[str]:
    return text.split("\n")


def _scrub(obj, tmp: str):
    """Drop wall-clock keys; replace the temporary folder in every string."""
    if isinstance(obj, dict):
        return {k: _scrub(v, tmp) for k, v in obj.items() if k not in DROP_KEYS}
    if isinstance(obj, list):
        return [_scrub(v, tmp) for v in obj]
    if isinstance(obj, str):
        return obj.replace(tmp, TMP)
    return obj


# --- the command line, in process -------------------------------------------------------------


def run_cli(args) -> str:
    """``exo-gym ARGS`` in this process; its stdout (exit status 0 asserted)."""
    from exo_gym.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main([str(a) for a in args])
    if rc != 0:
        raise RuntimeError(f"exo-gym {' '.join(map(str, args))} exited {rc}: {err.getvalue().strip()}")
    return out.getvalue()


@contextlib.contextmanager
def _tmpdir():
    with tempfile.TemporaryDirectory(prefix="exo-golden-") as d:
        yield str(Path(d).resolve())


def _read_json(path: Path):
    return json.loads(Path(path).read_text(encoding="utf-8"))


def _read_lines(path: Path) -> list[str]:
    return _lines(Path(path).read_text(encoding="utf-8"))


# --- cases: simulate / convergence -------------------------------------------------------------


def _simulate_json(*args):
    return lambda: json.loads(run_cli(["simulate", "--json", *args]))


def _simulate_text(*args):
    return lambda: {"stdout": _lines(run_cli(["simulate", *args]))}


def case_convergence():
    return json.loads(run_cli(["convergence", "--json"]))


# --- cases: compare ------------------------------------------------------------------------------


def _compare(*args):
    def case():
        with _tmpdir() as tmp:
            out = Path(tmp) / "compare"
            stdout = run_cli(["compare", "--no-figures", "--out", out, *args])
            res = {"stdout": _lines(stdout), "comparison.json": _read_json(out / "comparison.json"),
                   "comparison.csv": _read_lines(out / "comparison.csv"),
                   "comparison.md": _read_lines(out / "comparison.md")}
            return _scrub(res, tmp)
    return case


# --- cases: robustness --------------------------------------------------------------------------


def _robustness(*args):
    def case():
        with _tmpdir() as tmp:
            out = Path(tmp) / "robustness"
            stdout = run_cli(["robustness", "--no-figures", "--no-progress", "--json", "--out", out, *args])
            text = (out / "results.json").read_text(encoding="utf-8")
            episodes = out / "episodes.csv"      # written with --save-episodes only
            res = {"stdout_is_results_json": stdout == text, "results.json": json.loads(text),
                   "report.md": _read_lines(out / "report.md"),
                   "summary.csv": _read_lines(out / "summary.csv"),
                   "episodes.csv": _read_lines(episodes) if episodes.exists() else None}
            # timing.json holds only the wall time: left out
            return _scrub(res, tmp)
    return case


# --- cases: tune / pareto -----------------------------------------------------------------------


def _tune(*args):
    def case():
        with _tmpdir() as tmp:
            out = Path(tmp) / "tune"
            stdout = json.loads(run_cli(["tune", "--quiet", "--json", "--out", out, *args]))
            result = _read_json(out / "result.json")
            return _scrub({"stdout_is_result_json": stdout == result, "result.json": result}, tmp)
    return case


def _pareto(*args):
    def case():
        with _tmpdir() as tmp:
            out = Path(tmp) / "pareto"
            stdout = json.loads(run_cli(["pareto", "--quiet", "--json", "--out", out, *args]))
            result = _read_json(out / "pareto.json")
            return _scrub({"stdout_is_pareto_json": stdout == result, "pareto.json": result,
                           "front.csv": _read_lines(out / "front.csv")}, tmp)
    return case


# --- cases: the Python API ----------------------------------------------------------------------


def case_api_simulate_record():
    import exo_gym

    out = {}
    for c in CONTROLLERS:
        r = exo_gym.simulate(c, duration=0.4, record=True)
        out[c] = {"to_dict": r.to_dict(), "metrics": r.metrics, "failed": r.failed,
                  "signals": {k: getattr(r, k) for k in ("t", "q", "dq", "q_d", "tau", "s")}}
    return out


def case_api_simulate_options():
    import exo_gym

    # the README's example, plus the other settings of simulate()
    r = exo_gym.simulate("smc_irc", wn=120.0, lam=(50, 60, 40), nominal=exo_gym.LegParams(m3=0.7),
                         scenario="realistic", seed=3, record=False)
    r2 = exo_gym.simulate("stsmc", reference="sine", duration=0.6, dt=0.001, substeps=2, gait_period=1.5,
                          initial_offset_deg=(0.5, -0.3, 0.2), convention="anatomical", hf_cutoff_hz=20.0,
                          k1=(9.0, 11.0, 8.0), record=True)
    r3 = exo_gym.simulate("smc_irc", duration=2.0, irc_method="euler", zeta=2.0, record=False,
                          plant=exo_gym.LegParams(m2=3.5))
    return {"readme_example": {"to_dict": r.to_dict(), "metrics": r.metrics},
            "stsmc_sine_anatomical": {"to_dict": r2.to_dict(), "metrics": r2.metrics,
                                      "q": r2.q, "tau": r2.tau, "s": r2.s},
            "smc_irc_euler_plant": {"to_dict": r3.to_dict(), "metrics": r3.metrics}}


def case_api_simconfig_batch():
    import exo_gym

    out = {}
    for label, c, sc, dur, seeds, gains in (
            ("smc_realistic", "smc", "realistic", 2.0, list(range(8)), {}),
            ("smc_irc_stress", "smc_irc", "stress", 4.0, list(range(8)), {}),
            ("stsmc_realistic", "stsmc", "realistic", 1.0, [7, 11, 7, 123456789], {}),
            ("smc_irc_low_wn_realistic", "smc_irc", "realistic", 10.0, list(range(8)),
             {"wn": 12.0, "zeta": 0.4})):
        cfg = exo_gym.SimConfig(c, scenario=sc, duration=dur)
        g, garr = cfg.gains_array(**gains)
        batch = cfg.run_batch(np.stack([garr] * len(seeds)), seeds=seeds)
        single = cfg.run(g, seed=seeds[-1], record=False)
        # the kernel's gain array itself is an internal layout: the gains go in by their names
        out[label] = {"gains": g.to_dict(), "settings": cfg.settings(), "metrics": batch.metrics,
                      "seeds": batch.seeds, "single_last_seed": single.to_dict()}
    return out


# --- cases: ExoLeg-v0 ---------------------------------------------------------------------------


def _actions(n: int, shape) -> np.ndarray:
    return np.random.default_rng(0).uniform(-1.0, 1.0, size=(n, *shape)).astype(np.float32)


def _transition(obs, reward, terminated, truncated, info) -> dict:
    return {"obs": obs, "reward": reward, "terminated": terminated, "truncated": truncated, "info": info}


def _env_episodic(controller: str, scenario: str = "nominal", n: int = 4, **kwargs):
    def case():
        import gymnasium

        import exo_gym  # noqa: F401  (registers ExoLeg-v0)

        env = gymnasium.make("ExoLeg-v0", mode="episodic", controller=controller, scenario=scenario, **kwargs)
        acts = _actions(n, env.action_space.shape)
        acts[0] = 0.0                                   # action 0 = the base (Table 3) gains
        episodes = []
        for i, a in enumerate(acts):
            options = {"scenario_seed": 1000 + i} if (scenario != "nominal" and i == n - 1) else None
            obs, info = env.reset(seed=i, options=options)
            step = env.step(a)
            episodes.append({"action": a, "reset": {"obs": obs, "info": info}, "step": _transition(*step),
                             "gains": env.unwrapped.action_to_gains(a).to_dict()})
        env.close()
        return {"spaces": {"action": [env.action_space.low, env.action_space.high],
                           "observation": [env.observation_space.low, env.observation_space.high]},
                "episodes": episodes}
    return case


def _env_schedule(controller: str, scenario: str = "nominal", n: int = 30, **kwargs):
    """``n`` actions from default_rng(0); an ended episode is reset (seed 0, 1, ...) and goes on."""
    def case():
        import gymnasium

        import exo_gym  # noqa: F401

        env = gymnasium.make("ExoLeg-v0", mode="schedule", controller=controller, scenario=scenario, **kwargs)
        acts = _actions(n, env.action_space.shape)
        episode = 0
        obs, info = env.reset(seed=episode)
        resets = [{"at_step": 0, "obs": obs, "info": info}]
        steps = []
        for k, a in enumerate(acts):
            step = env.step(a)
            steps.append(_transition(*step))
            if step[2] or step[3]:
                episode += 1
                obs, info = env.reset(seed=episode)
                resets.append({"at_step": k + 1, "obs": obs, "info": info})
        env.close()
        return {"actions": acts, "resets": resets, "steps": steps}
    return case


def _vector(num_envs: int, n: int, seed: int = 0, **kwargs):
    def case():
        import gymnasium

        import exo_gym  # noqa: F401

        venv = gymnasium.make_vec("ExoLeg-v0", num_envs=num_envs, vectorization_mode="vector_entry_point",
                                  **kwargs)
        acts = _actions(n, venv.action_space.shape)
        obs, info = venv.reset(seed=seed)
        steps = [_transition(*venv.step(a)) for a in acts]
        venv.close()
        return {"class": type(venv).__name__, "actions": acts, "reset": {"obs": obs, "info": info},
                "steps": steps}
    return case


# --- the registry -------------------------------------------------------------------------------


def _build_cases() -> dict:
    cases = {}
    for c in CONTROLLERS:
        cases[f"cli_simulate_{c}_nominal_2s"] = _simulate_json("--controller", c, "--duration", "2")
    for c in CONTROLLERS:
        cases[f"cli_simulate_{c}_realistic_seed3_2s"] = _simulate_json(
            "--controller", c, "--scenario", "realistic", "--seed", "3", "--duration", "2")
    for c in CONTROLLERS:
        cases[f"cli_simulate_{c}_stress_seed1_2s"] = _simulate_json(
            "--controller", c, "--scenario", "stress", "--seed", "1", "--duration", "2")
    for c in CONTROLLERS:   # the default duration, 10 s
        cases[f"cli_simulate_{c}_nominal_10s"] = _simulate_json("--controller", c)
        cases[f"cli_simulate_{c}_realistic_seed3_10s"] = _simulate_json(
            "--controller", c, "--scenario", "realistic", "--seed", "3")
        cases[f"cli_simulate_{c}_stress_seed1_10s"] = _simulate_json(
            "--controller", c, "--scenario", "stress", "--seed", "1")
    cases["cli_simulate_options"] = _simulate_json(
        "--controller", "smc_irc", "--reference", "sine", "--irc-method", "euler", "--wn", "80",
        "--zeta", "2", "--lam", "55,60,45", "--initial-offset", "0.5", "--substeps", "2",
        "--gait-period", "1.5", "--dt", "0.001", "--duration", "1.5")
    cases["cli_simulate_text_smc_realistic"] = _simulate_text(
        "--controller", "smc", "--scenario", "realistic", "--seed", "3", "--duration", "2")
    cases["cli_simulate_text_stsmc_stress"] = _simulate_text(
        "--controller", "stsmc", "--scenario", "stress", "--seed", "1", "--duration", "4")
    low_wn = ("--controller", "smc_irc", "--wn", "12", "--zeta", "0.4", "--scenario", "realistic")
    cases["cli_simulate_text_failure"] = _simulate_text(*low_wn, "--seed", "1")    # fails at 1.2 s
    cases["cli_simulate_failure"] = _simulate_json(*low_wn, "--seed", "2")
    cases["cli_convergence"] = case_convergence
    cases["cli_compare_default"] = _compare()
    cases["cli_compare_sine_euler_2s"] = _compare("--reference", "sine", "--irc-method", "euler",
                                                  "--duration", "2")
    cases["cli_robustness_realistic_seed5"] = _robustness("--scenario", "realistic", "--episodes", "8",
                                                          "--seed", "5", "--save-episodes")
    cases["cli_robustness_stress_smc_irc_seed1"] = _robustness(
        "--controller", "smc_irc", "--scenario", "stress", "--episodes", "8", "--seed", "1",
        "--duration", "4", "--chunk", "3", "--save-episodes")
    cases["cli_robustness_failures"] = _robustness(*low_wn, "--episodes", "8", "--seed", "5")
    cases["cli_tune_smc_irc_nominal"] = _tune("--budget", "30", "--seed", "1")
    cases["cli_tune_smc_realistic_j"] = _tune(
        "--controller", "smc", "--params", "lam,K", "--objective", "j", "--scenario", "realistic",
        "--seeds", "2", "--held-out-seeds", "2", "--budget", "24", "--seed", "2", "--duration", "2")
    cases["cli_tune_grid"] = _tune("--method", "grid", "--budget", "9", "--seed", "0", "--duration", "2")
    cases["cli_pareto_nominal"] = _pareto("--budget", "10", "--eps", "0.5,1", "--seed", "0")
    cases["api_simulate_record"] = case_api_simulate_record
    cases["api_simulate_options"] = case_api_simulate_options
    cases["api_simconfig_batch"] = case_api_simconfig_batch
    for c in CONTROLLERS:
        cases[f"env_episodic_{c}_nominal"] = _env_episodic(c)
    cases["env_episodic_smc_realistic"] = _env_episodic("smc", "realistic", n=5)
    cases["env_episodic_smc_stress"] = _env_episodic("smc", "stress", n=4, duration=4.0)
    for c in CONTROLLERS:
        cases[f"env_schedule_{c}_nominal"] = _env_schedule(c)
    cases["env_schedule_smc_irc_realistic"] = _env_schedule("smc_irc", "realistic")
    cases["env_schedule_stsmc_stress_w"] = _env_schedule("stsmc", "stress", w_en=0.5, w_ci=2.0,
                                                         decision_steps=7)
    cases["env_schedule_smc_irc_short"] = _env_schedule("smc_irc", "nominal", n=40, duration=0.3)
    cases["env_schedule_smc_all_short"] = _env_schedule("smc", "realistic", n=30, duration=0.2,
                                                        params="all")
    cases["env_schedule_smc_irc_failure"] = _env_schedule("smc_irc", "realistic", n=40, duration=0.3,
                                                          gains={"wn": 12.0, "zeta": 0.4})
    cases["vec_schedule_smc_irc_nominal_short"] = _vector(4, 24, mode="schedule", controller="smc_irc",
                                                          duration=0.3)
    cases["vec_schedule_smc_realistic_short"] = _vector(4, 20, seed=3, mode="schedule", controller="smc",
                                                        scenario="realistic", duration=0.1)
    cases["vec_episodic_stsmc_stress"] = _vector(4, 20, mode="episodic", controller="stsmc",
                                                 scenario="stress", duration=2.0,
                                                 autoreset_mode="NextStep")   # the old episodic default
    return cases


CASES = _build_cases()


def compute(name: str):
    """The canonical output of case ``name`` with the code imported now."""
    return canonical(CASES[name]())


# --- writing ------------------------------------------------------------------------------------


def _meta() -> dict:
    import gymnasium
    import llvmlite
    import numba
    import scipy
    from llvmlite import binding

    import exo_gym
    from exo_gym._jit import cpu_target

    return {"note": "environment the outputs were computed in (informational, not compared)",
            "exo_gym": exo_gym.__version__, "exo_gym_path": str(Path(exo_gym.__file__).resolve().parent),
            "numba_cache": "empty at start" if os.environ.get(COLD_ENV) else "as found",
            "first_compile": _RUN.get("first_compile"),
            "python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
            "numba": numba.__version__, "llvmlite": llvmlite.__version__, "gymnasium": gymnasium.__version__,
            "machine": platform.machine(), "llvm_host_cpu": binding.get_host_cpu_name(),
            "compile_target": cpu_target(),
            "numba_threads": numba.get_num_threads(), "cases": list(CASES)}


def _rerun_with_empty_cache(argv: list[str]) -> int:
    """Run this script again in a child process whose numba cache starts empty."""
    roots = []
    for name in ("exo_gym", "tuning", "agents"):   # the child imports what this process would
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.origin:
            roots.append(str(Path(spec.origin).resolve().parent.parent))
    with tempfile.TemporaryDirectory(prefix="exo-golden-numba-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, **{COLD_ENV: "1"})
        path = roots + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
        env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(path))
        return subprocess.call([sys.executable, str(Path(__file__).resolve()), *argv], env=env)


def _compute_text(name: str, keep_going: bool) -> tuple[str | None, str | None]:
    try:
        return dumps(CASES[name]()), None
    except Exception:
        if not keep_going:
            raise
        return None, traceback.format_exc()


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=GOLDEN_DIR, help="folder of the golden files")
    p.add_argument("--only", nargs="+", default=None, metavar="NAME", help="these cases only")
    p.add_argument("--list", action="store_true", help="list the cases and exit")
    p.add_argument("--check", action="store_true",
                   help="compare with the golden files in --out, write nothing")
    p.add_argument("--keep-going", action="store_true", help="record a failing case as <case>.error.txt")
    p.add_argument("--use-current-cache", action="store_true",
                   help="compute in this process with numba's cache as it is (bits may differ, see above)")
    p.add_argument("--first-compile", choices=FIRST_COMPILE, default="smc_irc",
                   help="controller of the episode run before the cases (default smc_irc; see above)")
    args = p.parse_args(argv)
    if args.list:
        print("\n".join(CASES))
        return 0
    names = args.only or list(CASES)
    unknown = [n for n in names if n not in CASES]
    if unknown:
        p.error(f"unknown case(s): {', '.join(unknown)}")
    if not args.use_current_cache and not os.environ.get(COLD_ENV):
        return _rerun_with_empty_cache(argv)
    if os.environ.get(COLD_ENV):
        cache = Path(os.environ["NUMBA_CACHE_DIR"])
        if any(cache.iterdir()):
            raise SystemExit(f"make_golden: numba cache {cache} is not empty")
    import exo_gym
    import tuning

    print(f"exo_gym from {Path(exo_gym.__file__).parent}, tuning from {Path(tuning.__file__).parent}, "
          f"numba cache {'empty at start' if os.environ.get(COLD_ENV) else 'as found'}", file=sys.stderr)
    # fixes the order of compilation (see the docstring) before any case runs
    exo_gym.simulate(args.first_compile, duration=0.1, record=False)
    _RUN["first_compile"] = args.first_compile
    if not args.check:
        args.out.mkdir(parents=True, exist_ok=True)
        if args.only is None:   # a full run also removes files of cases that no longer exist
            for f in [*args.out.glob("*.json"), *args.out.glob("*" + ERROR_SUFFIX)]:
                stem = f.name[:-len(ERROR_SUFFIX)] if f.name.endswith(ERROR_SUFFIX) else f.stem
                if f.name != META_FILE and (stem not in CASES or f.name.endswith(ERROR_SUFFIX)):
                    f.unlink()
    t_all = time.perf_counter()
    bad = 0
    for name in names:
        t0 = time.perf_counter()
        text, error = _compute_text(name, args.keep_going)
        took = f"{name:<42} {time.perf_counter() - t0:7.2f} s"
        if error is not None:
            bad += 1
            print(f"{took}  ERROR {error.strip().splitlines()[-1]}", file=sys.stderr)
            if not args.check:
                (args.out / f"{name}{ERROR_SUFFIX}").write_text(error, encoding="utf-8")
        elif args.check:
            diff = first_difference(load_golden(name, args.out), json.loads(text))
            bad += diff is not None
            print(f"{took}  {'same' if diff is None else 'DIFFERS at ' + diff}", file=sys.stderr)
        else:
            (args.out / f"{name}.json").write_text(text, encoding="utf-8")
            print(f"{took} {len(text):>9} bytes", file=sys.stderr)
    if args.only is None and not args.check:
        (args.out / META_FILE).write_text(json.dumps(_meta(), indent=1) + "\n", encoding="utf-8")
    verb = "checked against" if args.check else "written to"
    print(f"{len(names)} case(s) {verb} {args.out} in {time.perf_counter() - t_all:.1f} s"
          + (f"; {bad} {'differ or fail' if args.check else 'failed'}" if bad else ""), file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
