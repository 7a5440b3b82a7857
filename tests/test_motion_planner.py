"""The planning scene and the budgeted BiRRT: budgets, edge validity, determinism across processes."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from dgbench.collision import planning_scene as ps
from dgbench.collision.planning_scene import PlanningScene
from dgbench.pipeline import motion_planner as mp
from dgbench.scenario.obstacle import Obstacle

HOME = np.array([0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])
# A wall on the +x half-axis, ground to 1.5 m. Joint 1 cannot wrap, so going from pan -2.8
# to +2.8 must swing the upper arm (0.136 m off the pan axis) through the wall at pan -pi/2.
WALL = tuple(Obstacle("box", (0.75, 0.0, 0.25 + 0.5 * i), (0.0, 0.0, 0.0, 1.0), (1.3, 0.04, 0.5)) for i in range(3))
WALL_START = HOME + [-2.8, 0, 0, 0, 0, 0]
WALL_GOAL = HOME + [2.8, 0, 0, 0, 0, 0]
FIVE_BOXES = (
    Obstacle("box", (0.45, 0.25, 0.30), (0.0, 0.0, 0.0, 1.0), (0.12, 0.10, 0.14)),
    Obstacle("box", (0.30, -0.35, 0.45), (0.0, 0.0, 0.3826834, 0.9238795), (0.10, 0.15, 0.08)),
    Obstacle("box", (-0.35, 0.30, 0.25), (0.0, 0.0, 0.0, 1.0), (0.15, 0.06, 0.10)),
    Obstacle("box", (-0.25, -0.40, 0.55), (0.2, 0.1, 0.0, 0.9746794), (0.08, 0.08, 0.12)),
    Obstacle("box", (0.55, -0.05, 0.15), (0.0, 0.0, 0.0, 1.0), (0.06, 0.14, 0.09)),
)
# A box around the flange at HOME: HOME collides, FREE (HOME turned about the base) does not.
BLOCK = Obstacle("box", (0.49, 0.11, 0.43), (0.0, 0.0, 0.0, 1.0), (0.12, 0.12, 0.12))
FREE = HOME + [2.5, 0, 0, 0, 0, 0]
BOX_START = np.array([0.0, -1.2, 1.3, -1.7, -1.57, 0.0])
BOX_GOAL = np.array([2.4, -1.9, 2.0, -1.6, -1.2, 0.7])


@pytest.fixture(scope="module")
def scene():
    with PlanningScene() as s:
        yield s


def _edges_valid(scene: PlanningScene, path: np.ndarray) -> bool:
    return all(scene.first_invalid(mp.edge_configurations(a, b)) is None for a, b in zip(path[:-1], path[1:]))


# ----------------------------------------------------------------------------- scene


def test_scene_counts_checks_and_reuses_bodies(scene):
    update = scene.set_obstacles(FIVE_BOXES)
    assert update.created == 5 and update.removed == 0
    ids = scene.obstacle_ids
    moved = [Obstacle(o.shape, (o.position[0] + 0.01, *o.position[1:]), o.orientation, o.size) for o in FIVE_BOXES]
    update = scene.set_obstacles(moved)
    assert (update.moved, update.created, update.removed) == (5, 0, 0)
    assert scene.obstacle_ids == ids
    assert p.getBasePositionAndOrientation(ids[0], physicsClientId=scene.client)[0][0] == pytest.approx(0.46)
    resized = [moved[0], Obstacle("box", moved[1].position, moved[1].orientation, (0.11, 0.15, 0.08)), *moved[2:4]]
    update = scene.set_obstacles(resized)
    assert (update.moved, update.created, update.removed) == (3, 1, 2)
    assert len(scene.obstacle_ids) == 4

    scene.set_obstacles([BLOCK])
    c0 = scene.checks
    assert scene.is_valid(FREE) and not scene.is_valid(HOME)
    assert scene.first_invalid([FREE, FREE, HOME, FREE]) == 2
    assert scene.first_invalid([FREE]) is None
    assert scene.checks - c0 == 2 + 3 + 1
    assert not scene.is_valid(FREE + [0, 0, 0, 0, 0, 3.5])  # outside the joint limits


def test_joint_limits_bound_every_joint_on_both_sides(scene):
    """[-pi, pi] on every joint, the limit itself inside: the pan and the last wrist joint
    turn the arm without moving a link against another, so at their limits it stays free."""
    scene.set_obstacles([])
    for j in range(6):
        for side in (-1.0, 1.0):
            q = FREE.copy()
            q[j] = side * math.pi
            if j in (0, 5):
                assert scene.is_valid(q), (j, side)
                assert scene.first_invalid([q]) is None, (j, side)
            q[j] = side * np.nextafter(math.pi, 4.0)
            assert not scene.is_valid(q), (j, side)
            assert scene.first_invalid([FREE, q]) == 1, (j, side)


def test_scene_compacts_leaked_memory(scene, monkeypatch):
    monkeypatch.setattr(ps, "COMPACT_AFTER", 3)
    scene.set_obstacles(FIVE_BOXES[:2])
    update = scene.set_obstacles([BLOCK, *FIVE_BOXES[2:4]])
    assert update.compacted and scene.bodies_created == 0
    assert p.getNumBodies(physicsClientId=scene.client) == 1 + 3  # robot + obstacles
    assert scene.is_valid(FREE) and not scene.is_valid(HOME)


def test_scene_refuses_a_used_client():
    c = p.connect(p.DIRECT)
    try:
        p.createMultiBody(0.0, p.createCollisionShape(p.GEOM_SPHERE, radius=0.1, physicsClientId=c), physicsClientId=c)
        with pytest.raises(ValueError, match="empty"):
            PlanningScene(c)
    finally:
        p.disconnect(c)


# ----------------------------------------------------------------------------- edges


def test_edge_configurations_are_numpys_bit_for_bit():
    """The compiled edge is numpy's a + (b - a) * (k / n) in the same bits (no fused
    multiply-add), so plans and rows do not depend on which computed it."""
    rng = np.random.default_rng(7)
    for _ in range(2000):
        a = rng.uniform(-math.pi, math.pi, 6)
        b = a + rng.normal(0.0, 10 ** rng.uniform(-4, 0.5), 6)
        n = max(1, math.ceil(float(np.abs(b - a).max()) / mp.RESOLUTION))
        want = a + (b - a) * (np.arange(1, n + 1, dtype=float)[:, None] / n)
        want[-1] = b
        got = mp.edge_configurations(a, b)
        assert got.shape == want.shape and got.tobytes() == want.tobytes()


def test_edges_and_checks_refuse_what_is_not_a_configuration(scene):
    with pytest.raises(ValueError, match="not finite"):
        mp.edge_configurations(np.zeros(6), np.array([0.0, 0.0, np.nan, 0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="not finite"):
        mp.edge_configurations(np.zeros(6), np.full(6, np.inf))
    with pytest.raises(ValueError, match="shape"):
        mp.edge_configurations(np.zeros((1, 6)), np.zeros(6))
    with pytest.raises(ValueError, match="shape"):
        scene.is_valid(np.zeros((1, 6)))


def test_edge_configurations_resolution():
    a = np.zeros(6)
    b = np.array([0.26, -0.1, 0.0, 0.0, 0.0, 0.01])
    qs = mp.edge_configurations(a, b)
    assert len(qs) == 6 and np.array_equal(qs[-1], b)
    steps = np.abs(np.diff(np.vstack([a, qs]), axis=0)).max(axis=1)
    assert steps.max() <= mp.RESOLUTION + 1e-12
    assert len(mp.edge_configurations(a, a)) == 1
    order = mp._bisection_order(9)
    assert order[0] == 8 and sorted(order) == list(range(9))


# ----------------------------------------------------------------------------- planning


def test_free_space_plan_is_cheap_and_valid(scene):
    scene.set_obstacles([])
    goal = np.array([1.5, -1.0, 1.2, -1.8, -1.57, 0.5])
    c0 = scene.checks
    r = mp.plan(scene, HOME, goal, 5000)
    assert r.success and r.status == "success"
    assert r.checks == scene.checks - c0 and r.checks < 300
    assert np.array_equal(r.path[0], HOME) and np.array_equal(r.path[-1], goal)
    assert _edges_valid(scene, r.path)


def test_zero_budget_fails_without_checks(scene):
    scene.set_obstacles([])
    c0 = scene.checks
    r = mp.plan(scene, HOME, HOME + 0.5, 0)
    assert not r.success and r.status == "zero_budget" and r.checks == 0 and scene.checks == c0
    assert mp.plan(scene, HOME, HOME + 0.5, budget_seconds=0.0).checks == 0
    with pytest.raises(ValueError):
        mp.plan(scene, HOME, HOME + 0.5)


def test_invalid_start_or_goal_fails_at_once(scene):
    scene.set_obstacles([BLOCK])
    r = mp.plan(scene, HOME, FREE, 1000)
    assert (r.success, r.status, r.checks) == (False, "start_invalid", 1)
    r = mp.plan(scene, FREE, HOME, 1000)
    assert (r.success, r.status, r.checks) == (False, "goal_invalid", 2)
    r = mp.plan(scene, FREE, FREE + [0, 0, 0, 0, 0, 4.0], 1000)  # outside the joint limits
    assert r.status == "goal_invalid" and r.checks == 1


def test_wall_exhausts_the_budget_exactly(scene):
    scene.set_obstacles(WALL)
    assert scene.is_valid(WALL_START) and scene.is_valid(WALL_GOAL)
    for budget in (1, 2, 37, 800):
        c0 = scene.checks
        r = mp.plan(scene, WALL_START, WALL_GOAL, budget)
        assert not r.success and r.path is None and r.status == "budget_exhausted"
        assert r.checks == budget == scene.checks - c0  # exact: checks beyond it are refused


def test_wall_clock_budget(scene):
    scene.set_obstacles(WALL)
    r = mp.plan(scene, WALL_START, WALL_GOAL, budget_seconds=0.15)
    assert not r.success and r.status == "budget_exhausted"
    assert 0.15 <= r.wall_seconds < 0.5 and r.checks > 0  # stops within one check of the deadline


def test_paths_in_clutter_are_valid_and_within_budget(scene):
    scene.set_obstacles(FIVE_BOXES)
    assert scene.is_valid(BOX_START) and scene.is_valid(BOX_GOAL)
    r = mp.plan(scene, BOX_START, BOX_GOAL, 20000, shortcut_checks=0)
    assert r.success and r.checks == r.planner_checks and len(r.path) == r.raw_waypoints
    assert _edges_valid(scene, r.path)
    r = mp.plan(scene, BOX_START, BOX_GOAL, 20000)
    assert r.success and len(r.path) <= r.raw_waypoints and r.checks <= r.planner_checks + mp.SHORTCUT_CHECKS
    assert _edges_valid(scene, r.path)
    # a budget that runs out while shortcutting: still a valid path, never over budget
    for budget in range(r.planner_checks, r.planner_checks + 60, 7):
        s = mp.plan(scene, BOX_START, BOX_GOAL, budget)
        assert s.checks <= budget
        if s.success:
            assert _edges_valid(scene, s.path)


# ----------------------------------------------------------------------------- determinism

_CHILD = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    from dgbench.pipeline import motion_planner as mp
    from dgbench.collision.planning_scene import PlanningScene
    from tests.test_motion_planner import BOX_GOAL, BOX_START, FIVE_BOXES, HOME

    seed = int(sys.argv[1])
    out = {"seed": mp.seed_ompl(seed)}
    mp.seed_ompl(seed)  # the same seed again: allowed
    try:
        mp.seed_ompl(seed + 1)
        out["reseed"] = "accepted"
    except RuntimeError:
        out["reseed"] = "refused"
    scene = PlanningScene()
    scene.set_obstacles(FIVE_BOXES)
    out["paths"], out["checks"] = [], []
    for start, goal in ((BOX_START, BOX_GOAL), (BOX_GOAL, HOME), (HOME, BOX_START)):
        r = mp.plan(scene, start, goal, 20000, shortcut_checks=0)
        out["paths"].append(r.path.tobytes().hex() if r.success else None)
        out["checks"].append(r.checks)
    print(json.dumps(out))
    """
)

_UNSEEDED_CHILD = textwrap.dedent(
    """
    from dgbench.pipeline import motion_planner as mp
    from dgbench.collision.planning_scene import PlanningScene
    from tests.test_motion_planner import HOME
    mp.plan(PlanningScene(), HOME, HOME + 0.3, 100)
    try:
        mp.seed_ompl(5)
        print("accepted")
    except RuntimeError:
        print("refused")
    """
)


def _spawn(code: str, *args: str) -> subprocess.Popen:
    """A fresh interpreter (OMPL never used) in the repository root, running ``code``."""
    root = Path(__file__).resolve().parents[1]
    return subprocess.Popen(
        [sys.executable, "-c", code, *args], cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def _result(proc: subprocess.Popen) -> str:
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    return out.strip().splitlines()[-1]


def test_plans_are_identical_across_fresh_processes_with_equal_seeds():
    procs = [_spawn(_CHILD, "11"), _spawn(_CHILD, "11"), _spawn(_CHILD, "12"), _spawn(_UNSEEDED_CHILD)]
    a, b, c = (json.loads(_result(x)) for x in procs[:3])
    assert _result(procs[3]) == "refused"  # seeding after an unseeded plan
    assert a["reseed"] == "refused"
    assert all(a["paths"]) and all(c["paths"])
    assert a == b  # byte for byte, and the same checks charged
    assert a["paths"] != c["paths"]
