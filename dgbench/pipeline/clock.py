"""The episode clock: every computation is charged, and the world advances by the charge.

`virtual` (default) charges from a frozen cost model, so a trial's rows are identical on any
machine, at any load, with any number of workers; `wall` charges measured seconds, as the
paper's "realistic timing" did. The motion planner's budget is enforced in the same clock:
under `virtual`, planning stops when the charged cost of its collision checks reaches T_T.

Cost profiles. A cost model is a named, frozen profile; its name and constants are digested
into the benchmark version, so rows of two profiles never mix in one score:

- ``paper`` (the default from 0.3.0): what the paper's implementation would spend on each
  operation, calibrated on reference implementations written the way that system ran
  (:mod:`.reference`: a Python-driven PyBullet collision check on the benchmark's own robot and
  scenes, PyBullet's numerical IK, the predictor MLP and the LSTM actor in torch).
  ``dgbench calibrate --reference`` repeats those measurements beside the constants.
- ``fast``: the 0.2.0 constants (the benchmark's own compiled checks and closed-form IK),
  for research on how the value of meta-control changes as planners get faster:
  collision check 100 µs (resetting 6 joints and querying 5 boxes with AABB pruning measured
  75-105 µs), IK 47 µs (closed form, 8 branches), predictor call 200 µs (numpy MLP, 125-300 µs),
  agent decision 1 ms, grasp-planning overhead 50 µs.

Charges are always a count of operations times a constant, whatever the real kernel costs.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass, field

CLOCKS = ("virtual", "wall")
SUBMODULES = ("agent", "prediction", "ik", "grasp_planning", "motion_planning")


@dataclass(frozen=True)
class CostModel:
    """Seconds charged per operation under the virtual clock, under a profile name."""

    name: str = "fast"
    collision_check: float = 100e-6
    ik_solve: float = 47e-6
    predictor_call: float = 200e-6
    agent_decision: float = 1e-3
    grasp_planning: float = 50e-6

    @property
    def version(self) -> str:
        """Short digest of the constants: part of the benchmark version."""
        return hashlib.sha256(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:8]

    @property
    def label(self) -> str:
        """``name-digest``, as it enters the benchmark version."""
        return f"{self.name}-{self.version}"

    def checks_for(self, seconds: float) -> int:
        """How many collision checks fit in a planning budget of `seconds`."""
        return int(seconds / self.collision_check + 1e-9)


# The paper profile's constants: the medians of the reference implementations (see
# `.reference` for the measurements and the command that repeats them).
PAPER = CostModel(name="paper", collision_check=400e-6, ik_solve=850e-6, predictor_call=140e-6,
                  agent_decision=220e-6, grasp_planning=40e-6)
FAST = CostModel(name="fast")
PROFILES = {"paper": PAPER, "fast": FAST}
DEFAULT_PROFILE = "paper"
COST_MODEL = PROFILES[DEFAULT_PROFILE]


def profile(name: str) -> CostModel:
    """The frozen cost profile called ``name``; a clear error for any other."""
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown cost profile {name!r}; expected one of {sorted(PROFILES)}") from None


@dataclass
class Clock:
    """Accumulates charges per submodule for one iteration and over the episode.

    `charge(sub, virtual_seconds, wall_seconds)` books one operation: under the virtual clock
    the modelled cost, under the wall clock the measured one. `take()` returns and resets the
    iteration's total, which the episode loop then advances the world by.
    """

    kind: str = "virtual"
    cost: CostModel = field(default_factory=CostModel)
    totals: dict = field(default_factory=lambda: {s: 0.0 for s in SUBMODULES})
    pending: float = 0.0

    def __post_init__(self):
        if self.kind not in CLOCKS:
            raise ValueError(f"unknown clock {self.kind!r}; expected one of {CLOCKS}")

    def charge(self, submodule: str, virtual_seconds: float, wall_seconds: float) -> float:
        s = virtual_seconds if self.kind == "virtual" else wall_seconds
        self.totals[submodule] += s
        self.pending += s
        return s

    def take(self) -> float:
        s, self.pending = self.pending, 0.0
        return s


class Stopwatch:
    """Measures wall time of a block (used under both clocks, for the wall charge and for
    throughput reports)."""

    def __enter__(self):
        self.start = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.seconds = time.perf_counter() - self.start
        return False
