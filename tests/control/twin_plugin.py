"""A controller plug-in for the tests: classical SMC's law, gains and bounds under the name
``twin_smc``, without C code.

Its episodes must be the built-in ``smc``'s bit for bit (the same compiled law, the same
gains), so a test that runs it through a command or a backend checks that the plug-in's
controller ran, and ran as it does here, by comparing with ``smc``; and its missing C code is
what ``exo-gym export`` must refuse.  The ``check`` hook calls a cached numba function of this
file, so that a plug-in run leaves a numba cache entry beside it (see
``tests/control/test_plugins.py``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from numba import njit

from exo_gym.control import register_controller
from exo_gym.control.smc import SPEC as SMC
from exo_gym.control.smc import SMCGains

NAME = "twin_smc"
SCALE = 2.0            # a global the cached function reads: numba resolves it through the module


@njit(cache=True)
def doubled(x):
    return SCALE * x


@dataclass(frozen=True)
class TwinGains(SMCGains):
    """Classical SMC's gains, for ``twin_smc``."""

    controller = NAME


def _check(gains, ts, method) -> None:
    if doubled(ts) <= 0.0:        # never: compiles (and caches) doubled on the first check
        raise ValueError("ts must be > 0")


SPEC = register_controller(dataclasses.replace(
    SMC, name=NAME, label="Twin SMC", colour="tab:olive", gains=TwinGains, c_code=None, check=_check,
    description="classical SMC under another name (a test plug-in)"), replace=True)

if __name__ == "__main__":      # run as a script: the same cached function, as module __main__
    print("doubled", doubled(1.5))
