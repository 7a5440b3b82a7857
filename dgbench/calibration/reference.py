"""Reference implementations of the clock's operations, written the way the paper's system ran.

The ``paper`` cost profile (:data:`dgbench.pipeline.clock.PROFILES`) charges each operation
what the paper's own implementation would spend. That implementation is not public; its kind
is (issue 16): a Python BiRRT over PyBullet collision queries, PyBullet's numerical IK, and
torch networks called one at a time. This module writes each operation that way, on the
benchmark's own robot (:class:`dgbench.sim.robot.Robot`, UR5 + Robotiq 2F-85) and scenes,
and times it. Nothing here is used by an episode: it exists to calibrate, and to be read.

- Collision check (:class:`ReferenceChecker`): one PyBullet DIRECT client with the robot, the
  obstacles and a ground plane. Set the 6 joints with ``resetJointState``; then
  ``getClosestPoints(robot, body, 0.0)``, whole body, against each obstacle and the ground
  (early exit at the first contact of a link that moves: the base and shoulder, fixed to
  the ground, are not tested against it or the obstacles, as in the benchmark's own model);
  then ``getClosestPoints`` for each of the self-collision link pairs that the benchmark's
  collision model declares (``Robot.collision_model.self_a/self_b``, 62 pairs), early exit.
  No AABB pruning, no compiled broad phase. It answers what ``PlanningScene.is_valid`` answers
  (tests/test_reference.py holds them together).
- Reference BiRRT (:func:`birrt`): OMPL's RRTConnect written in plain Python over that check:
  uniform samples in [-pi, pi]^6, nearest neighbour by joint-space Euclidean distance,
  extension step :data:`~dgbench.pipeline.motion_planner.RANGE` (0.5 rad, dgbench's planner's), the other tree
  then connects greedily towards the new vertex (RRTConnect's goal bias), trees alternate.
  An edge a -> b is checked at ``a + (b - a) k / n``, k = 1..n, ``n = ceil(max_j |b_j - a_j| /
  0.05)``, in order from a, so that no joint moves more than 0.05 rad between checks.
  Wall-clock budget, read before every check. No smoothing: its time is the time to a path.
- IK (:func:`measure_ik`): ``calculateInverseKinematics`` for the TCP pose from the current arm
  configuration (PyBullet's defaults: 20 iterations, residual 1e-4), then the accept test:
  reset the arm to the answer and compare the TCP's forward kinematics with the target
  (5 mm, 0.05 rad).
- Predictor call (:func:`measure_predictor`): the learned predictor's MLP
  (``dgbench/data/predictor_mlp.npz``, the network of :mod:`dgbench.pipeline.learned_predictor`) in torch:
  the history's features (the same numpy function the pipeline uses), one forward pass for one
  history and one look-ahead, the output decoded to a pose.
- Agent decision (:func:`measure_agent_decision`): the paper's actor (LSTM 64 over the 5
  stacked iterations, FC 64 + tanh, a linear mean; paper Sec. "Learning a Meta-controller",
  :class:`dgbench.learning.actor.Actor`, handed in by ``dgbench calibrate``: the calibration
  imports nothing of learning) in torch, one forward pass, batch of 1, from the
  observation's flat array (``FLAT_DIM`` = 565) to the two meta-parameters.
- Grasp-planning overhead (:func:`measure_grasp_planning`): :meth:`GraspPlanner.plan` on
  real grasp-planning questions with its IK solves and collision checks replaced by stubs
  that replay the answers the real ones gave: what is left is the planner's Python
  bookkeeping, which the profile charges once per call beyond its IK solves and checks.

torch is imported only by the two network measurements (episodes never import it).

Measured (``dgbench calibrate --reference``: the first 5 trials of blocks_3_6, and the first
2 of cluttered_household for the check; 2-core x86-64 development machine, PyBullet 3.2.7,
torch 2.13 CPU, Python 3.11). The machine was shared with other developers' runs (load
average 3.9-4.5 on 2 cores): the same command four times gave medians that differ by up to
1.8x, CPU time moving with wall time (contention for the cores' caches, not only waiting),
so each figure is the range of the four medians, then p10-p90 of the quietest run:

- collision check, over the configurations the reference BiRRT checked (7,000-9,500 a run):
  314-554 µs [165-417]; collision free 320-568 µs, colliding (early exit) 168-288 µs. On
  cluttered_household (20 obstacles) 457-811 µs: the check makes one whole-body query per
  obstacle (5-15 µs each for a box far from the arm, more near it), so its cost grows with
  the scene, which one constant cannot follow.
- IK, 100 iterations: 804-1458 µs [701-4153], 56 % of the grasp planner's pre-grasp poses
  accepted (three quarters of the reachable ones); PyBullet's default 20 iterations:
  325-568 µs, 17 % accepted.
- predictor call, the torch forward pass: 74-147 µs [71-118]; with the history's features and
  the decoding: 141-297 µs.
- agent decision: 128-255 µs [126-160].
- grasp-planning overhead: 36-70 µs [35-40].

The ``paper`` profile's constants (400, 850, 140, 220, 40 µs) each lie inside these ranges.

Whole plans (``python benchmarks/plan_calibration.py``: 309 problems from fixed (2, 1)
episodes on blocks_3_6 and cluttered_household, 4 s budget) are in
``results/bench/plan_calibration.json``: the two planners need about as many checks to a
first path (median ratio 1.07), and the reference's CPU time over dgbench's charge
(shortcutting included) has a median of 0.94-0.98 over both setups, 0.68-0.79 on blocks_3_6
and 1.35-1.75 on cluttered_household, where the reference check costs 1.6-2 times as much
(two runs: reference budget on the wall clock at load 6, and on CPU time at load 4.4,
``results/bench/plan_calibration_cpu_budget.json``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pybullet as p

from ..kinematics import JOINT_LOWER, JOINT_UPPER
from ..pipeline.motion_planner import RANGE, RESOLUTION
from ..scenario.obstacle import Obstacle
from ..sim.bodies import create_obstacle
from ..sim.robot import Robot

IK_POSITION_TOLERANCE = 5e-3  # m: the accept test of a numerical IK answer
IK_ANGLE_TOLERANCE = 0.05  # rad
# Iterations of PyBullet's IK. Its default, 20, accepts about a quarter of the grasp planner's
# reachable pre-grasp poses (those the closed-form IK solves) from the arm's configuration;
# 100 accepts three quarters, 200 seven eighths at twice the cost.
IK_ITERATIONS = 100
TORCH_THREADS = 1  # see _torch_threads


# --------------------------------------------------------------------------- timings


@dataclass(frozen=True)
class Timing:
    """Seconds per call of one operation: median, 10th and 90th percentiles of the wall time
    over ``n`` calls, and the median of the calling thread's CPU time (on a loaded machine the
    wall time includes waiting for a core; the CPU time does not)."""

    operation: str
    median: float
    p10: float
    p90: float
    n: int
    cpu_median: float = math.nan

    @classmethod
    def of(cls, operation: str, samples: Sequence[float], cpu: Sequence[float] = ()) -> "Timing":
        s = np.asarray(samples, dtype=float)
        if s.size == 0:
            return cls(operation, math.nan, math.nan, math.nan, 0)
        p10, med, p90 = np.percentile(s, [10, 50, 90])
        c = np.asarray(cpu, dtype=float)
        return cls(operation, float(med), float(p10), float(p90), int(s.size), float(np.median(c)) if c.size else math.nan)


@contextmanager
def _torch_threads(n: int):
    """torch's intra-op threads set to n for a measurement. One: a batch-1 forward pass gains
    nothing from a second thread, and on a loaded 2-core machine torch's spinning worker
    thread stalls it (p90 of 8-64 ms per decision measured with 2 threads)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _timed(fn: Callable[[], object], n: int) -> tuple[list[float], list[float]]:
    """Wall and thread CPU time of each of n calls (after one untimed warm-up call)."""
    fn()
    wall, cpu = [], []
    for _ in range(n):
        t0, c0 = time.perf_counter(), time.thread_time()
        fn()
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - t0)
    return wall, cpu


# --------------------------------------------------------------------------- collision check


class ReferenceChecker:
    """The paper-style collision check: robot, obstacles and a ground plane in one DIRECT client.

    :meth:`is_free` is the check (see the module docstring); every call counts in
    :attr:`checks`. With ``record=True`` each call's wall time, this thread's CPU time and the
    answer are appended to :attr:`records` as (wall seconds, CPU seconds, free): on a loaded
    machine the CPU time is close to what the check costs on an idle one, the wall time not.
    """

    def __init__(self, obstacles: Sequence[Obstacle] = (), record: bool = False) -> None:
        self.client = c = p.connect(p.DIRECT)
        self.robot = Robot(c)
        self.body = self.robot.body
        self.ground = p.createMultiBody(0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c), physicsClientId=c)
        cm = self.robot.collision_model
        self.joints = tuple(self.robot.arm_joints)
        self.moving = frozenset(cm.link_list[k] for k in cm.obstacle_links)  # tested against bodies
        self.self_pairs = tuple((cm.link_list[a], cm.link_list[b]) for a, b in zip(cm.self_a, cm.self_b))
        self.obstacle_bodies: list[int] = []
        self.checks = 0
        self.records: list[tuple[float, float, bool]] | None = [] if record else None
        self.set_obstacles(obstacles)

    def set_obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        for b in self.obstacle_bodies:
            p.removeBody(b, physicsClientId=self.client)
        self.obstacle_bodies = [create_obstacle(self.client, o) for o in obstacles]

    def is_free(self, q) -> bool:
        """Whether ``q`` is inside the joint limits and touches no obstacle, the ground or itself."""
        if self.records is None:
            self.checks += 1
            return self._free(q)
        t0, c0 = time.perf_counter(), time.thread_time()
        free = self._free(q)
        self.records.append((time.perf_counter() - t0, time.thread_time() - c0, free))
        self.checks += 1
        return free

    def _free(self, q) -> bool:
        c, body = self.client, self.body
        for j, x in zip(self.joints, q):
            if not -math.pi <= x <= math.pi:
                return False
            p.resetJointState(body, j, x, physicsClientId=c)
        moving = self.moving
        for other in (*self.obstacle_bodies, self.ground):
            for point in p.getClosestPoints(body, other, 0.0, physicsClientId=c):
                if point[3] in moving:
                    return False
        for a, b in self.self_pairs:
            if p.getClosestPoints(body, body, 0.0, linkIndexA=a, linkIndexB=b, physicsClientId=c):
                return False
        return True

    def edge_free(self, a, b, resolution: float = RESOLUTION) -> bool:
        """Every configuration of the edge a -> b at ``resolution`` (a itself excluded) is free."""
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        n = max(1, math.ceil(float(np.max(np.abs(b - a))) / resolution))
        d = b - a
        return all(self.is_free(a + d * (k / n)) for k in range(1, n + 1))

    def close(self) -> None:
        if self.client is not None:
            p.disconnect(physicsClientId=self.client)
            self.client = None  # type: ignore[assignment]

    def __enter__(self) -> "ReferenceChecker":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------- BiRRT


@dataclass(frozen=True, eq=False)
class BiRRTResult:
    """One :func:`birrt` call: ``status`` "success", "timeout", "start_invalid", "goal_invalid"."""

    success: bool
    path: np.ndarray | None  # (n, 6), start first, goal last
    checks: int
    wall_seconds: float
    status: str
    vertices: int = 0


class _Tree:
    def __init__(self, root: np.ndarray) -> None:
        self.nodes = np.empty((256, 6))
        self.nodes[0] = root
        self.parent = [-1]
        self.n = 1

    def nearest(self, q: np.ndarray) -> int:
        d = self.nodes[: self.n] - q
        return int(np.argmin(np.einsum("ij,ij->i", d, d)))

    def add(self, q: np.ndarray, parent: int) -> int:
        if self.n == len(self.nodes):
            self.nodes = np.concatenate([self.nodes, np.empty_like(self.nodes)])
        self.nodes[self.n] = q
        self.parent.append(parent)
        self.n += 1
        return self.n - 1

    def branch(self, i: int) -> list[np.ndarray]:
        """Vertices from vertex i back to the root."""
        out = []
        while i >= 0:
            out.append(self.nodes[i].copy())
            i = self.parent[i]
        return out


_TRAPPED, _ADVANCED, _REACHED = 0, 1, 2


class _Timeout(Exception):
    pass


def birrt(checker: ReferenceChecker, start, goal, budget_seconds: float, seed: int = 0, *,
          resolution: float = RESOLUTION, range_: float = RANGE,
          timer: Callable[[], float] = time.perf_counter) -> BiRRTResult:
    """RRTConnect in plain Python over ``checker`` within ``budget_seconds`` of wall time.

    See the module docstring. The start and the goal are checked first. ``timer`` is the
    clock the budget is read on: wall time by default; ``time.thread_time`` makes it this
    thread's CPU time, what the plan would take on an idle machine.
    """
    t0 = time.perf_counter()
    deadline = timer() + budget_seconds
    checks0 = checker.checks
    rng = np.random.default_rng(seed)
    start = np.array(start, dtype=float).reshape(6)
    goal = np.array(goal, dtype=float).reshape(6)

    def done(success, path, status, vertices=0):
        return BiRRTResult(success, path, checker.checks - checks0, time.perf_counter() - t0, status, vertices)

    if not checker.is_free(start):
        return done(False, None, "start_invalid")
    if not checker.is_free(goal):
        return done(False, None, "goal_invalid")

    def edge(a: np.ndarray, b: np.ndarray) -> bool:
        n = max(1, math.ceil(float(np.max(np.abs(b - a))) / resolution))
        d = b - a
        for k in range(1, n + 1):
            if timer() >= deadline:
                raise _Timeout
            if not checker.is_free(a + d * (k / n)):
                return False
        return True

    def grow(tree: _Tree, target: np.ndarray) -> int:
        i = tree.nearest(target)
        near = tree.nodes[i]
        d = target - near
        dist = float(np.sqrt(d @ d))
        reached = dist <= range_
        new = target.copy() if reached else near + d * (range_ / dist)
        if not edge(near.copy(), new):
            return _TRAPPED
        tree.add(new, i)
        return _REACHED if reached else _ADVANCED

    ta, tb = _Tree(start), _Tree(goal)  # ta grows towards the sample, tb connects to it
    a_is_start = True
    try:
        while timer() < deadline:
            sample = rng.uniform(JOINT_LOWER, JOINT_UPPER)
            if grow(ta, sample) != _TRAPPED:
                new = ta.nodes[ta.n - 1].copy()
                status = _ADVANCED
                while status == _ADVANCED:
                    status = grow(tb, new)
                if status == _REACHED:
                    from_a = ta.branch(ta.n - 1)[::-1]  # root .. new
                    from_b = tb.branch(tb.parent[tb.n - 1])  # the vertex before new .. root
                    start_half, goal_half = (from_a, from_b) if a_is_start else (from_b[::-1], from_a[::-1])
                    path = np.array(start_half + goal_half)
                    path[0], path[-1] = start, goal
                    return done(True, path, "success", ta.n + tb.n)
            ta, tb, a_is_start = tb, ta, not a_is_start
    except _Timeout:
        pass
    return done(False, None, "timeout", ta.n + tb.n)


# --------------------------------------------------------------------------- problems


@dataclass(frozen=True, eq=False)
class Problem:
    """A planning question: start, goal, obstacles."""

    start: np.ndarray
    goal: np.ndarray
    obstacles: tuple[Obstacle, ...]


def trial_problems(setup: str = "blocks_3_6", trials: int = 5, per_trial: int = 3) -> list[Problem]:
    """Grasp-approach problems on a setup's first trials, with the true obstacles.

    From the trial's start configuration to the pre-grasp configuration the grasp planner
    chooses for the target at ``per_trial`` times along its trajectory (2 s apart from 1 s),
    each goal then the start of the next, as an arm chasing the target would plan.
    """
    from ..collision.planning_scene import PlanningScene
    from ..geometry import yaw_quat
    from ..kinematics import fk
    from ..pipeline.clock import Clock
    from ..pipeline.grasp_planner import GraspPlanner
    from ..scenario.grasps import load_grasps
    from ..scenario.setups import CONVEYOR_TOP
    from ..scenario.suites import load_setup
    from ..scenario.trajectory import Trajectory

    grasps = load_grasps()
    out = []
    with PlanningScene() as scene:
        for trial in load_setup(setup).trials[:trials]:
            scene.set_obstacles(trial.obstacles)
            gp = GraspPlanner(grasps[trial.object], scene, Clock())
            traj = Trajectory(trial.trajectory, CONVEYOR_TOP)
            q = np.array(trial.robot_start, dtype=float)
            for k in range(per_trial):
                t = 1.0 + 2.0 * k
                pos, _ = traj.pose(t)
                pose = np.concatenate([pos, yaw_quat(float(traj.heading(t)) + trial.object_yaw)])
                choice = gp.plan(pose, q, fk(q)[:3, 3], None)
                if choice is None:
                    continue
                out.append(Problem(q, choice.q_pre.copy(), tuple(trial.obstacles)))
                q = choice.q_pre.copy()
    return out


# --------------------------------------------------------------------------- measurements


def measure_collision_checks(problems: Sequence[Problem], budget_seconds: float = 2.0, seed: int = 0) -> dict[str, Timing]:
    """The reference check timed on every configuration the reference BiRRT checks.

    Returns Timings "checked" (all of them: the headline), "free" and "colliding", and the
    BiRRT's own outcomes under "plans" (n = problems, median = its wall time).
    """
    with ReferenceChecker(record=True) as checker:
        plans = []
        for k, pr in enumerate(problems):
            checker.set_obstacles(pr.obstacles)
            plans.append(birrt(checker, pr.start, pr.goal, budget_seconds, seed + k).wall_seconds)
        rec = checker.records or []
    times = np.array([r[0] for r in rec])
    cpu = np.array([r[1] for r in rec])
    free = np.array([r[2] for r in rec], dtype=bool)
    return {
        "checked": Timing.of("collision check (configurations the reference BiRRT checked)", times, cpu),
        "free": Timing.of("  of them collision free", times[free], cpu[free]),
        "colliding": Timing.of("  of them colliding (early exit)", times[~free], cpu[~free]),
        "plans": Timing.of("reference BiRRT, wall time per plan", plans),
    }


def _arm_dofs(client: int, body: int, arm_joints: Sequence[int]) -> list[int]:
    """Positions of the arm joints in calculateInverseKinematics' answer (movable joints in order)."""
    movable = [j for j in range(p.getNumJoints(body, physicsClientId=client))
               if p.getJointInfo(body, j, physicsClientId=client)[2] != p.JOINT_FIXED]
    return [movable.index(j) for j in arm_joints]


def measure_ik(questions: Sequence["GraspQuestion"], iterations: int = IK_ITERATIONS) -> tuple[Timing, float]:
    """PyBullet's numerical IK + the FK accept test, per call; and the share of answers accepted.

    The targets are the grasp planner's: the pre-grasp TCP pose of each of the object's grasps
    at each question's target pose, solved from the question's arm configuration, with at
    most ``iterations`` iterations (PyBullet's default is 20; residual threshold 1e-4).
    """
    from ..geometry import matrix_to_quat
    from ..pipeline.grasp_planner import PRE_GRASP_DISTANCE, backed_off, grasp_matrix, pose_matrix

    cases = []
    for qn in questions:
        T_obj = pose_matrix(qn.pose)
        for g in qn.grasps:
            T = backed_off(T_obj @ grasp_matrix(g), PRE_GRASP_DISTANCE)
            cases.append((qn.q.tolist(), T[:3, 3].tolist(), matrix_to_quat(T[:3, :3]).tolist()))
    c = p.connect(p.DIRECT)
    try:
        robot = Robot(c)
        body, tcp, joints = robot.body, robot.tcp_link, robot.arm_joints
        dofs = _arm_dofs(c, body, joints)
        it = iter([cases[0]] + cases)  # the first, untimed, warms up
        accepted = []

        def solve():
            q_from, pos, quat = next(it)
            for j, x in zip(joints, q_from):
                p.resetJointState(body, j, x, physicsClientId=c)
            sol = p.calculateInverseKinematics(body, tcp, pos, quat, maxNumIterations=iterations, physicsClientId=c)
            q = [sol[i] for i in dofs]
            for j, x in zip(joints, q):
                p.resetJointState(body, j, x, physicsClientId=c)
            s = p.getLinkState(body, tcp, computeForwardKinematics=True, physicsClientId=c)
            dot = abs(sum(a * b for a, b in zip(s[5], quat)))
            ok = math.dist(s[4], pos) < IK_POSITION_TOLERANCE and 2.0 * math.acos(min(1.0, dot)) < IK_ANGLE_TOLERANCE
            accepted.append(ok)
            return ok

        times, cpu = _timed(solve, len(cases))
    finally:
        p.disconnect(physicsClientId=c)
    share = float(np.mean(accepted[1:])) if len(accepted) > 1 else math.nan
    return Timing.of(f"IK (PyBullet calculateInverseKinematics, {iterations} iterations, + FK accept test)", times, cpu), share


def _pose_history(seed: int = 0):
    from ..pipeline.perception import Perception

    perception = Perception(np.random.default_rng(seed))
    for k in range(192):
        perception.observe(k / 16, (0.5 + 0.03 * k / 16, 0.0, 0.01), (0, 0, 0, 1))
    return perception.history()


def measure_predictor(n: int = 500, seed: int = 0) -> dict[str, Timing]:
    """The predictor MLP in torch, one history and one look-ahead.

    "forward": the network alone, from the feature array to the output array (tensor
    conversions included); "call": the whole prediction, the history's features (the
    pipeline's numpy function) and the decoding to a pose included.
    """
    import torch

    from ..pipeline.learned_predictor import MLPWeights, decode_outputs, history_features, right_aligned, shipped_weights_path
    from ..pipeline.predictor_net import PosePredictorNet

    net = PosePredictorNet.from_weights(MLPWeights.load(shipped_weights_path())).eval()
    history = _pose_history(seed)
    now, look_ahead = float(history.times[-1]) + 0.01, 2.0
    x0, _ = history_features(*right_aligned(history))

    def forward(x=x0):
        horizon = torch.tensor([[now - float(history.times[-1]) + look_ahead]], dtype=torch.float32)
        with torch.no_grad():
            return net(torch.from_numpy(x), horizon)[0].numpy()

    def call():
        xy, yaw, count = right_aligned(history)
        x, phi = history_features(xy, yaw, count)
        return decode_outputs(forward(x), float(phi[0]), xy[0, -1])

    with _torch_threads(TORCH_THREADS):
        return {
            "forward": Timing.of(f"predictor call (MLP forward pass in torch, 1 look-ahead, {TORCH_THREADS} thread)",
                                 *_timed(forward, n)),
            "call": Timing.of("  with the history's features and the decoding (numpy)", *_timed(call, n)),
        }


def measure_agent_decision(make_actor: Callable[[], Any], n: int = 500, seed: int = 0) -> Timing:
    """A meta-controller's actor in torch, one forward pass on the flat observation (batch of 1).

    ``make_actor()`` builds the network (the caller's: the paper's LSTM actor is
    `dgbench.learning.actor.Actor`, which sits above this part)."""
    import torch

    from ..api import FLAT_DIM

    torch.manual_seed(seed)
    actor = make_actor().eval()
    obs = np.random.default_rng(seed).normal(size=FLAT_DIM).astype(np.float32)

    def decide():
        with torch.no_grad():
            a = actor(torch.as_tensor(obs)[None])[0].numpy()
        return float(a[0]), float(a[1])

    with _torch_threads(TORCH_THREADS):
        return Timing.of(f"agent decision (LSTM actor in torch, {TORCH_THREADS} thread)", *_timed(decide, n))


@dataclass(frozen=True, eq=False)
class GraspQuestion:
    """One question asked of the grasp planner, and what its IK solves and checks answered."""

    grasps: tuple  # the object's Grasp records
    pose: np.ndarray  # (7,) the target's pose
    q: np.ndarray  # (6,) the arm's configuration
    ee: np.ndarray  # (3,) its TCP position
    previous: int | None  # the grasp kept from the iteration before
    answers: tuple  # what _ik and _free returned, in the order they were called


def grasp_questions(setup: str = "blocks_3_6", trials: int = 5, per_trial: int = 20, dt: float = 0.5) -> list[GraspQuestion]:
    """The grasp planner's questions along the first trials' trajectories, with their answers.

    Every ``dt`` s of the target's ride, the real :class:`GraspPlanner` (the trial's true
    obstacles) is asked for a grasp from the arm's configuration; when it finds one, the arm
    is taken to be at its pre-grasp configuration for the next question (and that grasp is
    the one kept), as an arm chasing the target would be.
    """
    from ..collision.planning_scene import PlanningScene
    from ..geometry import yaw_quat
    from ..kinematics import fk
    from ..pipeline.clock import Clock
    from ..pipeline.grasp_planner import GraspPlanner
    from ..scenario.grasps import load_grasps
    from ..scenario.setups import CONVEYOR_TOP
    from ..scenario.suites import load_setup
    from ..scenario.trajectory import Trajectory

    grasps = load_grasps()
    out = []
    with PlanningScene() as scene:
        for trial in load_setup(setup).trials[:trials]:
            scene.set_obstacles(trial.obstacles)
            planner = GraspPlanner(grasps[trial.object], scene, Clock())
            traj = Trajectory(trial.trajectory, CONVEYOR_TOP)
            q, previous = np.array(trial.robot_start, dtype=float), None
            for k in range(per_trial):
                t = dt * k
                pos, _ = traj.pose(t)
                pose = np.concatenate([pos, yaw_quat(float(traj.heading(t)) + trial.object_yaw)])
                answers: list = []

                def recorded(fn):
                    def call(*args):
                        answers.append(fn(*args))
                        return answers[-1]
                    return call

                planner._ik, planner._free = recorded(planner._ik), recorded(planner._free)
                ee = fk(q)[:3, 3]
                choice = planner.plan(pose, q, ee, previous)
                del planner._ik, planner._free  # the class's methods again
                out.append(GraspQuestion(grasps[trial.object], pose, q, ee, previous, tuple(answers)))
                if choice is not None:
                    q, previous = choice.q_pre.copy(), choice.index
    return out


def measure_grasp_planning(questions: Sequence[GraspQuestion], repeats: int = 3) -> Timing:
    """:meth:`GraspPlanner.plan` with its IK solves and checks replaced by replayed answers.

    Each question is asked again of a planner whose ``_ik`` and ``_free`` return, in order,
    what the real ones answered (:func:`grasp_questions`): the call's wall time is the
    planner's own bookkeeping. Each question is replayed ``repeats`` times and the last is
    kept (the first warms caches).
    """
    from ..pipeline.clock import Clock
    from ..pipeline.grasp_planner import GraspPlanner

    times, cpu = [], []
    for qn in questions:
        stub = GraspPlanner(qn.grasps, None, Clock())  # type: ignore[arg-type]  (no scene: never checked)
        for _ in range(repeats):
            replay = iter(qn.answers)
            stub._ik = lambda T, q_ref: next(replay)
            stub._free = lambda q: next(replay)
            t0, c0 = time.perf_counter(), time.thread_time()
            stub.plan(qn.pose, qn.q, qn.ee, qn.previous)
            dc, dt = time.thread_time() - c0, time.perf_counter() - t0
        times.append(dt)
        cpu.append(dc)
    return Timing.of("grasp-planning overhead (GraspPlanner.plan, IK and checks replayed)", times, cpu)


@dataclass(frozen=True)
class ReferenceMeasurement:
    """One operation's reference timing beside the constant that profiles charge for it."""

    field: str  # the CostModel field
    timing: Timing
    note: str = ""


def reference_calibration(make_actor: Callable[[], Any], setup: str = "blocks_3_6", trials: int = 5,
                          plans_per_trial: int = 3, budget_seconds: float = 2.0, seed: int = 0,
                          contrast: str | None = "cluttered_household") -> list[ReferenceMeasurement]:
    """Every reference measurement, in CostModel field order (about 30-60 s on two cores).

    ``make_actor``: builds the meta-controller's network whose forward pass is timed
    (`measure_agent_decision`).

    ``contrast``: a second setup whose collision checks are timed too (its first 2 trials):
    the reference check makes one whole-body query per obstacle, so its cost grows with the
    number of obstacles, which one constant cannot follow.
    """
    problems = trial_problems(setup, trials, plans_per_trial)
    checks = measure_collision_checks(problems, budget_seconds, seed)
    extra = []
    if contrast:
        other = trial_problems(contrast, 2, plans_per_trial)
        counts = sorted({len(pr.obstacles) for pr in other})
        t = measure_collision_checks(other, budget_seconds, seed)["checked"]
        extra.append(ReferenceMeasurement("", replace(t, operation=f"  on {contrast} (first 2 trials, "
                                                                      f"{'/'.join(map(str, counts))} obstacles)")))
    questions = grasp_questions(setup, trials)
    ik, accepted = measure_ik(questions)
    ik_default, accepted_default = measure_ik(questions, 20)
    predictor = measure_predictor(seed=seed)
    plans = checks["plans"]
    return [
        ReferenceMeasurement("collision_check", checks["checked"],
                             f"{len(problems)} BiRRT plans on {setup}'s first {trials} trials, median {plans.median:.2f} s "
                             f"[{plans.p10:.2f}-{plans.p90:.2f}] each"),
        ReferenceMeasurement("", checks["free"]),
        ReferenceMeasurement("", checks["colliding"]),
        *extra,
        ReferenceMeasurement("ik_solve", ik, f"{accepted:.0%} of {ik.n} pre-grasp poses accepted"),
        ReferenceMeasurement("", ik_default, f"{accepted_default:.0%} accepted"),
        ReferenceMeasurement("predictor_call", predictor["forward"]),
        ReferenceMeasurement("", predictor["call"]),
        ReferenceMeasurement("agent_decision", measure_agent_decision(make_actor, seed=seed)),
        ReferenceMeasurement("grasp_planning", measure_grasp_planning(questions),
                             f"{len(questions)} questions, {sum(q.previous is not None for q in questions)} with a kept grasp"),
    ]


__all__ = [
    "BiRRTResult",
    "GraspQuestion",
    "Problem",
    "ReferenceChecker",
    "ReferenceMeasurement",
    "Timing",
    "birrt",
    "grasp_questions",
    "measure_agent_decision",
    "measure_collision_checks",
    "measure_grasp_planning",
    "measure_ik",
    "measure_predictor",
    "reference_calibration",
    "trial_problems",
]
