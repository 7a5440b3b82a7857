"""The episode clock: every computation is charged, and the world advances by the charge.

`virtual` (default) charges from a frozen cost model, so a trial's rows are identical on any
machine, at any load, with any number of workers; `wall` charges measured seconds, as the
paper's "realistic timing" did. The motion planner's budget is enforced in the same clock:
under `virtual`, planning stops when the charged cost of its collision checks reaches T_T.

Cost model calibration (`dgbench calibrate` prints the measurements on the machine at hand).
The constants below were measured once on the development machine (2-core x86-64, PyBullet
3.2.7, Python 3.11) and frozen; changing any of them changes the benchmark version:

- collision check: resetting the 6 joints and querying the arm against 5 boxes (with AABB
  pruning) and itself, measured 75-105 µs; frozen at 100 µs.
- IK solve: the closed-form UR5 IK with all 8 branches, 47 µs.
- predictor call: frozen at 200 µs per call (a batch of look-aheads is one call); the learned
  predictor (numpy forward pass) measured 125-300 µs for one look-ahead and 280-550 µs for
  81 on the loaded development machine, the constant-velocity fit 30-50 µs.
- agent decision: a flat observation and a small MLP/LSTM forward pass, frozen at 1 ms.
- grasp planning overhead beyond its IK solves and checks: 50 µs.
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
    """Seconds charged per operation under the virtual clock."""

    collision_check: float = 100e-6
    ik_solve: float = 47e-6
    predictor_call: float = 200e-6
    agent_decision: float = 1e-3
    grasp_planning: float = 50e-6

    @property
    def version(self) -> str:
        """Short digest of the constants: part of the benchmark version."""
        return hashlib.sha256(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:8]

    def checks_for(self, seconds: float) -> int:
        """How many collision checks fit in a planning budget of `seconds`."""
        return int(seconds / self.collision_check + 1e-9)


COST_MODEL = CostModel()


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
