"""Gain sets: validation naming the gain, Table 3 defaults, and the (NGAIN, 3) kernel array."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exo_gym.control import IRCGains, SMCGains, STSMCGains, make_gains
from exo_gym.control.registry import get_controller
from exo_gym.fields import NGAIN

BAD_GAINS = [-1.0, 0.0, math.nan, math.inf, (1.0, 2.0), (1.0, -1.0, 1.0), (1.0, math.nan, 1.0), "fast",
             np.ones((3, 1))]


@pytest.mark.parametrize("cls", [SMCGains, STSMCGains, IRCGains])
@pytest.mark.parametrize("bad", BAD_GAINS, ids=repr)
def test_bad_gain_raises_naming_it(cls, bad):
    for name in cls().names():
        with pytest.raises(ValueError, match=rf"gain {name} must"):
            cls(**{name: bad})
        with pytest.raises(ValueError, match=rf"gain {name} must"):
            make_gains(cls.controller, {name: bad})


def test_gain_names_and_defaults():
    assert SMCGains.gain_names() == ("lam", "K", "phi")
    assert STSMCGains.gain_names() == ("lam", "k1", "k2")
    assert IRCGains.gain_names() == ("lam", "K", "phi", "wn", "zeta")
    t3 = {"lam": [60, 65, 50], "K": [5, 6.5, 5], "phi": [0.02] * 3, "k1": [10, 12.5, 10],
          "k2": [20, 30, 20], "wn": [60] * 3, "zeta": [3] * 3}
    for cls in (SMCGains, STSMCGains, IRCGains):
        g = cls()
        for name in g.names():
            np.testing.assert_array_equal(g.per_joint(name), t3[name])
        assert cls.from_array(g.to_array()) == g
        assert get_controller(cls.controller).gains is cls
    with pytest.raises(ValueError, match="unknown gain"):
        make_gains("smc", {"k1": 3.0})
    with pytest.raises(ValueError, match="unknown gain"):
        make_gains("stsmc", K=3.0)
    with pytest.raises(ValueError, match="controller must be"):
        make_gains("pid")


@pytest.mark.parametrize("cls", [SMCGains, STSMCGains, IRCGains])
def test_gain_array_rows_are_the_controllers_own_order(cls):
    names = cls.gain_names()
    values = {n: (i + 1.0, i + 1.5, i + 2.0) for i, n in enumerate(names)}
    arr = cls(**values).to_array()
    assert arr.shape == (NGAIN, 3)
    for i, n in enumerate(names):
        assert cls.row(n) == i
        np.testing.assert_array_equal(arr[i], values[n])
    np.testing.assert_array_equal(arr[len(names):], 1.0)     # unused rows
    foreign = "k1" if cls is IRCGains else "zeta"    # a gain of another controller
    with pytest.raises(ValueError, match=f"unknown gain '{foreign}'"):
        cls.row(foreign)


def test_replace_and_overrides():
    g = make_gains("smc_irc", {"wn": 90.0}, zeta=2.0, K=None)   # None overrides are ignored
    assert g == IRCGains(wn=90.0, zeta=2.0)
    assert g.replace(lam=(1.0, 2.0, 3.0)).lam == (1.0, 2.0, 3.0)
    with pytest.raises(ValueError, match="unknown gain"):
        g.replace(k1=1.0)
    with pytest.raises(ValueError, match="not smc"):
        make_gains("smc", STSMCGains())
    assert g.to_dict() == {"lam": [60.0, 65.0, 50.0], "K": [5.0, 6.5, 5.0], "phi": 0.02, "wn": 90.0,
                           "zeta": 2.0}
