"""Stub agents for benchmarks/sandbox_cost.py: one that only acts, one that calls a tool ten times."""

from dgbench.api import Agent, MetaParams


class JustActs(Agent):
    name = "just_acts"

    def act(self, obs):
        return MetaParams(2.0, 1.0)


class TenPredictions(Agent):
    name = "ten_predictions"

    def act(self, obs):
        for _ in range(10):
            obs.tools.predict(1.0)
        return MetaParams(2.0, 1.0)
