"""Registers the package's own controllers, in the order reports list them."""

from exo_gym.control import smc, smc_irc, stsmc
from exo_gym.control.registry import register_controller

for _module in (smc, stsmc, smc_irc):
    register_controller(_module.SPEC)
