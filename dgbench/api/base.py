"""The agent protocol: told about an episode, then asked for meta-parameters each iteration."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

from .episode_info import EpisodeInfo
from .observation import Observation
from .params import MetaParams


class Agent(ABC):
    """Base class of dgbench agents (a plain class with the same methods and ``name`` works too).

    Lifecycle: ``__init__(**params)`` once per worker (keyword parameters, from
    ``--param k=v``); per episode ``reset(info)`` then ``act(obs)`` once per iteration, in a
    process forked for that episode (so each episode starts from the agent as built);
    ``close()`` once at the end. ``act`` must return a `MetaParams`; what is out of range
    is clipped and counted, what is not finite is an error (see `dgbench.api.sanitize`).
    Every tool called through ``obs.tools`` is charged to the episode clock, and so is each
    decision: the virtual clock charges it a constant, and `dgbench run` holds the agent's own
    computation to an allowance per decision (docs/sandbox.md); the wall clock charges the
    measured time.
    """

    name: ClassVar[str] = ""

    def reset(self, info: EpisodeInfo) -> None:
        """Starts an episode; seed any randomness from ``info.seed`` here."""

    @abstractmethod
    def act(self, obs: Observation) -> MetaParams:
        """The meta-parameters for the current iteration (``obs.latest``)."""

    def close(self) -> None:
        """Releases resources (models, processes) after the last episode."""

    @classmethod
    def reads(cls) -> str:
        """What the agent loads by default (a tuned file, a checkpoint) and whether it is there,
        for ``dgbench list-agents``; "" when it loads nothing."""
        return ""
