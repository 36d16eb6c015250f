"""The command table: every command module listed once with its help, and a lazy top level."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import subprocess
import sys

import pytest

from mavstealth.cli import commands
from mavstealth.cli.commands import COMMANDS
from mavstealth.cli.main import build_parser


def test_the_table_lists_exactly_the_command_modules():
    modules = {m.name for m in pkgutil.iter_modules(commands.__path__)}
    assert set(COMMANDS) == modules


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_each_command_registers_itself_with_the_tables_help(name):
    sub = argparse.ArgumentParser().add_subparsers()
    importlib.import_module(f"mavstealth.cli.commands.{name}").register(sub)
    [action] = sub._choices_actions
    assert (action.dest, action.help) == (name, COMMANDS[name])


def test_help_lists_every_command_in_the_tables_order(capsys):
    with pytest.raises(SystemExit) as exit_:
        build_parser(["--help"]).parse_args(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    positions = [out.index(f"\n    {name}") for name in COMMANDS]
    assert positions == sorted(positions)


def test_top_level_help_and_version_import_no_command():
    code = ("import sys; from mavstealth.cli.main import main\n"
            "for argv in (['--help'], ['--version']):\n"
            "    try: main(argv)\n"
            "    except SystemExit: pass\n"
            "heavy = sorted(m for m in ('numpy', 'scipy', 'pymavlink', 'matplotlib', 'mcap', 'rich') if m in sys.modules)\n"
            "loaded = sorted(m for m in sys.modules if m.startswith('mavstealth.cli.commands.'))\n"
            "print('heavy', heavy, 'commands', loaded, file=sys.stderr)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert "heavy [] commands []" in proc.stderr, proc.stderr


def test_only_the_chosen_command_is_registered_in_full():
    parser = build_parser(["detect", "--help"])
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    full = {name for name, p in sub.choices.items() if p.add_help}
    assert full == {"detect"}
