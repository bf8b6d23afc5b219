"""The controller registry: built-in specs, registering and replacing, spec validation, gains files,
and the per-controller facts (label, colour, gain names) reports and figures ask it for."""

from __future__ import annotations

import json
from dataclasses import dataclass

import pytest

from exo_gym.control import registry
from exo_gym.control.gains import Gains
from exo_gym.control.registry import (
    CONTROLLERS,
    ControllerSpec,
    all_gain_names,
    colour,
    controller_names,
    get_controller,
    label,
    load_gains_file,
    make_gains,
    register_controller,
    table3,
)
from exo_gym.control.smc import SMCGains, smc_law
from exo_gym.control.smc_irc import IRCGains, irc_law, irc_prepare
from exo_gym.control.stsmc import STSMCGains, stsmc_law

BUILTIN = ("smc", "stsmc", "smc_irc")


@pytest.fixture
def only_builtins(monkeypatch):
    """A registry holding just the built-in controllers, restored after the test.

    Other tests (the plug-in example) may register controllers into this process.
    """
    controller_names()        # load the built-ins first
    monkeypatch.setattr(registry, "_REGISTRY", {c: registry._REGISTRY[c] for c in BUILTIN})


@dataclass(frozen=True)
class ToyGains(Gains):
    lam: float | tuple = 40.0
    K: float | tuple = 3.0
    phi: float | tuple = 0.05
    gamma: float | tuple = 7.0
    controller = "toy"


_TOY_BOUNDS = {"lam": (10.0, 300.0), "K": (0.5, 50.0), "phi": (0.002, 0.2), "gamma": (1.0, 100.0)}


def _toy(**kw) -> ControllerSpec:
    return ControllerSpec(**{"name": "toy", "label": "Toy", "colour": "tab:purple", "gains": ToyGains,
                             "bounds": _TOY_BOUNDS, "law": smc_law, **kw})


def test_builtin_specs_are_registered_in_report_order(only_builtins):
    assert controller_names() == BUILTIN
    assert list(CONTROLLERS) == list(BUILTIN) and len(CONTROLLERS) == 3
    assert "smc_irc" in CONTROLLERS and "pid" not in CONTROLLERS
    for name, cls, law, width in (("smc", SMCGains, smc_law, 0), ("stsmc", STSMCGains, stsmc_law, 3),
                                  ("smc_irc", IRCGains, irc_law, 6)):
        spec = get_controller(name)
        assert spec.name == name and spec.gains is cls and spec.law is law and spec.state_width == width
        assert set(spec.bounds) == set(cls.gain_names())
        assert table3(name) == cls()
    assert get_controller("smc_irc").prepare is irc_prepare
    assert get_controller("smc_irc").default_free == ("wn", "zeta")
    with pytest.raises(ValueError, match="controller must be one of"):
        get_controller("pid")


def test_label_colour_and_gain_names_in_registration_order(only_builtins):
    assert [label(c) for c in BUILTIN] == ["SMC", "ST-SMC", "SMC + IRC"]
    assert [colour(c) for c in BUILTIN] == ["tab:red", "tab:blue", "tab:green"]
    assert all_gain_names() == ("lam", "K", "phi", "k1", "k2", "wn", "zeta")
    register_controller(_toy())
    assert controller_names() == (*BUILTIN, "toy")           # a plug-in comes after the built-ins
    assert label("toy") == "Toy" and colour("toy") == "tab:purple"
    assert all_gain_names() == ("lam", "K", "phi", "k1", "k2", "wn", "zeta", "gamma")  # each once


def test_duplicate_name_is_refused_and_replace_works(only_builtins):
    first = register_controller(_toy())
    assert get_controller("toy") is first and "toy" in CONTROLLERS
    assert register_controller(first) is first               # the same spec again is a no-op
    second = _toy(label="Toy 2")
    with pytest.raises(ValueError, match="already registered"):
        register_controller(second)
    assert get_controller("toy") is first
    assert register_controller(second, replace=True) is second
    assert get_controller("toy") is second and controller_names().count("toy") == 1
    with pytest.raises(ValueError, match="already registered"):
        register_controller(ControllerSpec(name="smc", label="x", colour="k", gains=SMCGains,
                                           bounds=get_controller("smc").bounds, law=smc_law))
    assert get_controller("smc").label == "SMC"


@pytest.mark.parametrize("kw, needle", [
    ({"bounds": {k: v for k, v in _TOY_BOUNDS.items() if k != "gamma"}},
     r"no bounds for gain\(s\) \['gamma'\]"),
    ({"bounds": {**_TOY_BOUNDS, "K": (5.0, 1.0)}}, r"bounds\[K\] must satisfy 0 < low < high"),
    ({"bounds": {**_TOY_BOUNDS, "K": (0.0, 1.0)}}, r"bounds\[K\] must satisfy"),
    ({"state_width": 13}, "state_width must be in"),
    ({"default_free": ("gamma", "zeta")}, "default_free names unknown gain 'zeta'"),
    ({"name": "toy2"}, "its gains class says controller 'toy'"),
    ({"gains": dict}, "gains must be a Gains dataclass"),
])
def test_invalid_specs_are_refused(kw, needle):
    with pytest.raises(ValueError, match=needle):
        _toy(**kw)


def test_a_lanes_law_is_not_a_field_any_more():
    # the SIMD batch kernel's lane laws left the package (benchmarks/simd/laws.py): a plug-in that
    # still passes one is told which argument is unknown
    with pytest.raises(TypeError, match="lanes"):
        _toy(lanes=smc_law)


def test_load_gains_file(tmp_path, only_builtins):
    f = tmp_path / "g.json"
    f.write_text(json.dumps({"controller": "smc_irc", "gains": {"wn": 90.0, "zeta": 2.0}}))
    assert load_gains_file(f) == IRCGains(wn=90.0, zeta=2.0)
    assert make_gains("smc_irc", f) == IRCGains(wn=90.0, zeta=2.0)
    # a tuning result names its controller in its settings; keys no controller knows are ignored
    f.write_text(json.dumps({"settings": {"controller": "stsmc"}, "gains": {"k1": 4.0}, "value": 1.0}))
    assert load_gains_file(f) == STSMCGains(k1=4.0)
    # a plain dict needs the controller from the caller
    f.write_text(json.dumps({"K": 2.0}))
    assert load_gains_file(f, "smc") == SMCGains(K=2.0)
    with pytest.raises(ValueError, match="does not say which controller"):
        load_gains_file(f)
    f.write_text(json.dumps({"controller": "smc", "gains": {"K": 2.0}}))
    with pytest.raises(ValueError, match="is for controller smc, not stsmc"):
        load_gains_file(f, "stsmc")


@pytest.mark.parametrize("text, needle", [
    ("[1, 2, 3]", "must hold a JSON object, got list"),
    ('"smc"', "must hold a JSON object, got str"),
    ('{"controller": "smc", "gains": [5.0, 6.5, 5.0]}', "'gains' must be an object, got list"),
    ("{not json", "is not valid JSON"),
])
def test_load_gains_file_refuses_what_is_not_a_gains_object(tmp_path, text, needle):
    f = tmp_path / "g.json"
    f.write_text(text)
    with pytest.raises(ValueError, match=needle):
        load_gains_file(f, "smc")


def test_missing_gains_file_is_refused(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_gains_file(tmp_path / "none.json", "smc")
