"""``exo-gym bench`` and the harnesses of ``benchmarks/``: found in a checkout, refused without."""

from __future__ import annotations

import sys
from pathlib import Path

from exo_gym.cli import bench as cli_bench
from exo_gym.cli import main

ROOT = Path(__file__).resolve().parents[2]


def test_bench_ray_episodes_are_bounded(capsys):
    assert main(["bench", "--ray-episodes", "2000000"]) == 2
    assert "--ray-episodes" in capsys.readouterr().err


def test_the_harnesses_are_found_beside_the_package():
    assert cli_bench.find_harnesses() == ROOT
    assert cli_bench._use_harnesses() == ROOT


def test_every_section_names_a_function_of_the_harnesses():
    import importlib

    for section, (module, func) in cli_bench.SECTIONS.items():
        assert module.startswith("benchmarks."), section
        path = ROOT / Path(*module.split(".")).with_suffix(".py")
        assert path.is_file(), section
        assert f"def {func}(" in path.read_text() or f"\n{func} = " in path.read_text(), section
    assert callable(importlib.import_module("benchmarks.kernel_speed").bench_kernel)


def test_without_harnesses_bench_refuses_in_one_line(monkeypatch, capsys):
    """A pip-installed package has no benchmarks/: one line, exit 2, before anything runs."""
    monkeypatch.setattr(cli_bench, "find_harnesses", lambda: None)
    assert main(["bench", "--skip", "compile,python,simd,env,tuning,export,agents,ray"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "benchmarks/" in err and "source checkout" in err
    assert err.startswith("exo-gym bench: error: the speed harnesses are not installed")


def test_the_package_does_not_import_the_harnesses():
    import subprocess

    code = ("import sys, exo_gym, exo_gym.sim.config, exo_gym.cli.bench, tuning, agents; "
            "print(sorted(m for m in sys.modules if m == 'benchmarks' or m.startswith('benchmarks.')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_find_harnesses_skips_another_projects_benchmarks(monkeypatch, tmp_path):
    import exo_gym

    fake = tmp_path / "site" / "exo_gym"
    fake.mkdir(parents=True)
    (tmp_path / "site" / "benchmarks").mkdir()           # someone else's benchmarks package
    (tmp_path / "site" / "benchmarks" / "__init__.py").write_text("")
    monkeypatch.setattr(exo_gym, "__file__", str(fake / "__init__.py"))
    monkeypatch.setattr(sys, "path", [str(tmp_path / "site")])
    assert cli_bench.find_harnesses() is None
    monkeypatch.setattr(sys, "path", [str(tmp_path / "site"), str(ROOT)])
    assert cli_bench.find_harnesses() == ROOT
