"""The grasp planner (paper, Sec. "Grasp Planner"): which of the object's 5 grasps to aim for.

Keep the previous iteration's grasp if it still has a valid IK at the predicted pose;
otherwise rank the other grasps by the l2 distance from their position to the current
end-effector position and take the first with a valid IK. "Valid" means: the pre-grasp pose
(the grasp backed off `PRE_GRASP_DISTANCE` along its approach axis) has an IK solution that is
collision free in the planning scene, and the grasp pose itself has an IK solution (so the
final approach can be executed). Every IK solve and collision check is charged to the clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import kinematics
from ..collision.planning_scene import PlanningScene
from ..geometry import quat_to_matrix
from ..scenario.grasps import Grasp
from .clock import Clock, Stopwatch

PRE_GRASP_DISTANCE = 0.08  # m: clear of the object, close enough for a short final approach


def pose_matrix(pose7) -> np.ndarray:
    """4x4 transform of a position + quaternion (x, y, z, w)."""
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(pose7[3:7])
    T[:3, 3] = pose7[:3]
    return T


def grasp_matrix(g: Grasp) -> np.ndarray:
    return pose_matrix(np.concatenate([g.position, g.orientation]))


def backed_off(T: np.ndarray, distance: float) -> np.ndarray:
    """The pose moved `distance` back along its own approach (z) axis."""
    out = T.copy()
    out[:3, 3] -= distance * T[:3, 2]
    return out


@dataclass(frozen=True, eq=False)
class GraspChoice:
    index: int  # which of the object's grasps
    grasp: np.ndarray  # 4x4 world pose of the TCP at the grasp
    pre_grasp: np.ndarray  # 4x4 world pose of the TCP at the pre-grasp
    q_pre: np.ndarray  # (6,) the collision-free IK of the pre-grasp nearest the current arm


class GraspPlanner:
    def __init__(self, grasps: tuple[Grasp, ...], scene: PlanningScene, clock: Clock):
        self.grasps = grasps
        self.local = [grasp_matrix(g) for g in grasps]
        self.scene = scene
        self.clock = clock

    def world_grasps(self, object_pose7) -> list[np.ndarray]:
        T_obj = pose_matrix(object_pose7)
        return [T_obj @ G for G in self.local]

    def _ik(self, T: np.ndarray, q_ref) -> np.ndarray:
        with Stopwatch() as sw:
            sols = kinematics.ik(T, q_ref=q_ref)
        self.clock.charge("ik", self.clock.cost.ik_solve, sw.seconds)
        return sols

    def _free(self, q) -> bool:
        with Stopwatch() as sw:
            ok = self.scene.is_valid(q)
        self.clock.charge("grasp_planning", self.clock.cost.collision_check, sw.seconds)
        return ok

    def valid_ik(self, index: int, object_pose7, q_current) -> GraspChoice | None:
        """The grasp's choice at this object pose, or None if it has no valid IK."""
        T = pose_matrix(object_pose7) @ self.local[index]
        pre = backed_off(T, PRE_GRASP_DISTANCE)
        for q in self._ik(pre, q_current):
            if self._free(q):
                if len(self._ik(T, q)) == 0:
                    return None
                return GraspChoice(index, T, pre, q)
        return None

    def plan(self, object_pose7, q_current, ee_position, previous: int | None) -> GraspChoice | None:
        with Stopwatch() as sw:
            T_obj = pose_matrix(object_pose7)
            order = [] if previous is None else [previous]
            rest = [i for i in range(len(self.local)) if i != previous]
            dist = [np.linalg.norm((T_obj @ self.local[i])[:3, 3] - ee_position) for i in rest]
            order += [rest[k] for k in np.argsort(dist, kind="stable")]
        self.clock.charge("grasp_planning", self.clock.cost.grasp_planning, sw.seconds)
        for i in order:
            choice = self.valid_ik(i, object_pose7, q_current)
            if choice is not None:
                return choice
        return None
