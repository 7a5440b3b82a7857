"""The reference implementations (dgbench.calibration.reference): the check answers what the
planning scene answers, the reference BiRRT's paths are valid at its resolution, and the
calibration functions time something."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dgbench.calibration import reference
from dgbench.calibration.reference import ReferenceChecker, Timing, birrt
from dgbench.collision.planning_scene import PlanningScene
from dgbench.kinematics import JOINT_LOWER, JOINT_UPPER
from dgbench.pipeline.motion_planner import RESOLUTION
from dgbench.scenario.suites import load_setup


@pytest.fixture(scope="module")
def trial():
    return load_setup("blocks_3_6").trials[0]


@pytest.fixture(scope="module")
def checker(trial):
    with ReferenceChecker(trial.obstacles) as c:
        yield c


def test_reference_check_agrees_with_the_planning_scene(trial, checker):
    rng = np.random.default_rng(7)
    qs = list(rng.uniform(JOINT_LOWER, JOINT_UPPER, (300, 6)))
    qs += [np.array(trial.robot_start, dtype=float)]
    with PlanningScene() as scene:
        scene.set_obstacles(trial.obstacles)
        expected = [scene.is_valid(q) for q in qs]
    got = [checker.is_free(q) for q in qs]
    assert sum(expected) >= 30 and len(qs) - sum(expected) >= 30  # both kinds are tested
    assert got == expected


def test_each_part_of_the_reference_check_finds_its_collisions():
    """An obstacle at the gripper, the gripper under the ground, the arm folded onto itself:
    each found by its own part of the check, with the other parts out of the way."""
    from dgbench.kinematics import fk
    from dgbench.scenario.obstacle import Obstacle

    rng = np.random.default_rng(11)
    qs = rng.uniform(JOINT_LOWER, JOINT_UPPER, (400, 6))
    with ReferenceChecker() as full, ReferenceChecker() as no_self:
        no_self.self_pairs = ()  # the ground and obstacles only
        free = [no_self.is_free(q) for q in qs]
        # obstacles: a configuration free of everything, then a box around its TCP
        q = next(q for q, f in zip(qs, free) if f and fk(q)[2, 3] > 0.2)
        no_self.set_obstacles([Obstacle("box", tuple(fk(q)[:3, 3]), (0.0, 0.0, 0.0, 1.0), (0.15, 0.15, 0.15))])  # wider than the open fingers
        assert not no_self.is_free(q)
        no_self.set_obstacles([])
        # the ground: a TCP well below z = 0, no obstacles, no self pairs
        low = [q for q in qs if fk(q)[2, 3] < -0.05]
        assert low and not any(no_self.is_free(q) for q in low)
        # itself: free of the ground, colliding only through the self pairs
        self_only = [q for q, f in zip(qs, free) if f and not full.is_free(q)]
        assert len(self_only) >= 5
        with PlanningScene() as scene:
            assert not any(scene.is_valid(q) for q in self_only)


@pytest.fixture(scope="module")
def easy_goal(trial, checker):
    """A free configuration within 1.5 rad of the trial's start on every joint."""
    start = np.array(trial.robot_start, dtype=float)
    rng = np.random.default_rng(3)
    while True:
        goal = start + rng.uniform(-1.5, 1.5, 6)
        if checker.is_free(goal):
            return goal


def test_reference_birrt_paths_are_valid_at_the_resolution(trial, checker, easy_goal):
    start, goal = np.array(trial.robot_start, dtype=float), easy_goal
    result = birrt(checker, start, goal, budget_seconds=20.0, seed=1)
    assert result.success, result.status
    path = result.path
    assert np.array_equal(path[0], start) and np.array_equal(path[-1], goal)
    for a, b in zip(path[:-1], path[1:]):
        assert checker.edge_free(a, b, RESOLUTION)
        n = max(1, math.ceil(np.max(np.abs(b - a)) / RESOLUTION))
        assert np.max(np.abs(b - a)) / n <= RESOLUTION + 1e-12


def test_reference_birrt_fails_on_an_invalid_start_and_on_a_spent_budget(trial, checker, easy_goal):
    start = np.array(trial.robot_start, dtype=float)
    inside_ground = np.array([0.0, 0.3, 0.0, 0.0, 0.0, 0.0])
    assert birrt(checker, inside_ground, start, 1.0).status == "start_invalid"
    assert birrt(checker, start, inside_ground, 1.0).status == "goal_invalid"
    spent = birrt(checker, start, easy_goal, 0.0)
    assert not spent.success and spent.status == "timeout"


def test_timing_percentiles():
    t = Timing.of("x", np.arange(1, 101) * 1e-6)
    assert t.p10 < t.median < t.p90 and t.n == 100
    assert math.isnan(Timing.of("empty", []).median)


def _positive(t: Timing) -> bool:
    return t.n > 0 and math.isfinite(t.median) and 0.0 < t.p10 <= t.median <= t.p90 and t.median < 0.1


def test_calibration_functions_return_positive_finite_medians(trial):
    problems = [reference.Problem(np.array(trial.robot_start, dtype=float),
                                  np.array(trial.robot_start, dtype=float) + 0.3, tuple(trial.obstacles))]
    checks = reference.measure_collision_checks(problems, budget_seconds=0.5)
    assert _positive(checks["checked"]) and checks["checked"].n >= 2
    questions = reference.grasp_questions("blocks_3_6", trials=1, per_trial=3)
    assert questions and all(q.answers for q in questions)
    ik, accepted = reference.measure_ik(questions[:1], iterations=20)
    assert _positive(ik) and 0.0 <= accepted <= 1.0
    assert _positive(reference.measure_grasp_planning(questions))
    predictor = reference.measure_predictor(n=20)
    assert _positive(predictor["forward"]) and _positive(predictor["call"])
    from dgbench.learning.actor import Actor

    assert _positive(reference.measure_agent_decision(lambda: Actor(2), n=20))
