"""The top-level command imports a subcommand's module only when that command is used (issue
15): ``armsm --help`` lists every command from ``cli.main.COMMANDS`` without importing one, and
those summaries are the commands' own."""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import click
from click.testing import CliRunner

from cli.main import COMMANDS, LazyGroup, cli

ROOT = Path(__file__).resolve().parents[1]

#: runs armsm in a fresh interpreter and prints which command modules it imported
PROBE = r"""
import sys
from click.testing import CliRunner
import cli.main
result = CliRunner().invoke(cli.main.cli, sys.argv[1:])
mods = sorted(m for m in sys.modules if m.startswith("cli.") and m not in ("cli.main",))
print(result.exit_code, ",".join(mods))
"""


def modules_after(*args: str) -> tuple[int, set[str]]:
    done = subprocess.run([sys.executable, "-c", PROBE, *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=60, check=True)
    code, _, mods = done.stdout.strip().rpartition("\n")[-1].partition(" ")
    return int(code), set(filter(None, mods.split(",")))


def test_each_summary_is_the_commands_own():
    for name, (target, summary) in COMMANDS.items():
        module_name, attr = target.split(":")
        command = getattr(importlib.import_module(module_name), attr)
        assert command.name == name, (name, command.name)
        assert command.get_short_help_str(limit=10**6) == summary, name


def test_help_lists_every_command_without_importing_one():
    code, mods = modules_after("--help")
    assert code == 0 and mods == set()


def test_a_command_imports_its_own_module_only():
    code, mods = modules_after("arm", "--hal", "fake://", "pose")
    assert code == 0
    assert "cli.arm" in mods
    assert not mods & {m.split(":")[0] for n, (m, _) in COMMANDS.items() if n != "arm"}


def test_help_lists_the_same_commands_with_the_same_summaries_as_click_does():
    """The listing drawn from the table is the listing click's own ``Group.format_commands``
    draws from the imported commands (a fresh group: none imported before)."""
    group = LazyGroup("armsm")

    def listing(format_commands) -> str:
        formatter = click.HelpFormatter(width=100)
        format_commands(click.Context(group, info_name="armsm"), formatter)
        return formatter.getvalue()

    lazy = listing(group.format_commands)
    assert group.commands == {}  # nothing was imported for it
    for name in COMMANDS:
        group.get_command(None, name)
    assert lazy == listing(lambda ctx, f: click.Group.format_commands(group, ctx, f))
    assert all(f"  {name} " in lazy for name in COMMANDS)


def test_an_unknown_command_is_a_usage_error():
    result = CliRunner().invoke(cli, ["nosuch"])
    assert result.exit_code == 2 and "No such command 'nosuch'" in result.output


def test_subcommands_are_listed_for_completion():
    assert cli.list_commands(None) == sorted(COMMANDS)
