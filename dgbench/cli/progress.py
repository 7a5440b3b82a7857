"""The progress bar of every long command: what runs, the bar, done of total, a line of news, time spent and left."""

from __future__ import annotations

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from .app import console


def progress_bar(width: int = 0, info: bool = True) -> Progress:
    """A rich `Progress` on the commands' console. ``width`` right-aligns the tasks' descriptions
    in that many characters (0: as they come); with ``info``, each task carries an ``info`` field
    (``add_task(..., info="")``, then ``update(task, info=...)``) shown after the count."""
    description = f"{{task.description:>{width}}}" if width else "{task.description}"
    columns = [TextColumn(description), BarColumn(), MofNCompleteColumn()]
    if info:
        columns.append(TextColumn("{task.fields[info]}"))
    return Progress(*columns, TimeElapsedColumn(), TimeRemainingColumn(), console=console)
