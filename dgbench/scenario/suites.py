"""Where the frozen scenario files live, and loading a setup's suite by name."""

from __future__ import annotations

import os
from pathlib import Path

from .format import Scenario, ScenarioError, load
from .format import read_header as format_header
from .setups import SETUPS


def scenarios_dir() -> Path:
    """Where the frozen suites are read from (``--scenarios`` overrides it per command):

    `$DGBENCH_SCENARIOS`, else the installed package's ``dgbench/suites/`` (a wheel carries them
    there), else the repository's ``scenarios/`` beside the source tree (a checkout, an editable
    install). There is no fall-back to the working folder: which suite a run reads must not
    depend on where it was started.
    """
    env = os.environ.get("DGBENCH_SCENARIOS")
    if env:
        return Path(env)
    package = Path(__file__).resolve().parents[1]
    installed = package / "suites"
    if installed.is_dir():
        return installed
    return package.parent / "scenarios"


def setup_path(setup: str, directory: Path | None = None) -> Path:
    """`<setup>.json.gz`, the frozen suites' form; a folder holding only `<setup>.json` is read too."""
    d = Path(directory or scenarios_dir())
    plain = d / f"{setup}.json"
    gz = d / f"{setup}.json.gz"
    return plain if plain.exists() and not gz.exists() else gz


def read_header(setup: str, directory: Path | None = None) -> dict:
    """The setup's file header (setup, generator, checksum) without parsing its trials."""
    return format_header(setup_path(setup, directory))


def load_file(path: Path) -> Scenario:
    """A scenario file, validated against the limits of the setup it names."""
    return load(path, known=SETUPS)


def load_setup(setup: str, directory: Path | None = None) -> Scenario:
    """The validated suite of a setup; unknown names and missing files get a clear error."""
    if setup not in SETUPS:
        raise ScenarioError(setup_path(setup, directory), f"unknown setup {setup!r}; known: {', '.join(SETUPS)}", field="setup")
    path = setup_path(setup, directory)
    s = load(path, ranges=SETUPS[setup])
    if s.setup != setup:
        raise ScenarioError(path, f"file holds setup {s.setup!r}, expected {setup!r}", field="setup")
    return s
