"""Every option of every command explains itself: a help line that states its default (and unit)."""

from __future__ import annotations

import argparse
import importlib

import pytest

from exo_gym.cli import COMMANDS, _Parser


def _parser(name: str) -> argparse.ArgumentParser:
    module = importlib.import_module(COMMANDS[name][0])
    p = _Parser(prog=f"exo-gym {name}")
    module.add_arguments(name, p)
    return p


def _options(p: argparse.ArgumentParser):
    for a in p._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        yield a


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_option_has_help_with_its_default(name):
    missing = []
    for a in _options(_parser(name)):
        flag = "/".join(a.option_strings) or a.dest
        text = (a.help or "").strip()
        if not text or text == argparse.SUPPRESS:
            missing.append(f"{flag}: no help")
            continue
        is_switch = isinstance(a, (argparse._StoreTrueAction, argparse._StoreFalseAction,
                                   argparse._AppendConstAction, argparse._CountAction))
        if is_switch or a.required or not a.option_strings:
            continue
        if "default" not in text.lower():
            missing.append(f"{flag}: help does not state the default ({text!r})")
    assert not missing, f"exo-gym {name}:\n  " + "\n  ".join(missing)


@pytest.mark.parametrize("name", list(COMMANDS))
def test_help_runs_and_exits_0(name, capsys):
    from exo_gym.cli import main

    with pytest.raises(SystemExit) as exc:
        main([name, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: exo-gym {name}")
