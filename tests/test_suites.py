"""The frozen suites themselves: ranges, keep-out zones, start configurations, regeneration.

The keep-out checks here are independent of the generator's conservative hull test: they
sample points inside every obstacle (respecting its true shape) and measure them against the
dense path with a KD-tree.
"""

import json
import math
from collections import Counter

import numpy as np
import pytest
from scipy.spatial import cKDTree

from dgbench.geometry import quat_to_matrix
from dgbench.scenario import format as scenario
from dgbench.scenario.generate import build_suites
from dgbench.scenario.objects import OBJECTS
from dgbench.scenario.setups import CONVEYOR_TOP, MAIN_SETUPS, SETUPS, SUITE_SEED, generate_trial
from dgbench.scenario.suites import load_setup, read_header, scenarios_dir, setup_path
from dgbench.scenario.trajectory import Trajectory
from dgbench.seeding import eval_seed
from dgbench.sim.clearance import RobotClearance

# The paper's Appendix table, written out again on purpose (not imported from the code).
PAPER = {
    "linear": dict(r=(0.35, 0.65), l=1.0, v=(0.02, 0.06)),
    "sinusoidal": dict(r=(0.35, 0.65), l=1.0, v=(0.02, 0.06)),
    "rectangular": dict(r=(0.35, 0.65), l=1.0, v=(0.02, 0.06)),
    "circular": dict(r=(0.65, 0.9), l=1.5, v=(0.05, 0.10)),
}
ALL = list(SETUPS)


@pytest.fixture(scope="module")
def suites():
    return {name: load_setup(name) for name in ALL}


def _inside_points(o, spacing=0.01):
    """Points filling the obstacle's true volume, world frame."""
    sx, sy, sz = o.size
    axes = [np.linspace(-s / 2, s / 2, max(2, int(math.ceil(s / spacing)) + 1)) for s in (sx, sy, sz)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    if o.shape == "cylinder":
        g = g[np.hypot(g[:, 0], g[:, 1]) <= sx / 2 + 1e-9]
    elif o.shape == "trapezoid":
        frac = (g[:, 1] + sy / 2) / sy  # 0 at the narrow edge, 1 at the wide one
        half_w = (o.narrow_width + (sx - o.narrow_width) * frac) / 2
        g = g[np.abs(g[:, 0]) <= half_w + 1e-9]
    return np.asarray(o.position) + g @ quat_to_matrix(o.orientation).T


def _keep_out_violations(t):
    path = Trajectory(t.trajectory, CONVEYOR_TOP).points[::4, :2]  # 2 mm spacing
    tree = cKDTree(path)
    bad = []
    for k, o in enumerate(t.obstacles):
        radius = 0.5 * float(np.linalg.norm(o.size))
        if tree.query(o.position[:2])[0] - radius < 0.10 or np.hypot(*o.position[:2]) - radius < 0.15:
            pts = _inside_points(o)
            low = pts[pts[:, 2] < 0.30]
            if len(low) and tree.query(low[:, :2])[0].min() < 0.10 - 0.001:  # 1 mm: the path sampling
                bad.append((k, "corridor"))
            base = pts[(pts[:, 2] < 0.20) & (np.hypot(pts[:, 0], pts[:, 1]) < 0.15)]
            if len(base):
                bad.append((k, "base"))
    return bad


@pytest.mark.parametrize("setup", ALL)
def test_suite_shape(suites, setup):
    s = suites[setup]
    spec = SETUPS[setup]
    assert len(s.trials) == 2000
    kinds = Counter(t.trajectory.kind for t in s.trials)
    assert set(kinds) == set(spec.kinds)
    assert min(kinds.values()) > 2000 / len(spec.kinds) * 0.8  # every type well represented
    objects = Counter(t.object for t in s.trials)
    assert set(objects) == {o.name for o in OBJECTS}
    assert len({t.seed for t in s.trials}) == 2000


@pytest.mark.parametrize("setup", ALL)
def test_parameter_ranges_over_whole_suite(suites, setup):
    for t in suites[setup].trials:
        p = t.trajectory
        ref = PAPER[p.kind]
        assert 0.0 <= p.theta <= 360.0
        assert ref["r"][0] <= p.r <= ref["r"][1]
        assert p.length == ref["l"]
        assert p.direction in (1, -1)
        assert ref["v"][0] <= p.speed <= ref["v"][1]
        assert all(-math.pi <= q <= math.pi for q in t.robot_start)
        if SETUPS[setup].layout == "blocks":
            lo, hi = SETUPS[setup].obstacles
            assert lo <= len(t.obstacles) <= hi
            assert all(0.05 <= s <= 0.15 for o in t.obstacles for s in o.size)
    counts = Counter(len(t.obstacles) for t in suites[setup].trials)
    if SETUPS[setup].layout == "blocks":  # every count in the range occurs
        assert set(counts) == set(range(SETUPS[setup].obstacles[0], SETUPS[setup].obstacles[1] + 1))


@pytest.mark.parametrize("setup", ["household", "cluttered_household"])
def test_structured_setups_geometry(suites, setup):
    for t in suites[setup].trials:
        if setup == "household":
            top, a, b = t.obstacles
            assert 0.40 - 1e-5 <= top.position[2] - top.size[2] / 2 <= 0.60 + 1e-5
            rot = quat_to_matrix(a.orientation)[:2, :2]
            ya, yb = (rot.T @ (np.array(a.position[:2]) - np.array(b.position[:2])))[1], 0.0
            gap = abs(ya - yb) - (a.size[1] + b.size[1]) / 2
            assert 0.45 - 1e-4 <= gap <= 0.85 + 1e-4
        else:
            shapes = Counter(o.shape for o in t.obstacles)
            assert shapes == {"trapezoid": 15, "cylinder": 5}
            parts = [o for o in t.obstacles if o.shape == "trapezoid"]
            assert len({(o.size, o.narrow_width) for o in parts}) == 1  # identical parts


@pytest.mark.parametrize("setup", MAIN_SETUPS)
def test_keep_out_zones_first_trials(suites, setup):
    for t in suites[setup].trials[:200]:
        assert _keep_out_violations(t) == [], (setup, t.trial_id)


@pytest.mark.slow
@pytest.mark.parametrize("setup", ALL)
def test_keep_out_zones_whole_suite(suites, setup):
    bad = [(t.trial_id, v) for t in suites[setup].trials for v in _keep_out_violations(t)]
    assert bad == []


@pytest.mark.slow
@pytest.mark.parametrize("setup", ALL)
def test_robot_starts_are_collision_free_whole_suite(suites, setup):
    check = RobotClearance(margin=0.0)
    bad = [t.trial_id for t in suites[setup].trials if not check(t.robot_start, t.obstacles)]
    assert bad == []


@pytest.mark.parametrize("setup", ALL)
def test_first_trials_regenerate_identically(setup):
    """Trial k depends only on its seed, so regenerating a few checks the whole recipe."""
    lines = scenario.read_text(setup_path(setup)).splitlines()[1:6]  # the first five trial lines
    check = RobotClearance()
    for k, line in enumerate(lines):
        t = generate_trial(SETUPS[setup], k, eval_seed(setup, SUITE_SEED, k), check)
        assert json.loads(line.rstrip(",")) == json.loads(json.dumps(scenario.trial_to_dict(t)))


def test_frozen_suites_are_gzipped_and_headers_read_alone(tmp_path):
    """The frozen files are .json.gz (small in git); a folder of plain .json files still loads."""
    assert sorted(p.name for p in scenarios_dir().glob("*.json")) == []
    for setup in ALL:
        path = setup_path(setup)
        assert path.name == f"{setup}.json.gz" and path.stat().st_size < 5_000_000
    s = load_setup("household")
    head = read_header("household")
    assert head["checksum"] == s.checksum and head["generator"]["n_trials"] == 2000
    plain = tmp_path / "household.json"
    plain.write_text(scenario.read_text(setup_path("household")))
    assert setup_path("household", tmp_path) == plain
    assert load_setup("household", tmp_path).checksum == s.checksum


@pytest.mark.slow
def test_whole_suites_regenerate_byte_for_byte(tmp_path):
    outcomes = build_suites(ALL, scenarios_dir(), RobotClearance, check_only=True, workers=2)
    assert {o.setup: o.status for o in outcomes} == {s: "identical" for s in ALL}


def test_where_the_suites_are_read_from(tmp_path, monkeypatch):
    """$DGBENCH_SCENARIOS first; else a wheel's dgbench/suites/; else the checkout's scenarios/
    (never the working folder: a run's suite must not depend on where it started)."""
    import dgbench.scenario.suites as suites_mod

    repo = suites_mod.Path(suites_mod.__file__).resolve().parents[2]
    monkeypatch.delenv("DGBENCH_SCENARIOS", raising=False)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "scenarios").mkdir()
    assert scenarios_dir() == repo / "scenarios"  # this checkout holds no dgbench/suites/
    monkeypatch.setenv("DGBENCH_SCENARIOS", str(tmp_path / "mine"))
    assert scenarios_dir() == tmp_path / "mine"
    assert setup_path("household") == tmp_path / "mine" / "household.json.gz"
    monkeypatch.delenv("DGBENCH_SCENARIOS")
    # An installed layout: <site>/dgbench/scenario/suites.py beside <site>/dgbench/suites/.
    fake = tmp_path / "site" / "dgbench" / "scenario" / "suites.py"
    fake.parent.mkdir(parents=True)
    (tmp_path / "site" / "dgbench" / "suites").mkdir()
    monkeypatch.setattr(suites_mod, "__file__", str(fake))
    assert scenarios_dir() == tmp_path / "site" / "dgbench" / "suites"
