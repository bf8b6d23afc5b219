"""exo-gym: a 3-DOF lower-limb exoskeleton under sliding-mode control, as a
fast simulator and the Gymnasium environment ``ExoLeg-v0``."""

from .controllers import IRCGains, SMCGains, STSMCGains, make_gains, table3
from .envs import register_envs as _register_envs
from .model import LegModel, LegParams
from .reference import FourierGait, SineReference, TabulatedReference
from .scenario import PRESETS, Scenario, get_scenario
from .simulate import SimConfig, SimResult, simulate, simulate_batch

_register_envs()   # `import exo_gym` registers ExoLeg-v0 with Gymnasium

__version__ = "0.1.0"

__all__ = ["LegParams", "LegModel", "SMCGains", "STSMCGains", "IRCGains", "make_gains", "table3",
           "FourierGait", "SineReference", "TabulatedReference", "Scenario", "PRESETS",
           "get_scenario", "SimConfig", "SimResult", "simulate", "simulate_batch"]
