"""The grasp's two physics models: "full" is the 0.2.0 grasp step for step (alone and inside an
episode), "fast" lifts what full lifts at the same grasp time, still knocks targets over with
its fingers, and carries a target rigidly only once both fingers hold it."""

import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pybullet as p
import pytest

from dgbench import kinematics
from dgbench.geometry import yaw_quat
from dgbench.pipeline import grasping
from dgbench.pipeline.execution import GRASP_SOLVER_ITERATIONS, GraspExecution
from dgbench.pipeline.grasp_planner import PRE_GRASP_DISTANCE, backed_off, grasp_matrix, pose_matrix
from dgbench.pipeline.grasping import GraspOutcome, execute_grasp, side_forces
from dgbench.scenario.format import Trial
from dgbench.scenario.grasps import load_grasps
from dgbench.scenario.setups import HOME
from dgbench.scenario.trajectory import TrajectoryParams
from dgbench.sim.world import PHYSICS_DT, World

GRASPS = load_grasps()


def _trial(obj: str) -> Trial:
    return Trial(0, 7, obj, 0.0, TrajectoryParams("linear", 0.0, 0.5, 1.0, 1, 0.03), (), tuple(HOME))


def riding_pose(w: World, t: float, shift=(0.0, 0.0, 0.0)) -> np.ndarray:
    """The target's pose at t if it rides the platform undisturbed (plus `shift`, an error)."""
    pos = np.asarray(w.trajectory.position(t), dtype=float) + np.asarray(shift)
    return np.concatenate([pos, yaw_quat(float(w.trajectory.heading(t)) + w.trial.object_yaw)])


class Scene:
    """A world whose arm stands at a grasp's pre-grasp over the riding target, as the
    episode's trigger leaves it; `estimate(t)` is the (optionally wrong) pose estimate."""

    def __init__(self, obj: str, grasp: int, shift=(0.0, 0.0, 0.0), settle: float = 0.5):
        self.w = w = World(_trial(obj))
        p.setPhysicsEngineParameter(numSolverIterations=grasping.DEFAULT_SOLVER_ITERATIONS, physicsClientId=w.client)
        w.step(int(round(settle / PHYSICS_DT)))
        self.shift = shift
        self.local = grasp_matrix(GRASPS[obj][grasp])
        pre = backed_off(pose_matrix(self.estimate(w.time)) @ self.local, PRE_GRASP_DISTANCE)
        sols = kinematics.ik(pre, q_ref=np.asarray(HOME))
        assert len(sols), "the pre-grasp is out of reach"
        w.robot.set_joints(sols[0])
        w.robot.command_joints(sols[0])
        self.frames: list[tuple] = []

    def estimate(self, t: float) -> np.ndarray:
        return riding_pose(self.w, t, self.shift)

    def on_frame(self) -> None:  # the trace the comparisons read: joints and target at each frame
        pos, quat = self.w.target_pose()
        self.frames.append((self.w.steps, tuple(self.w.robot.joint_positions()), tuple(pos), tuple(quat)))

    def run(self, model: str) -> GraspOutcome:
        return execute_grasp(self.w, self.w.robot, self.local, self.estimate, self.on_frame, model=model)

    def close(self) -> None:
        self.w.close()


def old_loop(s: Scene) -> GraspOutcome:
    """Episode._execute_grasp of dgbench 0.2.0, verbatim but for returning instead of raising
    (`_End`) and the episode's own bookkeeping (grasp time, motion, aim)."""
    w, robot = s.w, s.w.robot
    grasp_time = None
    p.setPhysicsEngineParameter(numSolverIterations=GRASP_SOLVER_ITERATIONS, physicsClientId=w.client)
    g = GraspExecution(robot, s.local, s.estimate, w.time)
    steps0 = w.steps
    while True:
        phase = g.step(w.time + PHYSICS_DT)
        w.step(1)
        gripper = robot.gripper.link_ids
        for c in p.getContactPoints(bodyA=robot.body, physicsClientId=w.client):
            if c[8] >= 0.0:
                continue
            if c[2] in w.obstacles or (c[2] == w.target and c[3] not in gripper):
                return GraspOutcome("collision", None, w.steps - steps0)
        if w.steps % 15 == 0:
            s.on_frame()
        if phase == "lift" and grasp_time is None and w.target_height() > 0.03:
            grasp_time = w.time
        if phase == "done":
            break
        if phase in ("approach", "close") and w.target_knocked_over():
            return GraspOutcome("knocked_over", None, w.steps - steps0)
    pads = robot.gripper.pad_links
    touching = {c[3] for c in p.getContactPoints(bodyA=robot.body, bodyB=w.target, physicsClientId=w.client)}
    if w.target_height() > 0.03 and (all(pad in touching for pad in pads) or len(touching) >= 2):
        return GraspOutcome("success", grasp_time, w.steps - steps0)
    robot.gripper.open()
    p.setPhysicsEngineParameter(numSolverIterations=50, physicsClientId=w.client)
    if w.target_knocked_over():
        return GraspOutcome("knocked_over", None, w.steps - steps0)
    return GraspOutcome("failed", None, w.steps - steps0)


SOUP, SOUP_GRASP = "tomato_soup_can", 0  # a grasp that lifts the can from the scene's approach


def _both(obj, grasp, shift=(0.0, 0.0, 0.0)):
    """The old loop and execute_grasp(model="full") from identical scenes, with their traces."""
    out = []
    for fn in (old_loop, lambda s: s.run("full")):
        s = Scene(obj, grasp, shift)
        try:
            r = fn(s)
            solver = p.getPhysicsEngineParameters(physicsClientId=s.w.client)["numSolverIterations"]
            out.append((r, s.frames, solver, s.w.robot.gripper.finger_angle(), tuple(s.w.target_pose()[0])))
        finally:
            s.close()
    return out


def test_full_is_the_old_loop_step_for_step_on_a_success():
    (old, old_frames, *old_end), (new, new_frames, *new_end) = _both(SOUP, SOUP_GRASP)
    assert old.outcome == "success", old
    assert new == old
    assert new_frames == old_frames and len(new_frames) > 40
    assert new_end == old_end


def test_full_is_the_old_loop_on_a_failure_and_leaves_the_gripper_opening():
    # the estimate 6 cm off to the side: the fingers close on air beside the can
    (old, old_frames, *old_end), (new, new_frames, *new_end) = _both(SOUP, SOUP_GRASP, shift=(0.0, 0.06, 0.0))
    assert old.outcome in ("failed", "knocked_over"), old
    assert new == old and new_frames == old_frames and new_end == old_end
    if old.outcome == "failed":
        assert new_end[0] == grasping.DEFAULT_SOLVER_ITERATIONS


def test_fast_lifts_what_full_lifts_and_times_it_alike():
    full, fast = Scene(SOUP, SOUP_GRASP), Scene(SOUP, SOUP_GRASP)
    try:
        a, b = full.run("full"), fast.run("fast")
    finally:
        full.close()
        fast.close()
    assert a.outcome == b.outcome == "success"
    assert b.grasp_time == pytest.approx(a.grasp_time, abs=0.05)
    assert b.steps < a.steps  # it ends as soon as the target is 3 cm up


def test_fast_carries_the_target_rigidly_only_once_both_fingers_hold_it(monkeypatch):
    seen = []
    carry = grasping._carry

    def spy(world, *args):
        seen.append(side_forces(world))
        return carry(world, *args)

    monkeypatch.setattr(grasping, "_carry", spy)
    s = Scene(SOUP, SOUP_GRASP)
    try:
        assert s.run("fast").outcome == "success"
    finally:
        s.close()
    assert len(seen) == 1 and min(seen[0]) >= grasping.HOLD_FORCE
    seen.clear()
    s = Scene(SOUP, SOUP_GRASP, shift=(0.0, 0.06, 0.0))  # closing on air beside the can: nothing to carry
    try:
        r = s.run("fast")
    finally:
        s.close()
    assert r.outcome == "failed" and seen == []


@pytest.mark.parametrize("grasp, shift", [(1, (0.04, 0.0, 0.0)), (2, (0.0, -0.04, 0.0))])
def test_a_finger_still_knocks_the_target_over_in_fast(grasp, shift):
    # the estimate 4 cm off: a finger comes down on the can's rim instead of beside it
    for model in ("full", "fast"):
        s = Scene(SOUP, grasp, shift)
        try:
            r = s.run(model)
            assert r.outcome == "knocked_over", (model, r)
            assert s.w.target_tilt() > math.radians(45.0)
            assert r.steps < 1.9 * 240  # during the approach or the close
            contacts = p.getContactPoints(bodyA=s.w.robot.body, bodyB=s.w.target, physicsClientId=s.w.client)
            touched = {c[3] for c in contacts}
        finally:
            s.close()
        assert not touched or touched <= set(s.w.robot.gripper.link_ids)  # the gripper, not the arm


def test_an_unknown_model_is_refused():
    s = Scene(SOUP, SOUP_GRASP)
    try:
        with pytest.raises(ValueError, match="unknown grasp model"):
            s.run("cheap")
    finally:
        s.close()


def _episode_rows(with_execute_grasp: bool):
    """One short trial's rows in a fresh process (OMPL seeded first, as the runner does), with
    the episode's own grasp or with `execute_grasp(model="full")` in its place."""
    from dgbench.pipeline import episode as em
    from dgbench.pipeline.execution import PathFollower
    from dgbench.pipeline.motion_planner import seed_ompl
    from dgbench.seeding import derive_seed
    from dgbench_agents.fixed import FixedAgent

    trial = _trial(SOUP)
    seed_ompl(derive_seed(trial.seed, "planner"))

    def in_its_place(self):
        if hasattr(self, "transport"):
            self.transport.go_dynamic(self.motion)
        out = execute_grasp(self.world, self.robot, self.gp.local[self._aim.index], self._estimated_pose,
                            self._observe_frame, model="full")
        if out.outcome == "success":
            self.grasp_time = out.grasp_time
        if out.outcome != "failed":
            raise em._End(out.outcome)
        self.grasp_time, self.motion, self._aim = None, PathFollower(self.robot), None

    if with_execute_grasp:
        em.Episode._execute_grasp = in_its_place
    r = em.run_episode("test", trial, FixedAgent(look_ahead=2, time_budget=1), "fixed", GRASPS[SOUP],
                       em.EpisodeConfig(time_cap=8.0))
    return r.trial, r.iterations


def test_an_episode_grasping_with_the_full_model_is_todays_episode():
    """One short trial, end to end: the same trial and iteration rows either way."""
    from dgbench.pipeline import episode as em

    if not hasattr(em, "_End") or not hasattr(em.Episode, "_execute_grasp"):
        pytest.skip("the episode no longer has the 0.2.0 grasp hook")
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        before = pool.submit(_episode_rows, False).result()
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        after = pool.submit(_episode_rows, True).result()
    assert before[0].outcome == "success", before[0]
    assert after == before
