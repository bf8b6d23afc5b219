"""exo-gym: a 3-DOF lower-limb exoskeleton under sliding-mode control, as a
fast simulator and the Gymnasium environment ``ExoLeg-v0``."""

from exo_gym.control import (
    ControllerSpec,
    IRCGains,
    SMCGains,
    STSMCGains,
    controller_names,
    get_controller,
    make_gains,
    register_controller,
    table3,
)
from exo_gym.envs import register_envs as _register_envs
from exo_gym.physics.model import LegModel, LegParams
from exo_gym.physics.reference import FourierGait, SineReference, TabulatedReference, TimeSeriesReference
from exo_gym.sim.config import SimConfig, SimResult, simulate, simulate_batch
from exo_gym.sim.scenario import PRESETS, Scenario, get_scenario

_register_envs()   # `import exo_gym` registers ExoLeg-v0 with Gymnasium

__version__ = "0.1.0"

__all__ = ["ControllerSpec", "register_controller", "get_controller", "controller_names",
           "LegParams", "LegModel", "SMCGains", "STSMCGains", "IRCGains", "make_gains", "table3",
           "FourierGait", "SineReference", "TabulatedReference", "TimeSeriesReference", "Scenario", "PRESETS",
           "get_scenario", "SimConfig", "SimResult", "simulate", "simulate_batch"]
