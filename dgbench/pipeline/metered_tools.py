"""The metered tools an agent may call inside `act`, implemented on the pipeline's own parts.

Every call books its cost on the episode clock (the same charges the pipeline's own
prediction, grasp planning and motion planning pay), so the world moves on by it once the
iteration's computation is over.
"""

from __future__ import annotations

import numpy as np

from ..api import LOOK_AHEAD_RANGE, TIME_BUDGET_RANGE, GraspIK, PlanOutcome, Tools, check_pose, check_seconds
from ..geometry import matrix_to_quat
from .clock import Clock, Stopwatch
from .grasp_planner import GraspPlanner
from .motion_planner import plan
from .perception import PoseHistory
from .predictor import Predictor


class MeteredTools(Tools):
    def __init__(self, *, clock: Clock, predictor: Predictor, history: PoseHistory, world_time: float,
                 grasp_planner: GraspPlanner, q_current: np.ndarray, ee_position: np.ndarray,
                 previous_grasp: int | None, time_cap: float):
        self.clock = clock
        self.predictor = predictor
        self.history = history
        self.world_time = world_time
        self.gp = grasp_planner
        self.q = q_current
        self.ee = ee_position
        self.previous = previous_grasp
        self.cap = time_cap

    def now(self) -> float:
        return self.world_time + self.clock.pending

    def time_left(self) -> float:
        return max(self.cap - self.now(), 0.0)

    def predict_many(self, look_aheads) -> np.ndarray:
        la = np.array([check_seconds("look_ahead", t, LOOK_AHEAD_RANGE) for t in np.atleast_1d(look_aheads)])
        return predict_charged(self.clock, self.predictor, self.history, self.now(), la)

    def predict(self, look_ahead: float) -> np.ndarray:
        return self.predict_many([look_ahead])[0]

    def grasp_ik(self, object_pose) -> GraspIK:
        pose = check_pose(object_pose)
        choice = self.gp.plan(pose, self.q, self.ee, self.previous)
        if choice is None:
            return GraspIK(False)
        g = choice.grasp
        return GraspIK(True, choice.q_pre.copy(), np.concatenate([g[:3, 3], matrix_to_quat(g[:3, :3])]))

    def plan(self, look_ahead: float, budget: float) -> PlanOutcome:
        budget = check_seconds("budget", budget, TIME_BUDGET_RANGE)
        pose = self.predict(look_ahead)
        choice = self.gp.plan(pose, self.q, self.ee, self.previous)
        if choice is None:
            return PlanOutcome(False, 0.0)
        result, charged = plan_charged(self.clock, self.gp.scene, self.q, choice.q_pre, budget)
        return PlanOutcome(result.success, charged)


def predict_charged(clock: Clock, predictor: Predictor, history: PoseHistory, now: float, look_aheads) -> np.ndarray:
    """One (batched) predictor call, charged."""
    with Stopwatch() as sw:
        poses = predictor.predict(history, now, look_aheads)
    clock.charge("prediction", clock.cost.predictor_call, sw.seconds)
    return poses


def plan_charged(clock: Clock, scene, start, goal, budget: float):
    """BiRRT within the budget (checks under the virtual clock, seconds under the wall one)."""
    if clock.kind == "virtual":
        result = plan(scene, start, goal, budget_checks=clock.cost.checks_for(budget))
        virtual = result.checks * clock.cost.collision_check
    else:
        result = plan(scene, start, goal, budget_seconds=budget)
        virtual = 0.0
    charged = clock.charge("motion_planning", virtual, result.wall_seconds)
    return result, charged
