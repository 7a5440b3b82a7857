"""The action: two meta-parameters per iteration, their ranges, and the rule for bad values.

Rule for bad actions (`sanitize`), the same for every agent and every runner:

* ``act`` must return a :class:`MetaParams`; anything else raises :class:`AgentError`
  naming the agent and the returned type.
* Each field must be a real number (Python or NumPy int/float, not bool); a NaN or an
  infinity raises :class:`AgentError` naming the agent, the field and the value. A
  non-finite action is a bug in the agent, and guessing a value for it would hide the bug.
* A finite value outside its range is clipped into the range and flagged (``clipped=True``)
  so the runner can count it per trial. Clipping is what a policy with a Gaussian head
  needs, and counting keeps it visible.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np

from .errors import AgentError

LOOK_AHEAD_RANGE: tuple[float, float] = (0.0, 8.0)  # s, the pose predictor's predictable range
TIME_BUDGET_RANGE: tuple[float, float] = (0.0, 4.0)  # s, the motion planner's budget


def _readonly(values) -> np.ndarray:
    a = np.array(values, dtype=np.float32)
    a.setflags(write=False)
    return a


ACTION_LOW = _readonly([LOOK_AHEAD_RANGE[0], TIME_BUDGET_RANGE[0]])  # (look_ahead, time_budget)
ACTION_HIGH = _readonly([LOOK_AHEAD_RANGE[1], TIME_BUDGET_RANGE[1]])


@dataclass(frozen=True)
class MetaParams:
    """One iteration's decision: predictor look-ahead ``T_L`` and planner budget ``T_T``, in seconds.

    Not validated here, so that an out-of-range action can reach `sanitize` and be counted.
    """

    look_ahead: float
    time_budget: float

    def to_array(self) -> np.ndarray:
        """``[look_ahead, time_budget]`` as float32, the order of ACTION_LOW/HIGH."""
        return np.array([self.look_ahead, self.time_budget], dtype=np.float32)

    @classmethod
    def from_array(cls, action) -> MetaParams:
        """From a length-2 array in the order of ACTION_LOW/HIGH (e.g. a policy's output)."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,):
            raise ValueError(f"MetaParams.from_array: expected shape (2,), got {a.shape}")
        return cls(float(a[0]), float(a[1]))


_RANGES = (("look_ahead", LOOK_AHEAD_RANGE), ("time_budget", TIME_BUDGET_RANGE))


@dataclass(frozen=True)
class RejectedAction:
    """What ``act`` returned, already refused by this rule where the agent ran (its own process,
    `dgbench.isolation`): `sanitize` raises the same error as it would have in-process."""

    message: str


def sanitize(params: object, agent_name: str) -> tuple[MetaParams, bool]:
    """Applies the module's rule to what ``act`` returned: (usable MetaParams of floats, clipped?)."""
    if isinstance(params, RejectedAction):
        raise AgentError(agent_name, params.message)
    if not isinstance(params, MetaParams):
        raise AgentError(
            agent_name, f"act() returned {type(params).__module__}.{type(params).__qualname__}, expected MetaParams"
        )
    values, clipped = [], False
    for field, (low, high) in _RANGES:
        value = getattr(params, field)
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            kind = type(value).__qualname__
            raise AgentError(agent_name, f"act() returned {field}={value!r} of type {kind}, expected a number")
        value = float(value)
        if not math.isfinite(value):
            raise AgentError(agent_name, f"act() returned {field}={value} (not finite)")
        bounded = min(max(value, low), high)
        clipped |= bounded != value
        values.append(bounded)
    return MetaParams(*values), clipped
