"""The `dgbench` command group, its consoles and its one way to fail (every command module adds to it)."""

from __future__ import annotations

import os
import sys

import click
from rich.console import Console

from .. import __version__


def _console(stderr: bool = False) -> Console:
    """Rich's console; piped into a file or a log it would assume 80 columns and squeeze the
    score tables, so it gets 160 there unless COLUMNS says otherwise."""
    c = Console(stderr=stderr)
    if not c.is_terminal and "COLUMNS" not in os.environ:
        c = Console(stderr=stderr, width=160)
    return c


console = _console()
err_console = _console(stderr=True)


def _fail(message: str, code: int = 2):
    from rich.markup import escape

    err_console.print(f"[bold red]error:[/] {escape(str(message))}")  # a message's [brackets] are text
    sys.exit(code)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="dgbench")
def main() -> None:
    """dgbench: a benchmark for dynamic grasping meta-controllers (UR5 + Robotiq 2F-85, PyBullet)."""
