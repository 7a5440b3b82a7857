"""The paper's Online-IK baseline: the farthest look-ahead whose predicted pose has a grasp with an IK.

Each iteration the predictable range [0, 8] s is split into ``segments`` (N = 3, the paper's
choice) equal segments; the target's poses are predicted at their centres (4/3, 4, 20/3 s for
N = 3) in one batched call, and the look-ahead of the farthest centre whose pose has a grasp
with a collision-free IK (the pipeline's own grasp planner, `Tools.grasp_ik`) is chosen: a far
pose reserves time for motion and grasp planning. The IK is tried from the farthest centre
inwards and stops at the first that has one, which chooses exactly what computing all N
would, for less clock. The time budget is the grid search's (read from its tuned file, see the
``grid_search`` agent), unless ``time_budget`` is given.

When no centre has an IK (the paper does not say what then), the nearest centre is taken:
the shortest, most accurate prediction; the pipeline then finds no grasp either and the arm
keeps its current motion.

Every prediction and IK goes through the metered tools, so the clock charges them.
"""

from __future__ import annotations

import math

from dgbench.api import LOOK_AHEAD_RANGE, TIME_BUDGET_RANGE, Agent, MetaParams, Observation, Tools, tuned_pair


def segment_centres(segments: int) -> tuple[float, ...]:
    """The centres of `segments` equal segments of the predictable range, nearest first."""
    if isinstance(segments, bool) or not isinstance(segments, int) or segments < 1:
        raise ValueError(f"segments={segments!r}: expected a positive integer")
    low, high = LOOK_AHEAD_RANGE
    width = (high - low) / segments
    return tuple(low + (k + 0.5) * width for k in range(segments))


def grid_time_budget(time_budget: float | None, tuned: str | None, allow_stale: bool) -> float:
    """`time_budget` if given (checked), else the grid search's tuned one."""
    if time_budget is None:
        try:
            return tuned_pair("grid_search", tuned, allow_stale).time_budget
        except ValueError as e:
            raise ValueError(f"{e} (or give the time budget: --param time_budget=SECONDS)") from None
    t = float(time_budget)
    if not (math.isfinite(t) and TIME_BUDGET_RANGE[0] <= t <= TIME_BUDGET_RANGE[1]):
        raise ValueError(f"time_budget={time_budget!r} is outside [{TIME_BUDGET_RANGE[0]:g}, {TIME_BUDGET_RANGE[1]:g}] s")
    return t


def ik_candidates(tools: Tools, centres: tuple[float, ...], all_of_them: bool) -> list[float]:
    """The centres whose predicted pose has a grasp IK, farthest first; with `all_of_them`
    False only the first found (or none)."""
    poses = tools.predict_many(list(centres))
    found = []
    for look_ahead, pose in sorted(zip(centres, poses), key=lambda c: -c[0]):
        if tools.grasp_ik(pose).found:
            found.append(look_ahead)
            if not all_of_them:
                break
    return found


class OnlineIKAgent(Agent):
    """Farthest of N segment centres in [0, 8] s with a grasp IK; time budget from the grid search (paper: Online-IK)."""

    name = "online_ik"

    def __init__(self, segments: int = 3, time_budget: float | None = None, tuned: str | None = None,
                 allow_stale: bool = False) -> None:
        self.centres = segment_centres(segments)
        self.time_budget = grid_time_budget(time_budget, tuned, allow_stale)

    @classmethod
    def reads(cls) -> str:
        from dgbench_agents.grid_search import GridSearchAgent

        return f"the time budget of {GridSearchAgent.reads()}"

    def act(self, obs: Observation) -> MetaParams:
        found = ik_candidates(obs.tools, self.centres, all_of_them=False)
        return MetaParams(found[0] if found else self.centres[0], self.time_budget)
