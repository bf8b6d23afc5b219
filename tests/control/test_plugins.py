"""Controller plug-ins (:mod:`exo_gym.control.plugins`): files and installed entry points.

The plug-in of these tests, ``tests/control/twin_plugin.py``, is classical SMC under the name
``twin_smc``: its episodes must be ``smc``'s bit for bit, so a comparison proves that the
plug-in's controller ran.  The entry-point tests build a real distribution with pip (offline,
``--no-build-isolation``) from a ``pyproject.toml`` that declares ``exo_gym.controllers``, as a
user's package would.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from exo_gym.control import plugins, registry

ROOT = Path(__file__).resolve().parents[2]
TWIN = Path(__file__).with_name("twin_plugin.py")


def _run(args: list[str], cwd: Path, pythonpath: tuple = ()) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([*map(str, pythonpath), str(ROOT)]),
           "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=600)


@pytest.fixture
def clean_plugins():
    """Leave the registry and the loaded files as they were."""
    before = dict(registry._REGISTRY)
    files = dict(plugins._FILES)
    yield
    registry._REGISTRY.clear()
    registry._REGISTRY.update(before)
    for name in set(plugins._FILES.values()) - set(files.values()):
        sys.modules.pop(name, None)
    plugins._FILES.clear()
    plugins._FILES.update(files)


def test_a_file_loads_once_under_a_name_from_its_resolved_path(clean_plugins, tmp_path, monkeypatch):
    mod = plugins.load_file(TWIN)
    assert mod.__name__ == plugins.module_name(TWIN) and sys.modules[mod.__name__] is mod
    assert registry.get_controller("twin_smc") is mod.SPEC
    monkeypatch.chdir(TWIN.parent)
    assert plugins.load_file(TWIN.name) is mod              # the same file by another path: not again
    assert plugins.loaded_files().count(str(TWIN.resolve())) == 1
    other = tmp_path / TWIN.name                               # same stem, another folder
    shutil.copy(TWIN, other)
    assert plugins.module_name(other) != mod.__name__
    assert plugins.module_name(other).startswith("exo_gym_plugin_twin_plugin_")


def test_the_twin_is_smc_bit_for_bit(clean_plugins):
    """The comparison every other test relies on."""
    from exo_gym.sim.config import SimConfig

    plugins.load_file(TWIN)
    a = SimConfig(controller="twin_smc", scenario="realistic", duration=0.3).run(None, seed=3, record=False)
    b = SimConfig(controller="smc", scenario="realistic", duration=0.3).run(None, seed=3, record=False)
    np.testing.assert_array_equal(a.metrics.rmse_deg, b.metrics.rmse_deg)
    np.testing.assert_array_equal(a.metrics.chattering_index, b.metrics.chattering_index)


@pytest.mark.parametrize("body, words", [
    (None, ["no such file"]),
    ("txt", ["expected a Python file (.py)"]),
    ("raise RuntimeError('boom')\n", ["RuntimeError: boom"]),
    ("raise SystemExit(3)\n", ["the file exited when imported"]),
    ("raise ValueError('first\\nsecond')\n", ["ValueError: first"]),
    ("def broken(:\n", ["SyntaxError"]),
])
def test_bad_files_are_refused_in_one_line(clean_plugins, tmp_path, body, words):
    path = tmp_path / ("p.txt" if body == "txt" else "p.py")
    if body is not None:
        path.write_text("x = 1\n" if body == "txt" else body)
    with pytest.raises(ValueError) as err:
        plugins.load_file(path)
    msg = str(err.value)
    assert msg.startswith(f"--plugin {path}: ") and "\n" not in msg
    assert all(w in msg for w in words), msg
    assert str(path.resolve()) not in plugins.loaded_files() and plugins.module_name(path) not in sys.modules


# --- entry points ---------------------------------------------------------------------------------

PYPROJECT = """\
[build-system]
requires = ["setuptools>=61"]
build-backend = "setuptools.build_meta"

[project]
name = "{dist}"
version = "0.1"

[project.entry-points."exo_gym.controllers"]
{entries}
"""


def _install(tmp_path: Path, dist: str, entries: dict[str, str], modules: dict[str, str]) -> Path:
    """Build and install a distribution into ``tmp_path / "site"`` with pip (offline)."""
    src = tmp_path / "src"
    pkg = src / "my_controllers"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    for name, text in modules.items():
        (pkg / f"{name}.py").write_text(text)
    (src / "pyproject.toml").write_text(PYPROJECT.format(
        dist=dist, entries="\n".join(f'{k} = "{v}"' for k, v in entries.items())))
    site = tmp_path / "site"
    p = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                        "--no-index", "--target", str(site), str(src)], capture_output=True, text=True,
                       timeout=300)
    if p.returncode != 0:
        pytest.skip(f"pip cannot build a local package offline here: {p.stderr[-300:]}")
    return site


@pytest.fixture
def discover_again(clean_plugins, monkeypatch):
    """Entry points looked up anew (as in a fresh process), then back to this session's state."""
    monkeypatch.setattr(plugins, "_DISCOVERED", False)
    yield
    plugins._DISCOVERED = True
    for name in [m for m in sys.modules if m == "my_controllers" or m.startswith("my_controllers.")]:
        sys.modules.pop(name)


def test_entry_points_register_on_first_lookup(discover_again, tmp_path, monkeypatch):
    """A module that registers on import, a ControllerSpec (the same one: no conflict), and a callable."""
    caller = TWIN.read_text().replace('NAME = "twin_smc"', 'NAME = "twin_called"').replace(
        "SPEC = register_controller(", "def register():\n    return register_controller(")
    site = _install(tmp_path, "my-controllers", {"twin_smc": "my_controllers.twin",
                                                  "twin_spec": "my_controllers.twin:SPEC",
                                                  "twin_called": "my_controllers.called:register"},
                    {"twin": TWIN.read_text(), "called": caller})
    monkeypatch.syspath_prepend(str(site))
    assert "twin_smc" not in registry._REGISTRY
    names = registry.controller_names()
    assert names[:6] == ("smc", "stsmc", "smc_irc", "smc_lpf", "irc", "ctc")
    assert {"twin_smc", "twin_called"} <= set(names)
    assert registry.get_controller("twin_smc") is sys.modules["my_controllers.twin"].SPEC


def test_a_broken_entry_point_is_named_with_its_distribution(discover_again, tmp_path, monkeypatch):
    site = _install(tmp_path, "broken-controllers", {"oops": "my_controllers.oops"},
                    {"oops": "raise ImportError('no numba here')\n"})
    monkeypatch.syspath_prepend(str(site))
    with pytest.raises(ValueError) as err:
        registry.controller_names()
    msg = str(err.value)
    assert "\n" not in msg
    for w in ("entry point oops = my_controllers.oops", "exo_gym.controllers", "broken-controllers",
              "ImportError: no numba here"):
        assert w in msg, msg
    assert not plugins._DISCOVERED        # tried again next time, not silently skipped


def test_installed_plugin_from_the_shell(tmp_path):
    """``exo-gym simulate --controller twin_smc`` in a fresh process with the package installed: the
    metrics are smc's; a broken one is one line, exit 2."""
    site = _install(tmp_path, "my-controllers", {"twin_smc": "my_controllers.twin"},
                    {"twin": TWIN.read_text()})
    run = ["-m", "exo_gym.cli", "simulate", "--duration", "0.3", "--json", "--controller"]
    twin = _run([*run, "twin_smc"], tmp_path, (site,))
    assert twin.returncode == 0, twin.stderr
    smc = _run([*run, "smc"], tmp_path)
    a, b = json.loads(twin.stdout), json.loads(smc.stdout)
    assert a["rmse_deg"] == b["rmse_deg"] and a["chattering_index"] == b["chattering_index"]
    shutil.rmtree(tmp_path / "src")
    bad = _install(tmp_path / "bad", "broken-controllers", {"oops": "my_controllers.oops:missing"},
                   {"oops": "x = 1\n"})
    p = _run([*run, "smc"], tmp_path, (bad,))
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert p.stderr.strip().count("\n") == 0, p.stderr
    assert p.stderr.startswith("exo-gym simulate: error: entry point oops = my_controllers.oops:missing")
    assert "broken-controllers" in p.stderr


# --- numba's cache ------------------------------------------------------------------------------------

def test_a_plugin_run_and_a_script_run_keep_their_numba_caches_apart(tmp_path):
    """numba names a cache file after the source file, but its entry records the module: without
    the plug-in's own file names, the script run would load the plug-in run's entry (and fail to
    import its module), and the plug-in run after it ``__main__``'s."""
    copy = tmp_path / "twin_plugin.py"
    shutil.copy(TWIN, copy)
    plug = ["-m", "exo_gym.cli", "--plugin", str(copy), "simulate", "--controller", "twin_smc",
            "--duration", "0.01"]
    first = _run(plug, tmp_path)
    assert first.returncode == 0, first.stderr
    # the file's own cache entries: beside it, or under $NUMBA_CACHE_DIR (CI sets one)
    if os.environ.get("NUMBA_CACHE_DIR"):     # numba's own folder for this file's folder
        from numba.core.caching import _CacheLocator

        found = (Path(os.environ["NUMBA_CACHE_DIR"]) / _CacheLocator.get_suitable_cache_subpath(str(copy))
                 ).glob("*.nbi")
    else:
        found = (tmp_path / "__pycache__").glob("*.nbi")
    cached = sorted(p.name for p in found if "twin_plugin" in p.name)
    assert cached and all(n.startswith(plugins.module_name(copy)) for n in cached), cached
    script = _run([str(copy)], tmp_path)
    assert script.returncode == 0 and script.stdout.strip() == "doubled 3.0", script.stderr
    again = _run(plug, tmp_path)
    assert again.returncode == 0 and "Traceback" not in again.stderr, again.stderr
    script = _run([str(copy)], tmp_path)     # now from the script's own cache entry
    assert script.returncode == 0 and script.stdout.strip() == "doubled 3.0", script.stderr
