"""The `dgbench` command line: thin click commands over the library, rich output, one module per
command group (each adds its commands to the group of `app`)."""

from . import results, run, scenarios, sweep, train, tune  # noqa: F401  (they register their commands)
from .app import main

__all__ = ["main"]
