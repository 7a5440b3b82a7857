"""The robot-clearance check that scenario generation uses to place the start and obstacles.

It answers `dgbench.scenario.setups.RobotChecker`: is the robot at q free of itself, the ground, and
every given obstacle by at least `margin`? The margin keeps frozen trials valid under small
numerical differences (rounding in the file, another PyBullet build). Obstacle bodies are
cached by value, since generation asks about the same shelf many times.
"""

from __future__ import annotations

from typing import Sequence

import pybullet as p

from ..scenario.obstacle import Obstacle
from .bodies import create_obstacle
from .robot import Robot

MARGIN = 0.01  # m
_CACHE_LIMIT = 64


class RobotClearance:
    def __init__(self, client: int | None = None, margin: float = MARGIN):
        self.client = p.connect(p.DIRECT) if client is None else client
        self.robot = Robot(self.client)
        self.margin = margin
        self._bodies: dict[Obstacle, int] = {}

    def _body(self, o: Obstacle) -> int:
        if o not in self._bodies:
            if len(self._bodies) >= _CACHE_LIMIT:
                for b in self._bodies.values():
                    p.removeBody(b, physicsClientId=self.client)
                self._bodies.clear()
            self._bodies[o] = create_obstacle(self.client, o, visual=False)  # contact queries only
        return self._bodies[o]

    def __call__(self, q: Sequence[float], obstacles: Sequence[Obstacle]) -> bool:
        robot = self.robot
        if robot.in_collision(q, (), check_self=True, check_ground=True):
            return False
        for o in obstacles:  # every link, base and shoulder included
            if p.getClosestPoints(robot.body, self._body(o), self.margin, physicsClientId=self.client):
                return False
        return True
