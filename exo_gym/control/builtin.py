"""Registers the package's own controllers, in the order reports list them.

The paper's three first (:data:`exo_gym.control.registry.PAPER_CONTROLLERS`), then the
benchmark's alternatives: first-order low-pass SMC, SMC with integral resonant control of the
transmission, computed-torque PD (docs: "Which chattering reduction?").
"""

from exo_gym.control import ctc, irc, smc, smc_irc, smc_lpf, stsmc
from exo_gym.control.registry import register_controller

for _module in (smc, stsmc, smc_irc, smc_lpf, irc, ctc):
    register_controller(_module.SPEC)
