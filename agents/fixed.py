"""Fixed meta-parameters for the whole episode: the paper's Grid-search (2 s, 1 s) and BO (0.82 s, 0.78 s)."""

from __future__ import annotations

import math

from dgbench.api import LOOK_AHEAD_RANGE, TIME_BUDGET_RANGE, Agent, MetaParams, Observation


def _in_range(name: str, value: float, bounds: tuple[float, float]) -> float:
    value = float(value)
    if not (math.isfinite(value) and bounds[0] <= value <= bounds[1]):
        raise ValueError(f"{name}={value} is outside [{bounds[0]:g}, {bounds[1]:g}] s")
    return value


class FixedAgent(Agent):
    """The same look-ahead and time budget at every iteration (paper: Grid-search, BO)."""

    name = "fixed"

    def __init__(self, look_ahead: float, time_budget: float) -> None:
        # Validated here, not clipped later: a fixed agent out of range is a typo in the command.
        self._params = MetaParams(
            _in_range("look_ahead", look_ahead, LOOK_AHEAD_RANGE),
            _in_range("time_budget", time_budget, TIME_BUDGET_RANGE),
        )

    def act(self, obs: Observation) -> MetaParams:
        return self._params
