"""The paper's Random baseline: both meta-parameters drawn uniformly from their ranges every iteration."""

from __future__ import annotations

import numpy as np

from dgbench.api import LOOK_AHEAD_RANGE, TIME_BUDGET_RANGE, Agent, EpisodeInfo, MetaParams, Observation


class RandomAgent(Agent):
    """Uniform look-ahead in [0, 8] s and time budget in [0, 4] s each iteration (paper: Random)."""

    name = "random"

    def __init__(self) -> None:
        self._rng: np.random.Generator | None = None

    def reset(self, info: EpisodeInfo) -> None:
        # Seeded from the trial, so a trial's draws do not depend on the worker or on earlier trials.
        self._rng = np.random.default_rng(info.seed)

    def act(self, obs: Observation) -> MetaParams:
        if self._rng is None:
            raise RuntimeError("RandomAgent.act called before reset()")
        return MetaParams(
            look_ahead=float(self._rng.uniform(*LOOK_AHEAD_RANGE)),
            time_budget=float(self._rng.uniform(*TIME_BUDGET_RANGE)),
        )
