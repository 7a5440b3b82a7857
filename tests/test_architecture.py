"""The house's boundaries, checked by machine: import contracts, no import loops, a run that loads
nothing of the lab, a clean ruff."""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _tool(name: str) -> str:
    beside = Path(sys.executable).parent / name  # the script pip installed with this interpreter
    found = str(beside) if beside.exists() else shutil.which(name)
    assert found, f"{name} is not installed: pip install -e '.[test]'"
    return found


def test_the_import_contracts_of_pyproject_hold():
    done = subprocess.run([_tool("lint-imports")], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    assert "0 broken" in done.stdout


def _loops(imports: dict[str, set[str]]) -> list[list[str]]:
    """The import loops of a graph (module -> modules it imports): its strongly connected
    components of more than one module."""
    import networkx as nx

    g = nx.DiGraph([(a, b) for a, bs in imports.items() for b in bs])
    return sorted(sorted(c) for c in nx.strongly_connected_components(g) if len(c) > 1)


def test_no_module_imports_itself_through_others():
    """grimp (import-linter's engine) reads every import, lazy ones inside functions too."""
    import grimp

    assert _loops({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]  # the check sees a loop
    graph = grimp.build_graph("dgbench", "dgbench_agents", cache_dir=None)
    imports = {m: graph.find_modules_directly_imported_by(m) for m in graph.modules}
    assert len(imports) > 50  # the graph saw the packages
    loops = _loops(imports)
    assert loops == [], f"import loops: {loops}"


def test_a_run_loads_nothing_of_the_lab(tmp_path):
    """`dgbench run` imports no calibration and no benchmark, in its own process or its workers'
    (every process reports its imports: PYTHONPROFILEIMPORTTIME is inherited)."""
    env = {**os.environ, "PYTHONPROFILEIMPORTTIME": "1"}
    done = subprocess.run([sys.executable, "-m", "dgbench.cli", "run", "--agent", "fixed", "--param", "look_ahead=2",
                           "--param", "time_budget=1", "--setup", "blocks_3_6", "--trials", "1", "--workers", "1",
                           "--out", str(tmp_path / "results")], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    loaded = set(re.findall(r"^import time:\s+\d+ \|\s+\d+ \| *([\w.]+)$", done.stderr, re.M))
    assert {"dgbench.cli.run", "dgbench.runner", "dgbench.pipeline.episode"} <= loaded  # the parent's and the worker's
    lab = {m for m in loaded if m == "dgbench.calibration" or m.startswith("dgbench.calibration.")}
    lab |= loaded & {f.stem for f in (REPO / "benchmarks").glob("*.py")}
    assert not lab, f"dgbench run imported the lab: {sorted(lab)}"


def test_ruff_finds_nothing():
    done = subprocess.run([sys.executable, "-m", "ruff", "check", "dgbench", "agents", "tests", "benchmarks", "examples"],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
