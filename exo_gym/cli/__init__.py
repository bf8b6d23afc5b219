"""Command line: ``exo-gym COMMAND [options]``.

Each command lives in its own module, imported only when it runs (so that
``exo-gym simulate`` does not pay for importing torch).  A command module
defines ``add_arguments(name, parser)`` and ``run(name, args) -> int``.
Bad options and invalid values print one line and exit with status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = {
    "simulate": ("exo_gym.cli.core", "simulate one episode and print its metrics"),
    "compare": ("exo_gym.cli.core", "the paper's comparison: Tables 5 and 6, Figures 5-12"),
    "bench": ("exo_gym.cli.bench", "speed of the kernel, the batch path, the env and the tuner"),
    "convergence": ("exo_gym.cli.core", "RK4 substep convergence study"),
    "robustness": ("exo_gym.cli.robustness", "Monte Carlo robustness report over a scenario"),
    "tune": ("tuning.cli", "tune gains with scipy (differential evolution, grid, local)"),
    "pareto": ("tuning.cli", "CI-RMSE Pareto fronts by the epsilon-constraint method"),
    "train": ("agents.cli", "train a PPO gain tuner (stable-baselines3)"),
    "evaluate": ("agents.cli", "evaluate a trained policy against fixed gains"),
    "export": ("exo_gym.cli.export", "a controller as dependency-free C, a trained policy as ONNX"),
}


class UsageError(Exception):
    """A bad option or value: reported as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, no usage block
        raise UsageError(message)


def _top_help() -> str:
    lines = ["usage: exo-gym COMMAND [options]", "", "commands:"]
    lines += [f"  {name:<12} {helptext}" for name, (_, helptext) in COMMANDS.items()]
    lines += ["", "exo-gym COMMAND --help shows a command's options."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_top_help())
        return 0
    if argv[0] in ("-V", "--version"):
        from exo_gym import __version__

        print(f"exo-gym {__version__}")
        return 0
    name = argv[0]
    if name not in COMMANDS:
        print(f"exo-gym: error: unknown command {name!r} (choose from {', '.join(COMMANDS)})",
              file=sys.stderr)
        return 2
    module_name, helptext = COMMANDS[name]
    try:
        module = importlib.import_module(module_name)
        parser = _Parser(prog=f"exo-gym {name}", description=helptext)
        module.add_arguments(name, parser)
        args = parser.parse_args(argv[1:])
        return int(module.run(name, args) or 0)
    except (UsageError, ValueError, FileNotFoundError) as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"exo-gym {name}: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"exo-gym {name}: interrupted", file=sys.stderr)
        return 130
    except ModuleNotFoundError as exc:
        print(f"exo-gym {name}: error: missing dependency {exc.name!r} "
              "(install the extras: pip install 'exo-gym[rl]')", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
