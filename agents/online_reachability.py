"""The paper's Online-reachability baseline: of the IK-valid segment centres, the most reachable one.

As ``online_ik``, the poses at the centres of ``segments`` (N = 3) equal segments of [0, 8] s
are predicted and their grasp IK computed (all of them). For each centre with an IK, the
motion planner is tried ``attempts`` (M) times with budget T_T = ``reach_budget`` towards it
(`Tools.plan`: from the arm's configuration to the grasp at that look-ahead; the plans are
not executed), and its reachability is

    R = 1 - sum_i t_i / (M T_T),

t_i the planning time of attempt i, T_T for an attempt that fails (it spent the whole budget),
so R = 0 when every attempt fails. The look-ahead of the largest R is chosen; ties go to the
farther look-ahead (so that all-zero reachabilities fall back to Online-IK's choice). No IK
anywhere: the nearest centre, as ``online_ik``. The time budget of the iteration's own plan
is the grid search's (``time_budget``, default from its tuned file).

M is not given in the paper; ``attempts = 3`` is our choice: a few draws of the sampling
planner, so that one lucky or unlucky plan does not decide alone, at a worst case of N·M·T_T
of planning per iteration (9 s at T_T = 1 s), all of it charged. ``reach_budget`` defaults to
the iteration's time budget (the paper's "given a time budget T_T" names no other).

Every prediction, IK and planning attempt goes through the metered tools, so the clock
charges them: this agent is slow by construction, as the paper's was.
"""

from __future__ import annotations

import math

from dgbench.api import TIME_BUDGET_RANGE, Agent, MetaParams, Observation, PlanOutcome, Tools
from dgbench_agents.online_ik import grid_time_budget, ik_candidates, segment_centres


def reachability(outcomes: list[PlanOutcome], budget: float) -> float:
    """The paper's R of M planning attempts with budget `budget` (> 0): a failed attempt counts
    the whole budget; a success its time (at most the budget)."""
    if not outcomes:
        raise ValueError("reachability of no attempts")
    spent = sum(min(max(o.time, 0.0), budget) if o.success else budget for o in outcomes)
    return 1.0 - spent / (len(outcomes) * budget)


def measure(tools: Tools, look_ahead: float, attempts: int, budget: float) -> float:
    """R of `look_ahead`: `attempts` metered plans with `budget`."""
    return reachability([tools.plan(look_ahead, budget) for _ in range(attempts)], budget)


class OnlineReachabilityAgent(Agent):
    """Of N segment centres with a grasp IK, the one most reachable in M plans (paper: Online-reachability)."""

    name = "online_reachability"

    def __init__(self, segments: int = 3, attempts: int = 3, time_budget: float | None = None,
                 reach_budget: float | None = None, tuned: str | None = None, allow_stale: bool = False) -> None:
        self.centres = segment_centres(segments)
        if isinstance(attempts, bool) or not isinstance(attempts, int) or attempts < 1:
            raise ValueError(f"attempts={attempts!r}: expected a positive integer")
        self.attempts = attempts
        self.time_budget = grid_time_budget(time_budget, tuned, allow_stale)
        self.reach_budget = self.time_budget if reach_budget is None else float(reach_budget)
        if not (math.isfinite(self.reach_budget) and 0.0 < self.reach_budget <= TIME_BUDGET_RANGE[1]):
            raise ValueError(f"reach_budget={self.reach_budget!r}: expected seconds in (0, {TIME_BUDGET_RANGE[1]:g}] "
                             "(R divides by it)")

    @classmethod
    def reads(cls) -> str:
        from dgbench_agents.grid_search import GridSearchAgent

        return f"the time budget of {GridSearchAgent.reads()}"

    def act(self, obs: Observation) -> MetaParams:
        candidates = ik_candidates(obs.tools, self.centres, all_of_them=True)  # farthest first
        if not candidates:
            return MetaParams(self.centres[0], self.time_budget)
        scores = [(measure(obs.tools, la, self.attempts, self.reach_budget), la) for la in candidates]
        return MetaParams(max(scores)[1], self.time_budget)
