"""Metered tools: what an agent may compute about the scene, each call paid for in episode time.

The pipeline implements `Tools` on top of its own predictor, grasp planner and motion
planner, in the planner's perceived scene (never the ground truth), and charges every call
to the episode clock before the world moves on: in the ``virtual`` clock at the cost model's
price for the operations the call made, in the ``wall`` clock the measured seconds. A tool
is therefore never free: a clever agent that asks too much runs out of time, as it would on
a real robot. Reading the clock (`now`, `time_left`) is free.

Tools are valid only inside the ``act`` call whose `Observation` carried them.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NoReturn

import numpy as np


@dataclass(frozen=True)
class PlanOutcome:
    """The result of one trial motion plan: did it succeed, and how long it took (s, <= budget)."""

    success: bool
    time: float


@dataclass(frozen=True, eq=False)
class GraspIK:
    """The grasp the grasp planner would choose for an object pose, and its IK solution.

    ``found`` is False when none of the object's grasps has an IK solution at that pose;
    then ``q`` and ``grasp_pose`` are None.
    """

    found: bool
    q: np.ndarray | None = None  # (6,) joint angles (rad)
    grasp_pose: np.ndarray | None = None  # (7,) TCP pose in the world frame


class Tools(ABC):
    """The metered tools of one decision; every method but `now`/`time_left` is charged."""

    @abstractmethod
    def now(self) -> float:
        """Simulated seconds since the episode start, including what this decision has spent. Free."""

    @abstractmethod
    def time_left(self) -> float:
        """Simulated seconds until the episode's time limit. Free."""

    @abstractmethod
    def predict(self, look_ahead: float) -> np.ndarray:
        """The target's ``(7,)`` pose predicted ``look_ahead`` s ahead (in LOOK_AHEAD_RANGE).

        Charged to the episode clock: one predictor call.
        """

    def predict_many(self, look_aheads: Sequence[float]) -> np.ndarray:
        """``(n, 7)`` predicted poses, one per look-ahead.

        Charged to the episode clock: this default makes n `predict` calls; an implementation
        may batch them and charge one batched call instead.
        """
        return np.stack([self.predict(t) for t in look_aheads]).reshape(-1, 7)

    @abstractmethod
    def grasp_ik(self, object_pose) -> GraspIK:
        """The grasp the grasp planner would choose if the target were at ``object_pose`` (7), with its IK.

        Same rule as the pipeline: the previous iteration's grasp if it still has an IK,
        else the others from the closest to the end-effector. Charged to the episode clock:
        the IK solves it made.
        """

    @abstractmethod
    def plan(self, look_ahead: float, budget: float) -> PlanOutcome:
        """Tries a motion plan from the arm's configuration to the grasp at the pose predicted ``look_ahead`` s ahead.

        The plan is not executed. Charged to the episode clock: the prediction, the grasp
        planning and the planning itself, which stops at success or when ``budget`` s
        (in TIME_BUDGET_RANGE) are spent. No grasp with an IK: ``PlanOutcome(False, 0.0)``.
        """


class ToolsUnavailable(RuntimeError):
    """An agent called a tool where there are none (tests, offline replay of logged observations)."""


class NullTools(Tools):
    """Tools that refuse every call, for observations built outside an episode."""

    def _refuse(self, call: str) -> NoReturn:
        raise ToolsUnavailable(
            f"Tools.{call} was called, but this observation has no tools (NullTools: built outside an "
            "episode, e.g. in a test or from a log); tools exist only inside the pipeline's act() call"
        )

    def now(self) -> float:
        self._refuse("now()")

    def time_left(self) -> float:
        self._refuse("time_left()")

    def predict(self, look_ahead: float) -> np.ndarray:
        self._refuse(f"predict({look_ahead!r})")

    def predict_many(self, look_aheads: Sequence[float]) -> np.ndarray:
        self._refuse("predict_many(...)")

    def grasp_ik(self, object_pose) -> GraspIK:
        self._refuse("grasp_ik(...)")

    def plan(self, look_ahead: float, budget: float) -> PlanOutcome:
        self._refuse(f"plan({look_ahead!r}, {budget!r})")


def check_seconds(name: str, value: float, value_range: tuple[float, float]) -> float:
    """A tool argument as a float in its range, else ValueError; for implementations of `Tools`."""
    v = float(value)
    if not (math.isfinite(v) and value_range[0] <= v <= value_range[1]):
        raise ValueError(f"{name}={value!r} is outside [{value_range[0]:g}, {value_range[1]:g}] s")
    return v


def check_pose(pose) -> np.ndarray:
    """A tool's pose argument as a finite ``(7,)`` float array, else ValueError."""
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (7,) or not np.all(np.isfinite(p)):
        raise ValueError(f"expected a finite pose of shape (7,), got shape {p.shape}")
    return p
