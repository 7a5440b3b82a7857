"""Arm execution: following a retimed motion, and the final grasp (approach, close, lift).

The arm's joint motors track the `PathFollower`'s command at every physics step (position
control with the path velocity fed forward), so the arm keeps moving while the next iteration
computes. The grasp is executed when the TCP is close to the pre-grasp of the target's
current estimated pose: the TCP servoes from where it is over to the pre-grasp and then
straight in along the approach axis onto the grasp, tracking the target (IK each step, from the constant-velocity estimate of the current pose), the
gripper closes while still tracking, then the TCP rises. This is a controller, not a planner,
so its computation is not charged to the clock; its contacts are checked like any other.
"""

from __future__ import annotations

import numpy as np

from .. import kinematics
from ..sim.gripper import DEFAULT_FORCE
from ..sim.robot import MAX_JOINT_ACCELERATION, MAX_JOINT_VELOCITY, Robot
from .grasp_planner import PRE_GRASP_DISTANCE, backed_off, pose_matrix

APPROACH_TIME = 1.2  # s from where the grasp starts to the grasp
ALIGN_SHARE = 0.5  # of it spent moving over to the current pre-grasp, the rest going straight in
CLOSE_TIME = 0.7  # s: the 2F-85's full stroke is 0.53 s
LIFT_TIME = 1.0  # s
LIFT_HEIGHT = 0.10  # m
TRIGGER_DISTANCE = 0.03  # m between the TCP and the aimed-for pre-grasp that starts the grasp
TRIGGER_ANGLE = np.deg2rad(15.0)
APPROACH_REACH = 0.20  # m: farthest TCP-to-grasp distance (at the current estimate) worth approaching
GRASP_SOLVER_ITERATIONS = 200  # the gripper linkage needs them to squeeze firmly (see sim.gripper)


class PathFollower:
    """Online retiming: moves the commanded configuration along the current joint path as fast
    as the UR5's limits allow, and keeps its speed when a new path replaces the old one.

    Distances along the path are measured in seconds at full speed (a segment takes
    ``max_j |dq_j| / vmax_j`` at full speed: the slowest joint sets the pace, every joint
    stays within its velocity limit); the path speed ``u`` (a fraction of full speed) rises
    and falls at ``amax / vmax`` per second, so no joint exceeds its acceleration limit along a
    segment, and the arm brakes in time to stop at the path's end. Replanning every few
    milliseconds would otherwise mean starting from rest each time and never getting anywhere.
    Corners are taken at speed: the direction changes within one physics step, which the
    joint motors smooth out (their tracking error is what the contact checks then see).
    """

    def __init__(self, robot: Robot, vmax: float = MAX_JOINT_VELOCITY, amax: float = MAX_JOINT_ACCELERATION):
        self.robot = robot
        self.q = robot.joint_positions()
        self.u = 0.0
        self.rate = amax / vmax  # 1/s: change of u per second
        self.vmax = vmax
        self.points: list[np.ndarray] = []
        self.qd = np.zeros(6)

    def follow(self, path: np.ndarray) -> None:
        """Head for `path` (from its first point) starting from where the command is now."""
        self.points = [np.asarray(q, dtype=float) for q in path]

    def finished(self) -> bool:
        return not self.points and self.u == 0.0

    def _remaining(self) -> float:
        pts = [self.q] + self.points
        return sum(float(np.abs(b - a).max()) / self.vmax for a, b in zip(pts, pts[1:]))

    def advance(self, dt: float) -> None:
        """Advance the command by one physics step (nothing is sent to the arm)."""
        if not self.points:
            return
        brake = float(np.sqrt(2.0 * self.rate * self._remaining()))
        self.u = min(1.0, self.u + self.rate * dt, brake)
        left = self.u * dt  # seconds at full speed to travel this step
        self.qd = np.zeros(6)
        while self.points and left > 0.0:
            d = self.points[0] - self.q
            length = float(np.abs(d).max()) / self.vmax
            if length <= left:
                self.q, left = self.points.pop(0), left - length
                continue
            self.q = self.q + d * (left / length)
            self.qd = d / length * self.u
            left = 0.0
        if not self.points:
            self.u, self.qd = 0.0, np.zeros(6)

    def step(self, dt: float) -> None:
        """Advance the command by one physics step and send it to the joint motors."""
        self.advance(dt)
        self.robot.command_joints(self.q, velocity=self.qd)

    def state(self) -> tuple:
        """A copy of the follower's state, for :meth:`restore`."""
        return self.q, self.u, list(self.points), self.qd

    def restore(self, state: tuple) -> None:
        self.q, self.u, points, self.qd = state
        self.points = list(points)


def _angle_between(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def grasp_ready(tcp_pose: np.ndarray, aimed_pre_grasp: np.ndarray, grasp_now: np.ndarray) -> bool:
    """Start the grasp? The TCP (4x4) has reached the pre-grasp it was sent to (planned at the
    predicted pose), and the grasp at the target's current estimated pose is within reach of a
    short approach."""
    return (
        np.linalg.norm(tcp_pose[:3, 3] - aimed_pre_grasp[:3, 3]) < TRIGGER_DISTANCE
        and _angle_between(tcp_pose[:3, :3], aimed_pre_grasp[:3, :3]) < TRIGGER_ANGLE
        and np.linalg.norm(tcp_pose[:3, 3] - grasp_now[:3, 3]) < APPROACH_REACH
    )


def _smooth(s: float) -> float:
    """Smoothstep: zero velocity at both ends."""
    return s * s * (3 - 2 * s)


def _blend(Ta: np.ndarray, Tb: np.ndarray, s: float) -> np.ndarray:
    """Pose s of the way from Ta to Tb: linear in position, along the geodesic in rotation."""
    R = Ta[:3, :3].T @ Tb[:3, :3]
    angle = _angle_between(np.eye(3), R)
    out = Tb.copy() if s >= 1.0 else Ta.copy()
    out[:3, 3] = (1 - s) * Ta[:3, 3] + s * Tb[:3, 3]
    if 1e-9 < angle and s < 1.0:
        axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2 * np.sin(angle))
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        a = s * angle
        out[:3, :3] = Ta[:3, :3] @ (np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K)
    return out


class GraspExecution:
    """The approach-close-lift controller, stepped once per physics step.

    `object_pose(t)` gives the current estimated target pose (7); `local_grasp` is the grasp
    (4x4) in the object's frame. `step(t)` commands the arm and returns the phase name.
    """

    def __init__(self, robot: Robot, local_grasp: np.ndarray, object_pose, t_start: float):
        self.robot = robot
        self.local = local_grasp
        self.object_pose = object_pose
        self.t_start = t_start
        self.lift_from: np.ndarray | None = None
        self.q_last = robot.joint_positions()
        self.start = kinematics.fk(self.q_last)

    def phase(self, t: float) -> str:
        u = t - self.t_start
        if u < APPROACH_TIME:
            return "approach"
        if u < APPROACH_TIME + CLOSE_TIME:
            return "close"
        if u < APPROACH_TIME + CLOSE_TIME + LIFT_TIME:
            return "lift"
        return "done"

    def _servo(self, T_tcp: np.ndarray) -> None:
        sols = kinematics.ik(T_tcp, q_ref=self.q_last)
        if len(sols):
            q = sols[0]
            if np.abs(q - self.q_last).max() < 0.5:  # never jump to another IK branch mid-grasp
                self.q_last = q
        self.robot.command_joints(self.q_last, max_velocity=MAX_JOINT_VELOCITY)

    def step(self, t: float) -> str:
        phase = self.phase(t)
        u = t - self.t_start
        if phase in ("approach", "close"):
            G = pose_matrix(self.object_pose(t)) @ self.local
            pre = backed_off(G, PRE_GRASP_DISTANCE)
            s = min(u / APPROACH_TIME, 1.0)
            if s < ALIGN_SHARE:  # over to the target's current pre-grasp, clear of the object
                self._servo(_blend(self.start, pre, _smooth(s / ALIGN_SHARE)))
            else:  # then straight in along the approach axis
                self._servo(backed_off(G, PRE_GRASP_DISTANCE * (1 - _smooth((s - ALIGN_SHARE) / (1 - ALIGN_SHARE)))))
            if phase == "close":
                self.robot.gripper.close(DEFAULT_FORCE)
        elif phase == "lift":
            if self.lift_from is None:
                self.lift_from = kinematics.fk(self.q_last)
            s = min((u - APPROACH_TIME - CLOSE_TIME) / LIFT_TIME, 1.0)
            T = self.lift_from.copy()
            T[2, 3] += LIFT_HEIGHT * _smooth(s)
            self._servo(T)
        return phase


