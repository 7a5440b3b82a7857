"""Pinned numerics: importing dgbench pins the libraries' code paths, a run records them, and
trials of other numerics are never resumed into a run."""

import json
import subprocess
import sys

import pytest

from dgbench.numerics import BLAS_CORE, PINNED, pinnable
from dgbench.plugins import prepare_agent
from dgbench.results.store import run_path_for
from dgbench.runner import LocalPool, RunSpec, run

needs_pin = pytest.mark.skipif(not pinnable(), reason="the pin applies to x86-64 with AVX2 + FMA only")


def _python(code: str, **env: str) -> dict:
    """`code` (which prints JSON) in a fresh interpreter whose environment has none of the pinned variables."""
    import os

    clean = {k: v for k, v in os.environ.items() if k not in PINNED} | env
    out = subprocess.run([sys.executable, "-c", code], env=clean, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


REPORT = ("import json, os, dgbench; from dgbench import numerics; import numpy; "
          "print(json.dumps({'env': {k: os.environ.get(k) for k in numerics.PINNED}, 'core': numerics.blas_core(), "
          "'problems': numerics.check(), 'fingerprint': numerics.fingerprint()}))")


@needs_pin
def test_importing_dgbench_pins_blas_numpy_mkl_and_aten_before_numpy_loads():
    got = _python(REPORT)
    assert got["env"] == PINNED
    assert got["core"] == BLAS_CORE
    assert got["problems"] == []
    assert " pinned blas-Haswell glibc-" in got["fingerprint"]


@needs_pin
def test_a_variable_set_otherwise_is_kept_and_named():
    got = _python(REPORT, OPENBLAS_CORETYPE="Sandybridge")
    assert got["core"] == "Sandybridge"
    assert any("OPENBLAS_CORETYPE='Sandybridge'" in p for p in got["problems"])
    assert " unpinned blas-Sandybridge " in got["fingerprint"]


def _spec():
    return RunSpec("blocks_3_6", prepare_agent("fixed", {"look_ahead": 2.0, "time_budget": 0.2}, check=False))


def test_a_run_records_its_numerics_and_refuses_to_resume_trials_of_others(tmp_path):
    from dgbench.numerics import fingerprint

    store = run(_spec(), 1, str(tmp_path), LocalPool(1))
    meta_path = run_path_for(store.trials_path)
    meta = json.loads(meta_path.read_text())
    assert meta["numerics"] == fingerprint()
    meta["numerics"] = ""  # as in a run made before numerics were recorded
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(RuntimeError, match="other numerics"):
        run(_spec(), 2, str(tmp_path), LocalPool(1))


def test_a_worker_with_other_numerics_does_not_start(tmp_path):
    from dataclasses import replace

    from dgbench.runner import WorkerStartError

    with pytest.raises(WorkerStartError, match="numerics"):
        run(replace(_spec(), numerics="x86_64 pinned blas-Elsewhere"), 1, str(tmp_path), LocalPool(1))
