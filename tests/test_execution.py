"""The path follower: the UR5's joint limits, the path's end, speed kept across re-plans."""

import numpy as np
import pybullet as p
import pytest

from dgbench.pipeline.execution import PathFollower
from dgbench.scenario.setups import HOME
from dgbench.sim.robot import MAX_JOINT_ACCELERATION, MAX_JOINT_VELOCITY, Robot
from dgbench.sim.world import PHYSICS_DT


@pytest.fixture(scope="module")
def robot():
    c = p.connect(p.DIRECT)
    r = Robot(c)
    r.set_joints(HOME)
    yield r
    p.disconnect(c)


def trace(f, steps):
    qs = []
    for _ in range(steps):
        f.step(PHYSICS_DT)
        qs.append(f.q.copy())
    return np.array(qs)


def test_limits_and_the_end_of_the_path(robot):
    robot.set_joints(HOME)
    f = PathFollower(robot)
    goal = np.array(HOME) + np.array([1.5, -0.4, 0.3, 0.2, -0.5, 1.0])
    mid = np.array(HOME) + np.array([0.7, -0.6, 0.1, 0.0, 0.0, 0.3])
    f.follow(np.array([mid, goal]))
    qs = np.vstack([np.array(HOME)[None], trace(f, 2000)])
    v = np.diff(qs, axis=0) / PHYSICS_DT
    assert np.abs(v).max() <= MAX_JOINT_VELOCITY * (1 + 1e-9)
    speed = np.abs(v).max(axis=1) / MAX_JOINT_VELOCITY  # path speed, as a fraction of full speed
    step = MAX_JOINT_ACCELERATION / MAX_JOINT_VELOCITY * PHYSICS_DT
    # one step's worth of slack: the braking curve sqrt(2 a s) is sampled once per step, so the
    # last step into the goal may shed up to two steps' worth of speed
    assert np.abs(np.diff(speed)).max() <= 2 * step * (1 + 1e-6)
    np.testing.assert_allclose(qs[-1], goal, atol=1e-12)
    assert f.finished()


def test_speed_is_kept_when_a_new_path_arrives(robot):
    robot.set_joints(HOME)
    f = PathFollower(robot)
    far = np.array(HOME) + 2.0
    f.follow(np.array([far]))
    trace(f, 120)  # 0.5 s: at full speed by now
    u = f.u
    assert u == pytest.approx(1.0)
    f.follow(np.array([np.array(HOME) - 1.0]))  # a new plan: the follower does not stop first
    f.step(PHYSICS_DT)
    assert f.u == pytest.approx(u)
