"""The Ray executor: the local executor's rows, and a run that resumes across the two."""

from __future__ import annotations

import pytest

from dgbench.plugins import prepare_agent
from dgbench.results.store import read_iterations, read_trials
from dgbench.runner import LocalPool, RunSpec, run

pytest.importorskip("ray", reason="the ray extra is not installed (pip install 'dgbench[ray]')")

SETUP = "blocks_3_6"
FAST = {"look_ahead": 2.0, "time_budget": 0.2}


def _rows(folder, label):
    path = folder / SETUP / f"{label}.parquet"
    return read_trials(path).to_pylist(), read_iterations(path).to_pylist()


def test_ray_gives_the_local_rows_and_resumes_a_local_run(tmp_path):
    import ray
    from click.testing import CliRunner

    from dgbench.cli import main

    spec = RunSpec(SETUP, prepare_agent("fixed", FAST))
    run(spec, 3, str(tmp_path / "local"), LocalPool(2))
    run(spec, 1, str(tmp_path / "mixed"), LocalPool(1))  # started locally, finished on Ray
    try:
        out = CliRunner().invoke(main, ["run", "--agent", "fixed", "--param", "look_ahead=2", "--param", "time_budget=0.2",
                                        "--setup", SETUP, "--trials", "3", "--executor", "ray", "--workers", "2",
                                        "--out", str(tmp_path / "mixed")])
    finally:
        ray.shutdown()
    assert out.exit_code == 0, out.output
    assert "Ray cluster (local instance)" in out.output and "episodes/s" in out.output
    assert _rows(tmp_path / "mixed", spec.agent_label) == _rows(tmp_path / "local", spec.agent_label)


def test_address_without_ray_is_refused(tmp_path):
    from click.testing import CliRunner

    from dgbench.cli import main

    out = CliRunner().invoke(main, ["run", "--agent", "random", "--setup", SETUP, "--trials", "1", "--address", "x:1",
                                    "--out", str(tmp_path)])
    assert out.exit_code != 0 and "--executor ray" in out.output
