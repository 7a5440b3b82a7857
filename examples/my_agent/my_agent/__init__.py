"""An example dgbench plugin: look ahead by about the time the arm needs to reach the target."""

from __future__ import annotations

from dgbench.api import LOOK_AHEAD_RANGE, Agent, MetaParams, Observation


class ReachTimeAgent(Agent):
    """Look-ahead = distance to the target / an assumed end-effector speed; fixed time budget."""

    name = "my_agent"

    def __init__(self, ee_speed: float = 0.3, time_budget: float = 1.0) -> None:
        if ee_speed <= 0:
            raise ValueError(f"ee_speed must be positive, got {ee_speed}")
        self.ee_speed = ee_speed  # m/s
        self.time_budget = time_budget  # s

    def act(self, obs: Observation) -> MetaParams:
        reach_time = obs.latest.target_distance / self.ee_speed
        return MetaParams(look_ahead=min(reach_time, LOOK_AHEAD_RANGE[1]), time_budget=self.time_budget)
