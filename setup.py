"""The build's computed part; everything declarative is in pyproject.toml.

- Packages are found, not listed: every package under ``dgbench/`` ships, and ``agents/``
  ships as ``dgbench_agents`` (the built-in agents, registered as plugins).
- The frozen suites stay at the repository's top (``scenarios/``, where users look for them); the
  build copies them into the wheel's ``dgbench/suites/``, which `dgbench.scenario.suites` reads
  when dgbench runs installed. An editable install reads ``scenarios/`` in place.
"""

import shutil
from pathlib import Path

from setuptools import find_namespace_packages, setup
from setuptools.command.build_py import build_py

SUITES = Path("scenarios")
SUITES_IN_WHEEL = Path("dgbench", "suites")


class BuildWithSuites(build_py):
    def run(self):
        if not self.editable_mode and Path(self.build_lib).is_dir():
            shutil.rmtree(self.build_lib)  # a module deleted from the tree must not ship from a stale build/lib
        super().run()
        if self.editable_mode:
            return
        suites = sorted(SUITES.glob("*.json.gz"))
        if not suites:
            raise SystemExit(f"no frozen suites in {SUITES.resolve()}: the wheel would have nothing to run")
        target = Path(self.build_lib) / SUITES_IN_WHEEL
        target.mkdir(parents=True, exist_ok=True)
        for f in suites:
            shutil.copy2(f, target / f.name)


setup(
    # Folders without __init__.py count too (dgbench/data/...: the shipped grasps, predictor, tuned pairs, checkpoints).
    packages=find_namespace_packages(include=["dgbench", "dgbench.*"], exclude=["*__pycache__*"]) + ["dgbench_agents"],
    package_dir={"dgbench_agents": "agents"},
    package_data={"": ["*.json", "*.npz", "*.zip"]},
    cmdclass={"build_py": BuildWithSuites},
)
