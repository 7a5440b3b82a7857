"""A plain install runs and scores agents: torch, gymnasium, stable-baselines3 and SMAC3 are the
``[learning]`` and ``[tuning]`` extras, and nothing on the run or score path imports them."""

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
EXTRAS = ("torch", "gymnasium", "stable_baselines3", "smac")

# A sitecustomize on PYTHONPATH runs in this process and in every worker it spawns.
BLOCKER = f'''
import sys

class _Absent:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {EXTRAS!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}} (an extra, absent here)", name=name)

sys.meta_path.insert(0, _Absent())
'''


def _dgbench(args, tmp_path):
    site = tmp_path / "site"
    site.mkdir(exist_ok=True)
    (site / "sitecustomize.py").write_text(BLOCKER)
    env = {"PYTHONPATH": f"{site}:{REPO}", "PATH": "/usr/bin:/bin"}
    return subprocess.run([sys.executable, "-m", "dgbench.cli", *args], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=600)


def test_run_and_score_work_without_the_extras(tmp_path):
    probe = _dgbench(["--version"], tmp_path)
    assert probe.returncode == 0, probe.stderr
    out = tmp_path / "results"
    done = _dgbench(["run", "--agent", "fixed", "--param", "look_ahead=2", "--param", "time_budget=0.2",
                     "--setup", "blocks_3_6", "--trials", "1", "--workers", "1", "--out", str(out)], tmp_path)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert "errors 0" in done.stdout or "error" not in done.stdout.lower()
    scored = _dgbench(["score", "--results", str(out), "--leaderboard", str(tmp_path / "LEADERBOARD.md"), "--no-plot"],
                      tmp_path)
    assert scored.returncode == 0, scored.stdout[-2000:] + scored.stderr[-2000:]
    assert (tmp_path / "LEADERBOARD.md").exists()
    listed = _dgbench(["list-agents"], tmp_path)
    assert listed.returncode == 0, listed.stderr
    assert "grid_search" in listed.stdout


def test_the_meta_controllers_say_which_extra_they_need(tmp_path):
    done = _dgbench(["run", "--agent", "mc_tl", "--setup", "blocks_3_6", "--trials", "1", "--out", str(tmp_path / "r")],
                    tmp_path)
    assert done.returncode != 0
    assert "dgbench[learning]" in done.stdout + done.stderr


def _build(tmp_path, *args) -> Path:
    out = tmp_path / "dist"
    done = subprocess.run([sys.executable, "-m", "build", "--no-isolation", "--outdir", str(out), *args, str(REPO)],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return out


def _wheel_files(dist: Path) -> set[str]:
    import zipfile

    (wheel,) = dist.glob("dgbench-*.whl")
    with zipfile.ZipFile(wheel) as z:
        return {n for n in z.namelist() if ".dist-info/" not in n}


def test_the_wheel_holds_every_module_the_data_and_the_suites(tmp_path):
    """Every module under dgbench/ and agents/ (as dgbench_agents), every shipped data file and
    every frozen suite (into dgbench/suites/): a forgotten subpackage fails here, not at a user's
    import. The sdist builds the same wheel as the source tree."""
    from test_repository import tracked as _tracked

    from_sdist = _wheel_files(_build(tmp_path / "a"))  # `build` makes the sdist, then the wheel from it
    expected = {f for f in _tracked("dgbench") if f.endswith(".py") or f.startswith("dgbench/data/")}
    expected |= {"dgbench_agents/" + f.removeprefix("agents/") for f in _tracked("agents") if f.endswith(".py")}
    expected |= {"dgbench/suites/" + Path(f).name for f in _tracked("scenarios") if f.endswith(".json.gz")}
    assert len([f for f in expected if f.startswith("dgbench/suites/")]) >= 4
    assert "dgbench/isolation/host.py" in expected
    missing, extra = expected - from_sdist, from_sdist - expected
    assert not missing, f"not in the wheel: {sorted(missing)}"
    assert not extra, f"in the wheel but not tracked in the repository: {sorted(extra)}"
    from_tree = _wheel_files(_build(tmp_path / "b", "--wheel"))
    assert from_tree == from_sdist, f"the sdist's wheel differs from the tree's: {sorted(from_tree ^ from_sdist)}"
