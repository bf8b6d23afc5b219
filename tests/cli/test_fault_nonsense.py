"""Accepted nonsense, second round of hardening: inputs that used to be taken at face value (an
initial offset of 1e6 deg, a reference of 1e300 rad, ``--eps 1,,2`` ...) or that ended in an
"internal error".  Each is refused before any work in ONE line naming the option or field and
its range, exit 2 on the command line, the same ValueError from the Python API.
"""

from __future__ import annotations

import re
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from tests.cli.faults import refused

pytestmark = pytest.mark.filterwarnings("ignore")


# --- simulate --initial-offset ---------------------------------------------------------------------

@pytest.mark.parametrize("value", ["1e6", "-91", "90.5"])
def test_initial_offset_beyond_a_quarter_turn_isrefused(value, capsys):
    refused(["simulate", "--initial-offset", value, "--duration", "0.1"], ["--initial-offset", "90"], capsys)


def test_initial_offset_api_names_the_field():
    from exo_gym.sim.config import SimConfig

    with pytest.raises(ValueError, match=r"initial_offset_deg.*90"):
        SimConfig(initial_offset_deg=[0.0, 1e6, 0.0])
    SimConfig(initial_offset_deg=[0.5, -90.0, 90.0], duration=0.1)   # within the bound: accepted


# --- simulate --reference TABLE.csv ----------------------------------------------------------------

def _table(path: Path, phases, value: float) -> str:
    rows = ["phase,hip,knee,ankle"] + [f"{p!r},{value!r},{-value!r},{value / 2!r}" for p in phases]
    path.write_text("\n".join(rows) + "\n")
    return str(path)


def test_reference_table_of_huge_angles_isrefused(tmp_path, capsys):
    csv = _table(tmp_path / "huge.csv", [0.0, 0.25, 0.5, 0.75], 1e300)
    refused(["simulate", "--reference", csv, "--duration", "0.1"], ["reference", "angles_deg", "360"],
             capsys)


def test_reference_table_of_bunched_phases_isrefused(tmp_path, capsys):
    csv = _table(tmp_path / "bunched.csv", [0.0, 1e-10, 2e-10, 3e-10], 10.0)
    refused(["simulate", "--reference", csv, "--duration", "0.1"], ["reference", "phase", "0.001"], capsys)


def test_reference_table_api_names_the_field():
    import numpy as np

    from exo_gym.physics.reference import TabulatedReference

    phase = np.linspace(0, 1, 8, endpoint=False)
    with pytest.raises(ValueError, match=r"angles_deg.*360"):
        TabulatedReference(phase, np.full((8, 3), 1e300))
    with pytest.raises(ValueError, match=r"phase.*0\.001"):
        TabulatedReference(phase * 1e-9, np.zeros((8, 3)))
    with pytest.raises(ValueError, match=r"phase.*0\.001"):      # bunched at the wrap-around
        TabulatedReference(np.linspace(0, 1 - 1e-9, 8), np.zeros((8, 3)) + [[1, 2, 3]])
    TabulatedReference(np.linspace(0, 1, 100, endpoint=False), np.zeros((100, 3)) + 359.0)   # accepted


# --- tune --rmse-max, pareto --eps: lists of numbers -----------------------------------------------

@pytest.mark.parametrize("value", ["inf", "1,inf,1", "nan", "0", "-1", "1,,2", "1,2"])
def test_tune_rmse_max_must_be_finite_and_positive(value, tmp_path, capsys):
    refused(["tune", "--controller", "smc", "--budget", "20", "--duration", "0.2", "--rmse-max", value,
              "--out", str(tmp_path / "t")], ["--rmse-max"], capsys, tmp_path)


@pytest.mark.parametrize("value", [np.inf, (1.0, np.inf, 1.0), np.nan, 0.0, -1.0, "1"])
def test_tuning_problem_rmse_max_is_refused_as_the_command_refuses_it(value):
    """The API as the CLI: ``rmse_max`` finite and > 0 per joint, None (not inf) for no bound."""
    from tuning.problem import TuningProblem

    with pytest.raises(ValueError, match=r"^rmse_max must be"):
        TuningProblem("smc", "lam", rmse_max=value, duration=0.2)
    assert np.all(np.isinf(TuningProblem("smc", "lam", rmse_max=None, duration=0.2).rmse_max))


@pytest.mark.parametrize("value", ["1,,2", ",1", "1,", "1,inf", "1,nan", "a"])
def test_pareto_eps_refuses_empty_and_non_finite_items(value, tmp_path, capsys):
    refused(["pareto", "--controller", "smc", "--budget", "20", "--duration", "0.2", "--eps", value,
              "--out", str(tmp_path / "p")], ["--eps"], capsys, tmp_path)


def test_number_lists_are_read_as_given():
    from exo_gym.cli.options import finite_list

    assert finite_list(" 1, 2.5 ,3", "--eps") == [1.0, 2.5, 3.0]
    with pytest.raises(ValueError, match="--eps.*empty"):
        finite_list("1,,2", "--eps")


# --- train --config ----------------------------------------------------------------------------------

@pytest.mark.parametrize("text", ["ExoLeg-v0:\n", "ExoLeg-v0: {}\nexo_gym:\n  eval_freq: 64\n",
                                  '{"ExoLeg-v0": {}}'])
def test_train_config_with_an_empty_section_isrefused(text, tmp_path, capsys):
    """PPO's defaults (2048 steps x 8 envs a rollout) would train 16,384 steps for --timesteps 64."""
    pytest.importorskip("stable_baselines3")
    cfg = tmp_path / ("c.json" if text.startswith("{") else "c.yaml")
    cfg.write_text(text)
    refused(["train", "--config", str(cfg), "--timesteps", "64", "--out", str(tmp_path / "run")],
             ["ExoLeg-v0", "empty", "n_steps"], capsys, tmp_path)


@pytest.mark.parametrize("value", ["5", "[1, 2]", "hello"])
def test_train_config_env_kwargs_must_be_a_mapping(value, tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"ExoLeg-v0:\n  n_envs: 2\n  n_steps: 16\nexo_gym:\n  env_kwargs: {value}\n")
    refused(["train", "--config", str(cfg), "--timesteps", "64", "--out", str(tmp_path / "run")],
             ["env_kwargs", "mapping"], capsys, tmp_path)
    refused(["train", "--set", f"env_kwargs={value}", "--out", str(tmp_path / "run")],
             ["env_kwargs", "mapping"], capsys, tmp_path)


# --- seeds of the environments -----------------------------------------------------------------------

@pytest.mark.parametrize("seed", [2**80, 2**64, 2**63, -1, 1.5, True, "3"])
def test_env_reset_seed_must_be_an_integer_below_2_63(seed):
    import gymnasium as gym

    env = gym.make("exo_gym:ExoLeg-v0", mode="episodic", duration=0.1)
    with pytest.raises(ValueError, match=r"seed.*2\*\*63"):
        env.reset(seed=seed)
    with pytest.raises(ValueError, match=r"scenario_seed.*2\*\*63"):
        env.reset(seed=0, options={"scenario_seed": seed})
    env.reset(seed=2**63 - 1)
    env.close()


def test_vector_env_reset_seed_must_be_an_integer_below_2_63():
    import gymnasium as gym

    envs = gym.make_vec("exo_gym:ExoLeg-v0", num_envs=2, mode="episodic", duration=0.1)
    with pytest.raises(ValueError, match=r"seed.*2\*\*63"):
        envs.reset(seed=2**63 - 1)         # sub-environment 1 would get 2**63
    with pytest.raises(ValueError, match=r"seed\[1\].*2\*\*63"):
        envs.reset(seed=[0, 2**80])
    envs.reset(seed=2**63 - 2)
    envs.close()


# --- evaluate --seed ---------------------------------------------------------------------------------

@pytest.mark.parametrize("value", [str(2**64), str(2**43), "-1", "1.5"])
def test_evaluate_seed_beyond_the_last_held_out_block_isrefused(value, tmp_path, capsys):
    """--seed S uses scenario seeds 2**32 + S * 2**20 + k: 2**64 ended in an OverflowError."""
    pytest.importorskip("stable_baselines3")
    refused(["evaluate", "--model", str(tmp_path / "missing"), "--seed", value,
              "--out", str(tmp_path / "e")], ["--seed"], capsys, tmp_path)


def test_held_out_seeds_api_names_seed():
    from agents.episodes import held_out_seeds

    top = (2**63 - 2**32) // 2**20 - 1
    assert held_out_seeds(top, 2**20)[-1] == 2**63 - 1
    for bad in (top + 1, 2**64, -1, 1.5, True):
        with pytest.raises(ValueError, match=rf"seed must be .*>= 0 and <= {top}"):
            held_out_seeds(bad, 4)


# --- controller plug-ins -------------------------------------------------------------------------------

_PLUGIN = '''
from dataclasses import dataclass

from exo_gym.control import ControllerSpec, Gains, register_controller


@dataclass(frozen=True)
class BadGains(Gains):
    lam: float | tuple = 60.0
    controller = "bad_law"


register_controller(ControllerSpec(name="bad_law", label="Bad", colour="k", gains=BadGains,
                                   bounds={{"lam": (1.0, 100.0)}}, {field}={value}), replace=True)
'''


@pytest.mark.parametrize("field,value", [("law", "None"), ("law", "print"), ("law", "lambda *a: 0.0"),
                                         ("prepare", "None"), ("init", "3")])
def test_benchmark_plugin_whose_law_is_not_a_numba_function_isrefused(field, value, tmp_path, capsys):
    from exo_gym.control.registry import _REGISTRY

    law = "" if field == "law" else "law=__import__('exo_gym.control.smc', fromlist=['x']).smc_law, "
    plugin = tmp_path / "bad_plugin.py"
    plugin.write_text(_PLUGIN.format(field=law + field, value=value))
    try:
        refused(["benchmark", "--plugin", str(plugin), "--controllers", "bad_law", "--budget", "20",
                  "--duration", "0.2", "--no-figures", "--out", str(tmp_path / "b")],
                 ["--plugin", field, "numba function"], capsys, tmp_path)
    finally:
        _REGISTRY.pop("bad_law", None)


def test_controller_spec_checks_its_functions():
    from exo_gym.control import ControllerSpec
    from exo_gym.control.registry import get_controller

    smc = get_controller("smc")
    kw = dict(name="smc", label="x", colour="k", gains=smc.gains, bounds=smc.bounds)
    with pytest.raises(ValueError, match=r"law must be a numba function.*NoneType"):
        ControllerSpec(**kw, law=None)
    with pytest.raises(ValueError, match=r"python_law must be None or a callable"):
        ControllerSpec(**kw, law=smc.law, python_law=5)
    ControllerSpec(**kw, law=smc.law, python_law=smc.python_law)


# --- a tampered robustness checkpoint ------------------------------------------------------------------

@pytest.mark.parametrize("key,value", [("count", "abc"), ("total", -3), ("alpha", "x"), ("completed", 1.5),
                                       ("fail_reasons", {"blow-up": "many"}), ("total", 10**15),
                                       ("columns", 10**9), ("sample", 10**12), ("count", 10**6)])
def test_a_tampered_checkpoint_is_refused_naming_the_field(key, value, tmp_path):
    import json

    from exo_gym.analysis.checkpoint import CHECKPOINT_JSON
    from exo_gym.analysis.robustness import robustness
    from exo_gym.sim.backend import LocalBackend, use_backend
    from exo_gym.sim.scenario import PRESETS

    class StopAfter(LocalBackend):
        def map_batches(self, cfg, gains, seeds, block):
            for i, item in enumerate(super().map_batches(cfg, gains, seeds, block)):
                if i == 1:
                    raise KeyboardInterrupt
                yield item

    args = (["smc"], PRESETS["realistic"], 10, 1, {"duration": 0.2})
    with use_backend(StopAfter()), pytest.raises(KeyboardInterrupt):
        robustness(*args, chunk=2, progress=False, checkpoint_dir=tmp_path, checkpoint_every=1e9)
    path = tmp_path / CHECKPOINT_JSON
    meta = json.loads(path.read_text())
    meta["summaries"]["smc"][key] = value
    path.write_text(json.dumps(meta))
    field = "fail_reasons.blow-up" if key == "fail_reasons" else key
    # refused before the summary is allocated: a tampered size (total 1e15) would ask for petabytes
    tracemalloc.start()
    try:
        with pytest.raises(ValueError, match=rf"^--resume: .*summaries\.smc: .*{re.escape(field)} must be"):
            robustness(*args, chunk=2, progress=False, checkpoint_dir=tmp_path, resume=True)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 50 * 2**20, f"{peak / 2**20:.0f} MiB allocated before the refusal"


# --- train --seed ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("value", [str(2**63 - 1), str(2**64)])
def test_train_seed_whose_env_seeds_pass_2_63_isrefused(value, tmp_path, capsys):
    """Env i is reset with seed + i: with 2 envs, 2**63 - 1 would reset env 1 with 2**63."""
    pytest.importorskip("stable_baselines3")
    refused(["train", "--seed", value, "--n-envs", "2", "--timesteps", "64", "--out", str(tmp_path / "run")],
             ["--seed"], capsys, tmp_path)


def test_an_empty_train_config_path_is_refused_not_read_as_the_default(tmp_path, capsys):
    refused(["train", "--config", "", "--timesteps", "64", "--out", str(tmp_path / "r")],
            ["--config", "''"], capsys, tmp_path)


@pytest.mark.parametrize("period", ["1e-320", "0.039"])
def test_a_gait_cycle_shorter_than_20_control_periods_is_refused(period, tmp_path, capsys):
    """A cycle of fewer than 20 control steps (here dt 2 ms: 0.04 s) cannot be tracked; 1e-320 s
    used to blow up at the first step, or end as an internal error in tune and pareto."""
    tune = ["tune", "--controller", "smc", "--budget", "10", "--out", str(tmp_path / "o")]
    for cmd in (["simulate"], tune):
        refused([*cmd, "--duration", "0.1", "--gait-period", period],
                ["gait_period", "20 control periods", "0.04"], capsys, tmp_path)


def test_a_reference_that_does_not_move_is_refused_where_j_divides_by_it(tmp_path, capsys):
    """A gait period of 1e20 s: the reference stands still, the Table 3 gains' RMSE is 0 and J's
    normaliser would divide by it (a ZeroDivisionError in benchmark, before)."""
    from exo_gym.sim.objective import Scales

    for cmd in (["benchmark", "--controllers", "smc", "--no-figures"], ["tune", "--controller", "smc"]):
        refused([*cmd, "--budget", "10", "--duration", "0.1", "--gait-period", "1e20",
                 "--out", str(tmp_path / "o")], ["normalisers", "RMSE", "> 0"], capsys, tmp_path)
    with pytest.raises(ValueError, match="CI"):
        Scales((1.0, 1.0, 1.0), (1.0, 0.0, 1.0), (1.0, 1.0, 1.0), 10)


@pytest.mark.parametrize("value", [True, [1.0, False, 2.0], "1", ["1", 2, 3]],
                         ids=["bool", "per-joint-bool", "string", "per-joint-string"])
@pytest.mark.parametrize("field", ["plant_viscous", "hri_stiffness", "torque_limit", "rom_stiffness"])
def test_a_boolean_or_string_in_a_per_joint_scenario_field_is_refused(field, value, tmp_path, capsys):
    """As for the scalar fields and the gains: ``true`` is not a number (it ran as 1)."""
    import json

    from exo_gym.sim.scenario import PRESETS

    path = tmp_path / "s.json"
    path.write_text(json.dumps({**PRESETS["realistic"].to_dict(), "name": "s", field: value}))
    refused(["simulate", "--duration", "0.1", "--scenario", str(path)],
            [f"scenario.{field}", "must be a number or 3 numbers"], capsys, tmp_path)


@pytest.mark.parametrize("value", [",", "irc,,ctc", "irc,"])
def test_compare_controllers_refuses_an_empty_item(value, tmp_path, capsys):
    refused(["compare", "--controllers", value, "--duration", "0.1", "--no-figures",
             "--out", str(tmp_path / "c")], ["--controllers", "empty item"], capsys, tmp_path)
