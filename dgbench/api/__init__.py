"""The agents API: everything an agent (built-in or plugin) may import, and nothing of the simulator.

An agent is a class with ``reset(info: EpisodeInfo)`` and ``act(obs: Observation) -> MetaParams``
(subclass `Agent`), registered under the entry-point group ``dgbench.agents`` or loaded from
``path/to/file.py:ClassName`` (the host's side of that, finding and building agents, is
`dgbench.plugins`). It sees the paper's state for the last 5 iterations
(`Observation`, layout in `dgbench.api.observation`) and may call metered `Tools`
(``obs.tools``), every call charged to the episode clock.
"""

from .base import Agent
from .episode_info import EpisodeInfo, GraspSearch
from .errors import AgentError
from .label import agent_label
from .observation import (
    FLAT_DIM,
    HISTORY,
    MAX_OBSTACLES,
    OBS_DIM,
    OBS_LAYOUT,
    OBS_SHAPE,
    OBSTACLE_DIM,
    IterationState,
    Observation,
    pad_obstacles,
)
from .params import ACTION_HIGH, ACTION_LOW, LOOK_AHEAD_RANGE, TIME_BUDGET_RANGE, MetaParams, sanitize
from .tools import GraspIK, NullTools, PlanOutcome, Tools, ToolsUnavailable, check_pose, check_seconds
from .tuned import Tuned, TunedFileError, tuned_pair

__all__ = [
    "ACTION_HIGH",
    "ACTION_LOW",
    "FLAT_DIM",
    "HISTORY",
    "LOOK_AHEAD_RANGE",
    "MAX_OBSTACLES",
    "OBS_DIM",
    "OBS_LAYOUT",
    "OBS_SHAPE",
    "OBSTACLE_DIM",
    "TIME_BUDGET_RANGE",
    "Agent",
    "AgentError",
    "EpisodeInfo",
    "GraspIK",
    "GraspSearch",
    "IterationState",
    "MetaParams",
    "NullTools",
    "Observation",
    "PlanOutcome",
    "Tools",
    "ToolsUnavailable",
    "Tuned",
    "TunedFileError",
    "agent_label",
    "check_pose",
    "check_seconds",
    "pad_obstacles",
    "sanitize",
    "tuned_pair",
]
