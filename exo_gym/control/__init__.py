"""Controllers: one module per control law, and the registry every other part asks.

* :mod:`exo_gym.control.smc` - classical SMC with a boundary layer,
* :mod:`exo_gym.control.stsmc` - super-twisting SMC,
* :mod:`exo_gym.control.smc_irc` - SMC with the paper's second-order filter,
* :mod:`exo_gym.control.registry` - :class:`ControllerSpec`, :func:`register_controller`,
* :mod:`exo_gym.control.gainspace` - the map between gains and [-1, 1] coordinates.

A new controller is one module: see ``examples/custom_controller.py`` and the
docs page "Write your own controller".
"""

# the package's own controllers register first (exo_gym.control.builtin), so that every import of
# exo_gym.control.* finds them, and the registry itself imports no controller
from exo_gym.control import builtin  # noqa: F401  (isort: skip)
from exo_gym.control.common import sat, sign, smc_equivalent
from exo_gym.control.gains import Gains
from exo_gym.control.registry import (
    CONTROLLERS,
    METHODS,
    ControllerSpec,
    controller_names,
    get_controller,
    load_gains_file,
    make_gains,
    register_controller,
    table3,
)
from exo_gym.control.smc import SMCGains
from exo_gym.control.smc_irc import IRCGains, check_irc_stable, irc_matrices, irc_stable_mask
from exo_gym.control.stsmc import STSMCGains

IRC_METHODS = METHODS

__all__ = ["ControllerSpec", "register_controller", "get_controller", "controller_names", "CONTROLLERS",
           "Gains", "SMCGains", "STSMCGains", "IRCGains", "make_gains", "table3", "load_gains_file",
           "irc_matrices", "check_irc_stable", "irc_stable_mask", "IRC_METHODS", "METHODS",
           "sat", "sign", "smc_equivalent"]
