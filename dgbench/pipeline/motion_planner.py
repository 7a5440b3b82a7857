"""BiRRT (OMPL's RRTConnect) in the UR5's joint space, under a budget of collision checks.

The search space is R^6 with every joint in [-pi, pi] (no wrap-around). A configuration is
valid when :meth:`PlanningScene.is_valid` says so; an edge (straight segment in joint space)
is valid when every configuration on it at :data:`RESOLUTION` is: an edge from ``a`` to ``b``
is checked at ``a + (b - a) k / n`` for ``k = 1..n``, ``n = ceil(max_j |b_j - a_j| / RESOLUTION)``
(at least 1), i.e. no joint moves more than 0.05 rad between checked configurations. The end
point is checked first, then the interior in bisection order (collisions are found sooner);
configurations the planner has already checked in this call (tree vertices, start, goal) are
remembered and not checked or charged again.

Budget and termination. Cost is counted in collision checks (one ``is_valid`` call each),
which the caller's cost model turns into seconds (virtual clock); ``budget_seconds`` instead
stops on the wall clock. Planning stops as soon as RRTConnect connects its trees (success),
or when the budget is spent (failure). The budget is exact: once ``budget_checks`` checks
have been charged, every further check is refused *without* being made (reported invalid),
so the edge being checked fails and OMPL stops at its next termination test; a failed plan
is charged exactly ``budget_checks``. A budget of 0 fails at once without planning. The start
and the goal are checked first (charged); either invalid fails at once. Success stops there
and returns the path; the remaining budget (up to ``shortcut_checks``) then goes to greedy
shortcutting, charged too, so ``PlanResult.checks <= budget_checks`` always.

Shortcutting: from each kept vertex, connect to the farthest later vertex whose straight
edge is valid (tried from the last vertex backwards); deterministic, no randomness. An edge
refused for lack of budget keeps the original path from there on.

Determinism. OMPL's random generator is process-global and seeds every sampler from one
sequence; :func:`seed_ompl` seeds it, once, before the process first uses OMPL. With equal
seeds and equal sequences of :func:`plan` calls (in check-budget mode) the paths are
identical. A trial therefore plans in a fresh process whose first act is ``seed_ompl``.
"""

from __future__ import annotations

import math
import operator
import time
from dataclasses import dataclass

import numpy as np
from numba import njit
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from ..collision.planning_scene import PlanningScene
from ..kinematics import JOINT_LOWER, JOINT_UPPER
from ..seeding import derive_seed

RESOLUTION = 0.05  # rad: largest joint step between checked configurations of an edge
# RRTConnect's extension length (joint-space Euclidean norm, rad). OMPL's default would be
# 0.2 * the space's diameter = 3.08 rad. Over 120 problems in 5-block scenes the checks to a
# first path were alike for 0.3 to 3 rad (heavy tails dominate); 0.5 had among the lowest
# means and keeps a failing extension cheap.
RANGE = 0.5
SHORTCUT_CHECKS = 400  # most checks spent on shortcutting a found path (within the budget)

ou.setLogLevel(ou.LOG_WARN)  # RRTConnect prints INFO lines for every solve otherwise


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class PlanResult:
    """The outcome of one :func:`plan` call.

    ``checks`` is what the call charged (planning and shortcutting). ``status``: "success",
    "budget_exhausted", "zero_budget", "start_invalid", "goal_invalid".
    """

    success: bool
    path: np.ndarray | None  # (n, 6), path[0] = start, path[-1] = goal
    checks: int
    wall_seconds: float
    status: str = "success"
    planner_checks: int = 0  # of ``checks``: before the path was found
    raw_waypoints: int = 0  # vertices of RRTConnect's path before shortcutting


# --------------------------------------------------------------------------- seeding


@dataclass
class _OmplRngState:
    """Mirror of OMPL's process-global seed generator (which Python cannot query)."""

    seed: int | None = None
    used: bool = False


# Module-level on purpose: it mirrors state that OMPL keeps per process (inherited by fork).
_OMPL_RNG = _OmplRngState()


def ompl_seed_for(seed: int) -> int:
    """The 32-bit, non-zero OMPL seed used for a dgbench seed."""
    return derive_seed("ompl", int(seed)) % (2**32 - 1) + 1


def seed_ompl(seed: int) -> int:
    """Seed OMPL's process-global generator; returns the OMPL seed set.

    Must come before the process first plans. Calling again with the same seed is a no-op;
    a different seed, or any seed after :func:`plan` ran in this process (or in the parent
    it was forked from), raises RuntimeError: OMPL would silently ignore it for the samplers
    already seeded, and runs would not be reproducible.
    """
    value = ompl_seed_for(seed)
    state = _OMPL_RNG
    if state.seed is not None:
        if state.seed != value:
            raise RuntimeError(
                f"OMPL is already seeded in this process (dgbench seed -> {state.seed}); cannot reseed "
                f"with {seed}: plan each trial in a fresh process"
            )
        return value
    if state.used:
        raise RuntimeError(
            "OMPL has already been used in this process (an unseeded plan); seed_ompl must come first: "
            "plan each trial in a fresh process (forked from one that never planned) that seeds first"
        )
    ou.RNG.setSeed(value)
    if ou.RNG.getSeed() != value:
        raise RuntimeError(f"OMPL did not accept seed {value}")
    state.seed = value
    return value


def ompl_seeded() -> int | None:
    """The OMPL seed of this process, or None if :func:`seed_ompl` was not called."""
    return _OMPL_RNG.seed


# --------------------------------------------------------------------------- edges


def edge_configurations(a, b, resolution: float = RESOLUTION) -> np.ndarray:
    """Configurations checked on the edge a -> b: ``a + (b - a) k / n``, k = 1..n, in order."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.shape != (6,) or b.shape != (6,):
        raise ValueError(f"an edge joins two configurations of shape (6,), got {a.shape} and {b.shape}")
    return _edge_configurations(a, b, float(resolution))


@njit(cache=True, nogil=True)
def _edge_configurations(a, b, resolution):
    # Compiled (the planner's most frequent call, ~15 us in numpy): numpy's own operations
    # in its order, a + (b - a) * (k / n), rounded alike (no fused multiply-add), so the
    # same bits; the end point exact.
    d = 0.0
    for j in range(6):
        step = abs(b[j] - a[j])
        if not math.isfinite(step):  # numpy's max would be nan or inf, and ceil would raise
            raise ValueError("an edge end point is not finite")
        d = max(d, step)
    n = max(1, math.ceil(d / resolution))
    out = np.empty((n, 6))
    for i in range(n - 1):
        k = (i + 1.0) / n
        for j in range(6):
            out[i, j] = a[j] + (b[j] - a[j]) * k
    out[n - 1] = b
    return out


def _bisection_order(n: int) -> np.ndarray:
    """Indices 0..n-1 with the last first, then the interior by repeated halving."""
    order = [n - 1]
    queue = [(0, n - 2)]
    while queue:
        lo, hi = queue.pop(0)
        if lo > hi:
            continue
        mid = (lo + hi) // 2
        order.append(mid)
        queue.append((lo, mid - 1))
        queue.append((mid + 1, hi))
    return np.array(order)


def check_edge(scene: PlanningScene, a, b, resolution: float = RESOLUTION) -> bool:
    """Whether the edge a -> b is valid (a itself not checked); every check counted in ``scene``."""
    qs = edge_configurations(a, b, resolution)
    return all(scene.is_valid(qs[i]) for i in _bisection_order(len(qs)))


class _BudgetedChecker:
    """Validity of states and edges for one plan call, charging a budget of checks."""

    def __init__(self, scene: PlanningScene, budget_checks: int | None, deadline: float | None, resolution: float):
        self.scene = scene
        self.budget = budget_checks
        self.deadline = deadline
        self.resolution = resolution
        self.charged = 0
        self.known: dict[bytes, bool] = {}
        self._orders: dict[int, np.ndarray] = {}

    @property
    def exhausted(self) -> bool:
        if self.budget is not None and self.charged >= self.budget:
            return True
        return self.deadline is not None and time.perf_counter() >= self.deadline

    def _check(self, q: np.ndarray) -> bool:
        if self.exhausted:
            return False  # refused, not made, not charged
        self.charged += 1
        return self.scene.is_valid(q)

    def valid(self, q: np.ndarray) -> bool:
        """A state check, remembered (vertices are checked again as edge end points)."""
        key = q.tobytes()
        known = self.known.get(key)
        if known is not None:
            return known
        if self.exhausted:
            return False
        result = self._check(q)
        self.known[key] = result
        return result

    def edge(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Edge a -> b valid at the resolution (both end points via :meth:`valid`)."""
        if not self.valid(a):
            return False
        qs = edge_configurations(a, b, self.resolution)
        n = len(qs)
        order = self._orders.get(n)
        if order is None:
            order = self._orders[n] = _bisection_order(n)
        if not self.valid(qs[-1]):  # order[0] is the end point
            return False
        if n == 1:
            return True
        if self.deadline is not None:  # wall clock: the deadline is read before every check
            return all(self._check(qs[i]) for i in order[1:])
        # Check budget: the interior in one run of the scene's checks, cut at what is left of
        # the budget; a check refused for lack of budget fails the edge, as _check does.
        limit = n - 1 if self.budget is None else self.budget - self.charged
        if limit <= 0:
            return False
        checked, ok = self.scene.check_run(qs[order[1:]], limit)
        self.charged += checked
        return ok and checked == n - 1


def _state_array(state) -> np.ndarray:
    return np.array([state[0], state[1], state[2], state[3], state[4], state[5]])


class _MotionValidator(ob.MotionValidator):
    def __init__(self, si, checker: _BudgetedChecker) -> None:
        super().__init__(si)
        self._checker = checker

    def checkMotion(self, s1, s2, *last_valid) -> bool:  # noqa: N802 (OMPL's name)
        if last_valid:  # the (s1, s2, lastValid) overload: RRTConnect does not use it
            raise NotImplementedError("checkMotion with lastValid is not supported")
        return self._checker.edge(_state_array(s1), _state_array(s2))


# --------------------------------------------------------------------------- planning


def plan(
    scene: PlanningScene,
    start,
    goal,
    budget_checks: int | None = None,
    *,
    budget_seconds: float | None = None,
    resolution: float = RESOLUTION,
    range_: float = RANGE,
    shortcut_checks: int = SHORTCUT_CHECKS,
) -> PlanResult:
    """Plan a collision-free joint path from ``start`` to ``goal`` in ``scene``.

    Give ``budget_checks`` (virtual clock: the number of checks the time budget buys),
    ``budget_seconds`` (wall clock), or both (whichever ends first). See the module
    docstring for the termination semantics.
    """
    t0 = time.perf_counter()
    if budget_checks is None and budget_seconds is None:
        raise ValueError("plan needs budget_checks or budget_seconds")
    if budget_checks is not None:
        budget_checks = operator.index(budget_checks)  # an int: the caller floors T_T / cost
        if budget_checks < 0:
            raise ValueError(f"budget_checks must be >= 0, got {budget_checks}")
    start = np.array(start, dtype=float).reshape(6)
    goal = np.array(goal, dtype=float).reshape(6)
    if (budget_checks is not None and budget_checks == 0) or (budget_seconds is not None and budget_seconds <= 0.0):
        return PlanResult(False, None, 0, time.perf_counter() - t0, "zero_budget")

    deadline = None if budget_seconds is None else t0 + budget_seconds
    checker = _BudgetedChecker(scene, budget_checks, deadline, resolution)

    def failed(status: str) -> PlanResult:
        return PlanResult(False, None, checker.charged, time.perf_counter() - t0, status, checker.charged)

    for q, what in ((start, "start"), (goal, "goal")):
        if (q < JOINT_LOWER).any() or (q > JOINT_UPPER).any():
            return failed(f"{what}_invalid")  # outside the bounds: OMPL would reject it
        if not checker.valid(q):
            checked = q.tobytes() in checker.known  # else refused: the budget ran out first
            return failed(f"{what}_invalid" if checked else "budget_exhausted")

    raw = _rrt_connect(checker, start, goal, range_)
    if raw is None:
        return failed("budget_exhausted")
    planner_checks = checker.charged
    path = _shortcut(checker, raw, planner_checks + shortcut_checks)
    return PlanResult(True, path, checker.charged, time.perf_counter() - t0, "success", planner_checks, len(raw))


def _rrt_connect(checker: _BudgetedChecker, start: np.ndarray, goal: np.ndarray, range_: float) -> np.ndarray | None:
    """RRTConnect until its trees connect or the checker is exhausted; the path or None."""
    _OMPL_RNG.used = True
    space = ob.RealVectorStateSpace(6)
    bounds = ob.RealVectorBounds(6)
    for j in range(6):
        bounds.setLow(j, float(JOINT_LOWER[j]))
        bounds.setHigh(j, float(JOINT_UPPER[j]))
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)
    si.setStateValidityChecker(lambda state: checker.valid(_state_array(state)))
    validator = _MotionValidator(si, checker)
    si.setMotionValidator(validator)
    si.setup()
    s, g = space.allocState(), space.allocState()
    for j in range(6):
        s[j] = float(start[j])
        g[j] = float(goal[j])
    pdef = ob.ProblemDefinition(si)
    pdef.setStartAndGoalStates(s, g)
    planner = og.RRTConnect(si)
    planner.setRange(range_)
    planner.setProblemDefinition(pdef)
    planner.setup()
    status = planner.solve(ob.PlannerTerminationCondition(lambda: checker.exhausted))
    if status.getStatus() != ob.PlannerStatus.PlannerStatusType.EXACT_SOLUTION or not pdef.hasExactSolution():
        return None
    solution = pdef.getSolutionPath()
    path = np.array([_state_array(solution.getState(i)) for i in range(solution.getStateCount())])
    path[0], path[-1] = start, goal  # bit-exact ends
    return path


def _shortcut(checker: _BudgetedChecker, path: np.ndarray, limit: int) -> np.ndarray:
    """Greedy shortcutting while ``checker.charged < limit`` (and the budget lasts)."""
    if len(path) <= 2:
        return path
    budget = checker.budget
    checker.budget = limit if budget is None else min(budget, limit)
    try:
        kept = [0]
        i = 0
        while i < len(path) - 1:
            nxt = i + 1
            for j in range(len(path) - 1, i + 1, -1):
                if checker.edge(path[i], path[j]):
                    nxt = j
                    break
                if checker.exhausted:
                    break
            if checker.exhausted and nxt == i + 1:
                kept.extend(range(i + 1, len(path)))
                break
            kept.append(nxt)
            i = nxt
    finally:
        checker.budget = budget
    return path[kept]


__all__ = [
    "RANGE",
    "RESOLUTION",
    "SHORTCUT_CHECKS",
    "PlanResult",
    "check_edge",
    "edge_configurations",
    "ompl_seed_for",
    "ompl_seeded",
    "plan",
    "seed_ompl",
]
