"""An example agent loaded from a file: ``--agent examples/heuristic_agent.py:SlowDownNearObstacles``.

It reads named observation fields only, and calls no tools:

* look-ahead: far from the target, predict far ahead (the arm needs time to get there);
  close to it, predict only a little ahead (a short prediction is more accurate);
* time budget: more planning time when obstacles are near the end-effector, where
  collision-free motions are harder to find.
"""

from __future__ import annotations

import numpy as np

from dgbench.api import Agent, MetaParams, Observation


class SlowDownNearObstacles(Agent):
    """Shorter look-ahead near the target, longer planning budget near obstacles."""

    name = "slow_down_near_obstacles"

    def __init__(
        self,
        far_look_ahead: float = 2.0,  # s, when the target is at least `far_distance` away
        near_look_ahead: float = 0.5,  # s, when the end-effector is at the target
        far_distance: float = 0.6,  # m
        budget: float = 1.0,  # s, in free space
        cluttered_budget: float = 2.5,  # s, with an obstacle within `clutter_radius`
        clutter_radius: float = 0.25,  # m
    ) -> None:
        self.far_look_ahead, self.near_look_ahead, self.far_distance = far_look_ahead, near_look_ahead, far_distance
        self.budget, self.cluttered_budget, self.clutter_radius = budget, cluttered_budget, clutter_radius

    def act(self, obs: Observation) -> MetaParams:
        now = obs.latest
        # Interpolate the look-ahead linearly in the target's distance.
        closeness = min(now.target_distance / self.far_distance, 1.0)
        look_ahead = self.near_look_ahead + closeness * (self.far_look_ahead - self.near_look_ahead)

        # Distance from the end-effector to the nearest perceived obstacle (rows are nearest first).
        positions = now.obstacles[now.obstacle_mask, :3]
        nearest = np.linalg.norm(positions - now.ee_pose[:3], axis=1).min() if len(positions) else np.inf
        budget = self.cluttered_budget if nearest < self.clutter_radius else self.budget
        return MetaParams(look_ahead=look_ahead, time_budget=budget)
