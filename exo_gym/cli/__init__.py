"""Command line: ``exo-gym COMMAND [options]``.

Each command lives in its own module, imported only when it runs (so that
``exo-gym simulate`` does not pay for importing torch).  A command module
defines ``add_arguments(name, parser)`` and ``run(name, args) -> int``.
``exo-gym --plugin FILE.py COMMAND ...`` (repeatable, also accepted after the command) runs
each file, which registers controllers, before the command's options are built, so that every
``--controller`` accepts the plug-in's names and ``--help`` lists them; installed plug-ins (the
entry-point group ``exo_gym.controllers``) load when the registry is first asked
(:mod:`exo_gym.control.plugins`).
Bad options, invalid values and unusable files print one line and exit with status 2;
Ctrl-C exits with 130; a stopped command removes the output folder it created and left empty
(:func:`exo_gym.runfiles.output_folders`).  No input a user types or a file a user passes shows a Python
traceback (``EXO_GYM_DEBUG=1`` shows one for an internal error).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

COMMANDS = {
    "simulate": ("exo_gym.cli.core", "simulate one episode and print its metrics"),
    "compare": ("exo_gym.cli.core", "the paper's comparison: Tables 5 and 6, Figures 5-12"),
    "bench": ("exo_gym.cli.bench", "speed of the kernel, the batch path, the env and the tuner"),
    "convergence": ("exo_gym.cli.core", "RK4 substep convergence study"),
    "robustness": ("exo_gym.cli.robustness", "Monte Carlo robustness report over a scenario"),
    "tune": ("tuning.cli", "tune gains with scipy (differential evolution, grid, local)"),
    "pareto": ("tuning.cli", "CI-RMSE Pareto fronts by the epsilon-constraint method"),
    "benchmark": ("tuning.benchmark_cli", "chattering-reduction benchmark: every controller tuned alike, "
                  "ranked on held-out seeds"),
    "train": ("agents.cli", "train a PPO gain tuner (stable-baselines3)"),
    "evaluate": ("agents.cli", "evaluate a trained policy against fixed gains"),
    "sweep": ("agents.sweep", "PPO sweeps: train as Ray Tune trials (ASHA or PBT), ranked on held-out seeds"),
    "export": ("exo_gym.cli.export", "a controller as dependency-free C, a trained policy as ONNX"),
}


class UsageError(Exception):
    """A bad option or value: reported as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, no usage block
        raise UsageError(message)


_PLUGIN_HELP = ("Python file that registers controllers (its code runs before the command; repeatable; "
                "also accepted before COMMAND) (default: none)")


def _top_help() -> str:
    lines = ["usage: exo-gym [--plugin FILE.py ...] COMMAND [options]", "", "commands:"]
    lines += [f"  {name:<12} {helptext}" for name, (_, helptext) in COMMANDS.items()]
    lines += ["", "options:", "  --plugin FILE.py  Python file that registers controllers (its code runs; "
              "repeatable)", "", "exo-gym COMMAND --help shows a command's options."]
    return "\n".join(lines)


def _global_plugins(argv: list[str]) -> tuple[list[str], list[str]]:
    """The ``--plugin`` files given before the command, and the rest of ``argv``."""
    plugins: list[str] = []
    i = 0
    while i < len(argv) and (argv[i] == "--plugin" or argv[i].startswith("--plugin=")):
        if argv[i] == "--plugin":
            if i + 1 == len(argv) or argv[i + 1].startswith("-"):
                raise UsageError("argument --plugin: expected one argument")
            plugins.append(argv[i + 1])
            i += 2
        else:
            plugins.append(argv[i].split("=", 1)[1])
            i += 1
    return plugins, argv[i:]


def _command_plugins(argv: list[str]) -> list[str]:
    """The ``--plugin`` files given after the command (parsed before the command's parser exists,
    whose ``--controller`` choices depend on them)."""
    for a in argv:
        opt = a.split("=", 1)[0]
        if len(opt) >= 4 and opt != "--plugin" and "--plugin".startswith(opt):
            raise UsageError(f"argument --plugin: give the option in full, not {opt}")
    pre = _Parser(add_help=False, allow_abbrev=False)
    pre.add_argument("--plugin", action="append", default=[])
    return pre.parse_known_args(argv)[0].plugin


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        plugins, argv = _global_plugins(argv)
    except UsageError as exc:
        print(f"exo-gym: error: {exc}", file=sys.stderr)
        return 2
    if not argv or argv[0] not in COMMANDS:
        return _no_command(argv, plugins)
    name = argv[0]
    module_name, helptext = COMMANDS[name]
    try:
        after = _command_plugins(argv[1:])
        plugins += after
        _load_plugins(plugins)
        module = importlib.import_module(module_name)
        parser = _Parser(prog=f"exo-gym {name}", description=helptext)
        module.add_arguments(name, parser)
        parser.add_argument("--plugin", action="append", default=[], metavar="FILE.py", help=_PLUGIN_HELP)
        parser.add_argument("--no-limits", action="store_true",
                            help="lift the documented size limits (docs: Safety and limits)")
        args = parser.parse_args(argv[1:])
        if args.plugin != after:    # an abbreviation _command_plugins missed: read too late to load
            raise UsageError("argument --plugin: give the option in full")
        args.plugin = plugins       # both places, in load order (commands print them in re-runs)
        if hasattr(args, "address"):     # a Ray cluster to join: checked before any folder is made
            from exo_gym.cli.options import check_backend_args

            check_backend_args(args)
        if args.no_limits:
            from exo_gym.sim import limits

            limits.set_enabled(False)
        from exo_gym.progress import wall_time
        from exo_gym.runfiles import output_folders

        try:
            # a stopped command removes the output folders it made and left empty; on a terminal
            # a finished one ends with its wall time
            with output_folders(), wall_time(f"exo-gym {name}"):
                return int(module.run(name, args) or 0)
        except Exception as exc:
            cause = _task_cause(exc)
            if cause is None:
                raise
            raise cause from exc     # reported below as the task's own error, as if it ran here
    except KeyboardInterrupt:
        print(f"exo-gym {name}: interrupted", file=sys.stderr)
        return 130
    except ModuleNotFoundError as exc:
        print(f"exo-gym {name}: error: missing dependency {exc.name!r} "
              "(install the extras: pip install 'exo-gym[rl]')", file=sys.stderr)
        return 2
    except (UsageError, ValueError) as exc:
        _error(name, _first_line(exc))
        return 2
    except OSError as exc:           # a file that cannot be read or written
        where = f" {exc.filename}" if exc.filename else ""
        _error(name, f"{exc.strerror or _first_line(exc)}:{where}" if where else
               (exc.strerror or _first_line(exc)))
        return 2
    except Exception as exc:         # a bug: still one line, the traceback on request
        if os.environ.get("EXO_GYM_DEBUG"):
            raise
        _error(name, f"internal error ({type(exc).__name__}: {_first_line(exc)}); "
                     "set EXO_GYM_DEBUG=1 for the traceback and please report it")
        return 1


def _no_command(argv: list[str], plugins: list[str]) -> int:
    """The top-level help (with the plug-ins' controllers loaded), the version, or an unknown
    command."""
    if argv and argv[0] in ("-V", "--version"):
        from exo_gym import __version__

        print(f"exo-gym {__version__}")
        return 0
    if argv and argv[0] not in ("-h", "--help"):
        print(f"exo-gym: error: unknown command {argv[0]!r} (choose from {', '.join(COMMANDS)})",
              file=sys.stderr)
        return 2
    try:
        _load_plugins(plugins)          # a bad file is refused, not silently skipped
    except ValueError as exc:
        print(f"exo-gym: error: {_first_line(exc)}", file=sys.stderr)
        return 2
    print(_top_help())
    return 0


def _load_plugins(files: list[str]) -> None:
    """Run the plug-in files, then the installed plug-ins (a broken one is refused here, before
    any command starts)."""
    from exo_gym.control import plugins

    plugins.load_files(files)
    plugins.discover()


def _task_cause(exc: BaseException) -> BaseException | None:
    """The exception a Ray task raised, if ``exc`` is Ray's wrapper of it (``RayTaskError``, whose
    message starts ``ray::TASK() (pid=..., ip=...)``), unwrapped through nested tasks; else None.
    Told by its class's name, so that this imports no Ray."""
    cause = None
    while any(c.__name__ == "RayTaskError" for c in type(exc).__mro__):
        inner = getattr(exc, "cause", None)
        if not isinstance(inner, Exception):
            break
        cause = exc = inner
    return cause


def _first_line(exc: BaseException) -> str:
    from exo_gym.io import first_line

    return first_line(exc)


def _error(name: str, message: str) -> None:
    print(f"exo-gym {name}: error: {message}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
