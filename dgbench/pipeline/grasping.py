"""Executing the grasp: approach, close, lift, and its outcome; two physics models.

`execute_grasp` runs the approach-close-lift controller (`execution.GraspExecution`) from the
moment the episode triggers the grasp, one physics step at a time, checking the unwanted
contacts at every step and letting the episode observe at 16 Hz, and returns what happened:

- ``"success"``: the target is lifted more than 3 cm (`LIFT_SUCCESS`) and held;
- ``"failed"``: it is not (the gripper is then reopened and the episode goes on);
- ``"knocked_over"``: the target tilted past 45 degrees or fell, during the approach or the
  close (or is lying so after a failed grasp);
- ``"collision"``: an arm link (not the gripper) touched the target, or a robot link
  penetrated an obstacle.

Two models of the same controller, chosen by ``model``:

``"full"`` — the benchmark's grasp of 0.2.0 (the episode's own `_execute_grasp`), step for step: every phase under full
dynamics at 200 solver iterations (which the gripper linkage needs to squeeze firmly, see
`sim.gripper`), the lift run to its end (1 s, 10 cm), success judged at the end by the pads'
contacts (`held`).

``"fast"`` — the same controller, timing and contact rule; the full model's physics, step for
step, until the outcome is decided, and no physics after:

1. The approach and the close are the full model's (200 solver iterations, the controller at
   every step): fingers that push the target over knock it over exactly as there.
2. The lift runs under that physics until the outcome is decided: once `LIFT_SETTLE` of the
   lift's duration has passed (beyond its middle, where the lift starts to decelerate and a
   grasp that will let go starts to slip), the target has risen `LIFT_PROBE` under the pads'
   friction, both fingers press on it with `HOLD_FORCE` or more, and it has kept its pose in
   the gripper over the last `STEADY_STEPS` steps (moved less than `STEADY_SHIFT`, turned less
   than `STEADY_TURN`), the target is attached to the gripper and the rest of the lift is
   kinematic: the arm at the controller's command, the target carried at its pose in the
   gripper, checked for unwanted contacts every `SWEEP_EVERY` steps (an arm link or an
   obstacle met on the way up is a collision). The grasp time is the target's 3 cm crossing
   (under physics, or in the carried lift delayed by the arm's tracking lag measured at the
   attach, so that it matches the full model's to a step). A grasp never steady runs to the
   lift's end under full physics and is judged as the full model judges it.
3. So a success costs ~100 fewer squeezing steps (the most expensive ones), knock-overs,
   collisions before the attach and failed grasps cost what they cost in the full model.

After a success the fast model leaves the world where its carried lift ended, the world's
clock at the attach (the episode ends); a failed grasp takes the full model's time.

Cheaper models were measured on grasps of real episodes (fixed 2/1) and rejected for their
agreement with the full model (the criterion is 97 %): grasp outcomes are sensitive to small
changes of the physics before and during contact. On 0.2.0 episodes of blocks_3_6 (trials
0-200): 100 or 70 solver iterations in contact, 11/13 and 10/13; the target fixed to the
gripper while the close waits for the lift, 18/22; the target attached for the whole lift as
soon as both fingers squeeze it, as the paper's own project did, 29/33 (grasps that slip out
late in the full model's lift are successes there). On 0.3.0 episodes (blocks_3_6 200-310,
household 100-200): 30 solver iterations and the controller every second step until the
first touch, deciding the lift as soon as it is steady, 158/168 (94.0 %, 1.59x cheaper);
the same deciding only past 60 % of the lift, 68/72; with the controller at every step,
68/72; with the full physics before the touch (this model), 72/72. The full model against
itself at 199 solver iterations instead of 200 agrees on 470/512 (91.8 %): outcomes are
chaotic in the physics, so only the full model's physics, wherever contact decides, agrees
beyond 97 %, and what can be saved is the lift after its outcome is decided: the fast model is
about 1.15x cheaper per grasp (509/512 agreements, benchmarks/grasp_agreement.py).

The measured agreement of the two models on grasps drawn from real episodes, and their cost,
are in ``benchmarks/grasp_agreement.py`` (its docstring records the figures and the command).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..sim.world import PHYSICS_DT, SolverIterations, TargetFrame, World
from .execution import APPROACH_TIME, CLOSE_TIME, GRASP_SOLVER_ITERATIONS, LIFT_HEIGHT, LIFT_TIME, GraspExecution
from .perception import PERIOD

LIFT_SUCCESS = 0.03  # m above the conveyor: the paper's success threshold
STEPS_PER_FRAME = int(round(PERIOD / PHYSICS_DT))  # 15 physics steps per 16 Hz camera frame
DEFAULT_SOLVER_ITERATIONS = 50  # the world's setting outside the grasp
MODELS = ("full", "fast")

# The fast model's constants (tuned on grasps from real episodes: benchmarks/grasp_agreement.py)
# Before a robot link first touches the target the fast model could run cheaper physics
# (fewer solver iterations, the controller every few steps); measured, that changes ~5 % of
# the outcomes (see the module docstring), so both are the full model's.
FAST_SOLVER_ITERATIONS = GRASP_SOLVER_ITERATIONS  # until a robot link first touches the target
CONTACT_SOLVER_ITERATIONS = GRASP_SOLVER_ITERATIONS  # from then on, and in the lift
CONTROL_EVERY = 1  # steps between the controller's commands while the approach touches nothing
HOLD_FORCE = 20.0  # N of normal force from each finger on the target for a hold
STEADY_STEPS = 24  # steps (0.1 s) over which a held target must keep its pose in the gripper ...
STEADY_SHIFT = 0.001  # m ...
STEADY_TURN = math.radians(1.0)  # ... and rad
LIFT_SETTLE = 0.6  # fraction of the lift's duration before which no grasp is carried rigidly
LIFT_PROBE = 0.01  # m the target must have risen under full physics before it is carried rigidly
SWEEP_EVERY = 4  # steps between the configurations checked along the rest of the lift


@dataclass(frozen=True)
class GraspOutcome:
    outcome: str  # "success" | "failed" | "knocked_over" | "collision"
    grasp_time: float | None  # world time at which the target first rose above LIFT_SUCCESS (success only)
    steps: int  # physics steps the grasp took


def unwanted_contact(world: World) -> bool:
    """Any robot link penetrating an obstacle, or an arm link (not the gripper) touching the
    target, after the last step: the episode's contact rule (`World.unwanted_contact`)."""
    return world.unwanted_contact(world.robot.gripper.link_ids)


def held(world: World) -> bool:
    """The target is held: both pads touch it, or at least two robot links do (`World.held`)."""
    return world.held()


def side_forces(world: World) -> tuple[float, float]:
    """Total normal force (N) of each finger on the target (`World.finger_forces`)."""
    return world.finger_forces()


def execute_grasp(world: World, robot, local_grasp: np.ndarray, estimated_pose: Callable[[float], np.ndarray],
                  on_frame: Callable[[], None], model: str = "full") -> GraspOutcome:
    """Run the grasp from the world's current state; see the module docstring.

    The world must already be under dynamics (the episode's transport switched to them).
    `local_grasp`: the grasp (4x4) in the object's frame; `estimated_pose(t)`: the episode's
    current estimate of the target's pose (7); `on_frame()` is called after every step that
    ends a camera frame (``world.steps % 15 == 0``). After a "failed" grasp the gripper is
    commanded open and the solver is back at its default iterations.
    """
    if model == "full":
        return _full(world, robot, local_grasp, estimated_pose, on_frame)
    if model == "fast":
        return _fast(world, robot, local_grasp, estimated_pose, on_frame)
    raise ValueError(f"unknown grasp model {model!r}; expected one of {MODELS}")


def _step(world: World, on_frame) -> bool:
    """One physics step of the grasp: False on an unwanted contact; the frame's perception."""
    world.step(1)
    if unwanted_contact(world):
        return False
    if world.steps % STEPS_PER_FRAME == 0:
        on_frame()
    return True


def _lift_ended(world: World, robot, grasp_time, steps: int) -> GraspOutcome:
    """The lift ran to its end under physics: success if lifted and held, else a failure."""
    if world.target_height() > LIFT_SUCCESS and held(world):
        return GraspOutcome("success", grasp_time, steps)
    return _after_failure(world, robot, steps)


def _after_failure(world: World, robot, steps: int) -> GraspOutcome:
    """A failed grasp: open, back to the default solver; knocked over if the target lies."""
    robot.gripper.open()
    world.set_solver_iterations(DEFAULT_SOLVER_ITERATIONS)
    if world.target_knocked_over():
        return GraspOutcome("knocked_over", None, steps)
    return GraspOutcome("failed", None, steps)


def _full(world: World, robot, local_grasp, estimated_pose, on_frame) -> GraspOutcome:
    w = world
    w.set_solver_iterations(GRASP_SOLVER_ITERATIONS)
    g = GraspExecution(robot, local_grasp, estimated_pose, w.time)
    grasp_time, steps = None, 0
    while True:
        phase = g.step(w.time + PHYSICS_DT)
        steps += 1
        if not _step(w, on_frame):
            return GraspOutcome("collision", None, steps)
        if phase == "lift" and grasp_time is None and w.target_height() > LIFT_SUCCESS:
            grasp_time = w.time
        if phase == "done":
            break
        if phase in ("approach", "close") and w.target_knocked_over():
            return GraspOutcome("knocked_over", None, steps)
    return _lift_ended(w, robot, grasp_time, steps)


def _fast(world: World, robot, local_grasp, estimated_pose, on_frame) -> GraspOutcome:
    w = world
    g = GraspExecution(robot, local_grasp, estimated_pose, w.time)
    target = TargetFrame(w)
    solver = SolverIterations(w)
    grasp_time, steps = None, 0
    touched = False  # has a robot link touched the target yet?
    lift_from = None  # the target's height when the lift began
    carried: list[tuple] = []  # during the lift: the target's pose in the TCP link's frame, step by step
    while True:
        t = w.time + PHYSICS_DT
        phase = g.phase(t)
        if touched or phase != "approach" or steps % CONTROL_EVERY == 0:
            g.step(t)
        solver.set(CONTACT_SOLVER_ITERATIONS if touched or phase == "lift" else FAST_SOLVER_ITERATIONS)
        steps += 1
        if not _step(w, on_frame):
            return GraspOutcome("collision", None, steps)
        if not touched:
            touched = w.robot_touches_target()
        if phase == "lift":
            height = target.height()
            if lift_from is None:
                lift_from = height
            if grasp_time is None and height > LIFT_SUCCESS:
                grasp_time = w.time
            carried.append(w.target_in_tcp_frame())
            settled = (t - g.t_start - APPROACH_TIME - CLOSE_TIME) / LIFT_TIME >= LIFT_SETTLE
            if settled and height - lift_from > LIFT_PROBE and _steady(carried) and min(side_forces(w)) >= HOLD_FORCE:
                # off the belt and held without slipping: the rest of the lift carries it rigidly
                return _carry(w, robot, g, carried[-1], target, grasp_time, steps)
        if phase == "done":
            break
        if phase in ("approach", "close") and target.knocked_over():
            return GraspOutcome("knocked_over", None, steps)
    return _lift_ended(w, robot, grasp_time, steps)


def _carry(world: World, robot, g: GraspExecution, carried: tuple, target, grasp_time, steps) -> GraspOutcome:
    """The rest of the lift, kinematically: the arm at the controller's command, the target
    carried at its pose in the gripper, step by step until it is 3 cm up (its grasp time),
    then every `SWEEP_EVERY` steps to the lift's end; an unwanted contact on the way is a
    collision. Leaves the world there (the episode ends either way)."""
    end = int(round((g.t_start + APPROACH_TIME + CLOSE_TIME + LIFT_TIME) / PHYSICS_DT))  # the lift's last step
    lag = _lift_lag(world, robot, g)
    k = world.steps
    while k < end:
        k = min(k + (1 if grasp_time is None else SWEEP_EVERY), end)
        t = k * PHYSICS_DT
        g.step(t)
        robot.set_joints(g.q_last)
        world.carry_target(carried)
        if unwanted_contact(world):
            return GraspOutcome("collision", None, steps)
        if grasp_time is None and target.height() > LIFT_SUCCESS:
            grasp_time = round((t + lag) / PHYSICS_DT) * PHYSICS_DT
    if grasp_time is None:  # the command never took it 3 cm up (an IK failure: cannot happen on a 10 cm lift)
        return _after_failure(world, robot, steps)
    return GraspOutcome("success", grasp_time, steps)


def _lift_lag(world: World, robot, g: GraspExecution) -> float:
    """How far (s) the arm's TCP lags behind the lift's command now: the time at which the
    command was at the TCP's present height. The carried lift runs on the command, so the
    target's 3 cm crossing is delayed by this lag (a joint servo's tracking is a lag)."""
    z0 = g.lift_from[2, 3]
    f = min(max((robot.tcp_pose()[0][2] - z0) / LIFT_HEIGHT, 0.0), 1.0)
    s = 0.5 - math.sin(math.asin(1.0 - 2.0 * f) / 3.0)  # inverse of the smoothstep 3s^2 - 2s^3
    return max(0.0, world.time - (g.t_start + APPROACH_TIME + CLOSE_TIME + s * LIFT_TIME))


def _steady(carried: list[tuple]) -> bool:
    """Has the target kept its pose in the gripper over the last `STEADY_STEPS` steps (moved
    less than `STEADY_SHIFT` m and turned less than `STEADY_TURN` rad)?"""
    if len(carried) <= STEADY_STEPS:
        return False
    (p0, q0), (p1, q1) = carried[-1 - STEADY_STEPS], carried[-1]
    shift = math.dist(p0, p1)
    dot = min(1.0, abs(sum(a * b for a, b in zip(q0, q1))))
    return shift < STEADY_SHIFT and 2.0 * math.acos(dot) < STEADY_TURN


__all__ = ["GraspOutcome", "MODELS", "execute_grasp", "held", "side_forces", "unwanted_contact"]
