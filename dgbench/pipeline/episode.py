"""One dynamic-grasping episode: the paper's loop under the benchmark's clock, as a stepped process.

``Episode.reset() -> Observation`` and ``Episode.step(MetaParams) -> (Observation | None,
EpisodeResult | None)``: whatever drives an episode (the runner, the gymnasium environment, an
agent in another process) makes these two calls, and the agent sees only the observation.

Each iteration (paper, Sec. "Dynamic Grasping Pipeline") starts on a camera frame (16 Hz) with
an estimate newer than the last iteration's: perceive, let the agent choose (look-ahead, time
budget), predict the target's pose, plan a grasp, plan a motion within the budget. All of it is
charged to the clock. The world then runs on by exactly the charge (whole physics steps, at
least one) while the arm follows its old motion; a successful plan takes over there, and the
world runs on, the arm following the new motion, to the next frame, where the next iteration
starts. An iteration charged over several frames thus starts the next one on the first frame
after its end. Between grasps the world moves kinematically where physics decides nothing
(:mod:`.transport`). When the TCP reaches the current pre-grasp, the grasp is executed
(approach, close, lift) with full dynamics.

Episode ends: success (lifted > 3 cm), collision (arm or gripper penetrating an obstacle, or
an arm link touching the target), knocked_over (target tilted or fallen), the end of the
trajectory, the time cap, or an error (the agent raised or returned a non-finite value).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..api import Agent, AgentError, EpisodeInfo, GraspSearch, IterationState, Observation, pad_obstacles, sanitize
from ..api.errors import raised
from ..api.observation import MAX_OBSTACLES
from ..collision.planning_scene import PlanningScene
from ..collision.planning_scene import warm_up as warm_up_collision
from ..geometry import matrix_to_quat
from ..kinematics import fk_tool0, ik_tool0
from ..results.store import IterationRow, TrialRow
from ..scenario.format import Trial
from ..scenario.grasps import Grasp
from ..seeding import derive_seed, rng_for
from ..sim.world import PHYSICS_DT, World, WorldBase
from .clock import COST_MODEL, Clock, CostModel, Stopwatch
from .execution import PathFollower, grasp_ready
from .grasp_planner import GraspChoice, GraspPlanner, pose_matrix
from .grasping import STEPS_PER_FRAME, execute_grasp
from .learned_predictor import default_predictor
from .metered_tools import MeteredTools, plan_charged, predict_charged
from .motion_planner import check_edge, edge_configurations
from .perception import SIZE_NOISE, Perception
from .predictor import ConstantVelocity, Predictor, fit_velocity
from .transport import Transport

TIME_CAP = 90.0  # s: longer than any trajectory (the slowest rectangular path takes 79 s)
PLANNING_MARGIN = 0.02  # m added to each side of a perceived obstacle: 2 sigma of the perception noise


def inflated(obstacles, margin: float):
    """Perceived obstacles grown by `margin` on every side, for planning with a safety margin."""
    out = []
    for o in obstacles:
        size = tuple(s + 2 * margin for s in o.size)
        narrow = o.narrow_width + 2 * margin if o.shape == "trapezoid" else 0.0
        out.append(type(o)(o.shape, o.position, o.orientation, size, narrow))
    return tuple(out)


def warm_up() -> None:
    """Load, once in a worker before it forks its episodes, the compiled code an episode
    calls: the collision tests, the IK and the planner's edge interpolation. Numba loads a
    function from its disk cache at its first call in a process, about 30 ms each; a
    function first called inside a forked episode is loaded again by every episode."""
    warm_up_collision()
    q = np.array([0.3, -1.1, 1.2, -0.6, 0.9, 0.2])
    ik_tool0(fk_tool0(q), q)
    edge_configurations(np.zeros(6), q)


@dataclass(frozen=True)
class Prebuilt:
    """What a worker may build before forking an episode, used up by that episode: the
    world's base (client, ground, robot), an empty planning scene, and the two scenes of the
    transport's checks. The episode is the same as with its own, call for call."""

    world: WorldBase | None = None
    scene: PlanningScene | None = None
    predictor: Predictor | None = None  # stateless: shared by every episode (weights loaded once)
    truth: PlanningScene | None = None  # the transport's true obstacles
    near: PlanningScene | None = None  # the transport's target neighbourhood

    @classmethod
    def build(cls) -> Prebuilt:
        return cls(WorldBase.build(), PlanningScene(), default_predictor(), PlanningScene(), PlanningScene())


@dataclass(frozen=True)
class EpisodeConfig:
    clock: str = "virtual"
    cost: CostModel = COST_MODEL
    time_cap: float = TIME_CAP
    benchmark_version: str = "unversioned"
    grasp: str = "full"  # the grasp's physics model (grasping.MODELS); "fast" is not the benchmark's


@dataclass
class _Previous:
    """What the last iteration did, for the next observation and the grasp planner."""

    look_ahead: float = 0.0
    time_budget: float = 0.0
    plan_success: bool = False
    plan_time: float = 0.0
    grasp: GraspChoice | None = None
    grasp_time: float = 0.0
    predicted: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class _Iteration:
    """The iteration in progress between its observation and the agent's decision."""

    t_start: float
    q: np.ndarray
    ee_pos: np.ndarray
    history: object  # the PoseHistory the observation was built from
    state: IterationState
    booked: float  # the clock's pending charge when the agent got its tools


@dataclass
class EpisodeResult:
    trial: TrialRow
    iterations: list[IterationRow] = field(default_factory=list)


class _End(Exception):
    def __init__(self, outcome: str, message: str | None = None):
        self.outcome, self.message = outcome, message


class Episode:
    """One trial's episode, stepped by its driver: ``reset`` once, then ``step`` with each
    decision until it returns a result (or :meth:`fail` to end it with an agent's error)."""

    def __init__(self, setup: str, trial: Trial, agent_name: str, grasps: tuple[Grasp, ...],
                 config: EpisodeConfig = EpisodeConfig(), predictor: Predictor | None = None,
                 prebuilt: Prebuilt | None = None, observer: Callable[[Episode], None] | None = None):
        self.setup, self.trial, self.agent_name = setup, trial, agent_name
        self.observer = observer  # called at every camera frame, grasp included (replay's renderer); reads only
        self.config = config
        self.grasps = grasps
        prebuilt = prebuilt or Prebuilt()
        self.predictor = predictor or prebuilt.predictor or default_predictor()
        self.clock = Clock(config.clock, config.cost)
        self.world = World(trial, base=prebuilt.world)
        self.scene = prebuilt.scene or PlanningScene()
        self.robot = self.world.robot
        self.transport = Transport(self.world, prebuilt.truth or PlanningScene(), prebuilt.near or PlanningScene(),
                                   self.robot.gripper.link_ids)
        self.perception = Perception(rng_for(trial.seed, "perception"))
        self.gp = GraspPlanner(grasps, self.scene, self.clock)
        self.motion = PathFollower(self.robot)
        self.prev = _Previous()
        self.states: list[IterationState] = []
        self.rows: list[IterationRow] = []
        self.clipped = 0
        self.grasp_time: float | None = None
        self.bbox = np.asarray(self.world.object_spec.extents) + self.perception.rng.normal(0.0, SIZE_NOISE, 3)
        self._aim: GraspChoice | None = None
        self._pending: _Iteration | None = None
        self.result: EpisodeResult | None = None

    @property
    def info(self) -> EpisodeInfo:
        """What the agent's ``reset`` is told (no ground truth)."""
        return EpisodeInfo(self.setup, derive_seed(self.trial.seed, "agent"), self.trial.object,
                           GraspSearch(len(self.grasps), True, tuple(tuple(g.position) + tuple(g.orientation) for g in self.grasps)))

    # ------------------------------------------------------------ the stepped process

    def reset(self) -> Observation:
        """The first iteration's observation (frame 0)."""
        if self._pending is not None or self.result is not None or self.rows:
            raise RuntimeError("Episode.reset() is called once, before the first step()")
        self._observe_frame()
        return self._begin()

    def step(self, raw, agent_seconds: float | None = None) -> tuple[Observation | None, EpisodeResult | None]:
        """Apply the agent's decision for the iteration in progress and run the world to the
        next iteration: (its observation, None), or (None, the result) once the episode ended.

        ``raw``: what the agent's ``act`` returned; anything but finite MetaParams ends the
        episode with an error naming the agent. ``agent_seconds``: the agent's measured time
        (the wall clock charges it; the virtual clock charges the cost model's decision).
        """
        if self.result is not None:
            raise RuntimeError("step() after the episode ended")
        if self._pending is None:
            raise RuntimeError("step() before reset()")
        try:
            self._finish(raw, agent_seconds)
            return self._begin(), None
        except _End as e:
            return None, self._close(e.outcome, e.message)
        except AgentError as e:
            return None, self._close("error", str(e))

    def fail(self, message: str) -> EpisodeResult:
        """End the episode with outcome ``error`` (the agent raised): ``message`` names it."""
        if self.result is not None:
            return self.result
        return self._close("error", message)

    def _close(self, outcome: str, message: str | None) -> EpisodeResult:
        self._pending = None
        self.world.close()
        self.scene.close()
        totals = self.clock.totals
        row = TrialRow(
            setup=self.setup, trial_id=self.trial.trial_id, agent=self.agent_name,
            benchmark_version=self.config.benchmark_version, clock=self.config.clock, outcome=outcome,
            success=outcome == "success", grasp_time=self.grasp_time if outcome == "success" else None,
            episode_time=self.world.time, iterations=len(self.rows), t_agent=totals["agent"],
            t_prediction=totals["prediction"], t_ik=totals["ik"], t_grasp_planning=totals["grasp_planning"],
            t_motion_planning=totals["motion_planning"], collision_checks=self.scene.checks,
            clipped_actions=self.clipped, error=message if outcome == "error" else None, seed=self.trial.seed,
        )
        self.result = EpisodeResult(row, self.rows)
        return self.result

    # ------------------------------------------------------------ one iteration

    def _begin(self) -> Observation:
        """Perceive at this frame and build the agent's observation and tools."""
        w, clock = self.world, self.clock
        t_start = w.time
        q = self.robot.joint_positions()
        ee_pos, ee_quat = self.robot.tcp_pose()
        history = self.perception.history()
        perceived = self.perception.estimate_obstacles(self.trial.obstacles)
        self.scene.set_obstacles(inflated(perceived, PLANNING_MARGIN), defer=True)
        state = self._state(q, ee_pos, ee_quat, history, t_start, perceived)
        self.states.append(state)
        tools = MeteredTools(clock=clock, predictor=self.predictor, history=history, world_time=t_start,
                             grasp_planner=self.gp, q_current=q, ee_position=ee_pos,
                             previous_grasp=self.prev.grasp.index if self.prev.grasp else None, time_cap=self.config.time_cap)
        self._pending = _Iteration(t_start, q, ee_pos, history, state, clock.pending)
        return Observation.from_history(self.states, tools)

    def _finish(self, raw, agent_seconds: float | None) -> None:
        """The rest of the iteration once the agent decided, then the world to the next frame."""
        clock, it = self.clock, self._pending
        self._pending = None
        t_start, q, ee_pos, history, state = it.t_start, it.q, it.ee_pos, it.history, it.state
        in_tools = clock.pending - it.booked if clock.kind == "wall" else 0.0  # the tools booked their own calls
        clock.charge("agent", clock.cost.agent_decision, max((agent_seconds or 0.0) - in_tools, 0.0))
        params, clipped = sanitize(raw, self.agent_name)
        self.clipped += clipped

        predicted = predict_charged(clock, self.predictor, history, t_start + clock.pending, [params.look_ahead])[0]
        grasp_pending = clock.pending
        choice = self.gp.plan(predicted, q, ee_pos, self.prev.grasp.index if self.prev.grasp else None)
        grasp_time = clock.pending - grasp_pending
        result, plan_time = None, 0.0
        if choice is not None:
            result, plan_time = plan_charged(clock, self.scene, q, choice.q_pre, params.time_budget)
        charged = clock.take()
        plan_ok = result is not None and result.success

        self.rows.append(IterationRow(
            setup=self.setup, trial_id=self.trial.trial_id, agent=self.agent_name, iteration=len(self.rows),
            sim_time=t_start, look_ahead=params.look_ahead, time_budget=params.time_budget,
            look_ahead_raw=float(getattr(raw, "look_ahead", math.nan)), time_budget_raw=float(getattr(raw, "time_budget", math.nan)),
            grasp_index=choice.index if choice else -1, grasp_ok=choice is not None, plan_success=plan_ok,
            plan_time=plan_time, plan_checks=result.checks if result else 0,
            ee_target_distance=state.target_distance,
            predicted_distance=float(np.linalg.norm(predicted[:3] - ee_pos)), charged=charged,
        ))
        self.prev = _Previous(params.look_ahead, params.time_budget, plan_ok, plan_time,
                              choice, grasp_time, predicted)
        if choice is not None:
            self._aim = choice  # the grasp the arm is heading for, until another is chosen
        # The world runs on by the charge (at least one step), the arm following its old motion;
        # a new plan takes over there, unless a grasp ran meanwhile; then on to the next frame.
        grasped = self._advance(max(1, math.ceil(charged / PHYSICS_DT - 1e-9)))
        if plan_ok and not grasped:
            self._switch_motion(result.path)
        if self.world.steps % STEPS_PER_FRAME:
            self._advance(STEPS_PER_FRAME - self.world.steps % STEPS_PER_FRAME)

    # ------------------------------------------------------------ time and events

    def _advance(self, n: int) -> bool:
        """n physics steps, frame by frame; True if a grasp ran (the rest of the n is dropped:
        the world then stands on the frame the grasp ended after)."""
        w = self.world
        while n > 0:
            k = min(n, STEPS_PER_FRAME - w.steps % STEPS_PER_FRAME)
            if not self.transport.run(k, self.motion):
                raise _End("collision")
            n -= k
            if w.steps % STEPS_PER_FRAME == 0 and self._on_frame():
                self._execute_grasp()
                if w.steps % STEPS_PER_FRAME:
                    self._advance(STEPS_PER_FRAME - w.steps % STEPS_PER_FRAME)
                return True
        return False

    def _on_frame(self) -> bool:
        """A camera frame: perceive, test the episode's ends; whether the grasp starts here."""
        w = self.world
        self._observe_frame()
        if w.target_knocked_over():
            raise _End("knocked_over")
        if w.time >= w.trajectory.duration:
            raise _End("end_of_trajectory")
        if w.time >= self.config.time_cap:
            raise _End("timeout")
        self.transport.at_frame(self.motion)
        return self._grasp_ready()

    def _observe_frame(self) -> None:
        pos, quat = self.world.target_pose()
        self.perception.observe(self.world.time, pos, quat)
        if self.observer is not None:
            self.observer(self)

    def _estimated_pose(self, t: float) -> np.ndarray:
        """The target's current pose for the grasp's tracking: a filter of the last two seconds
        (the constant-velocity fit at look-ahead 0), not a forecast; uncharged, as execution is."""
        return ConstantVelocity().predict(self.perception.history(), t, [0.0])[0]

    def _grasp_ready(self) -> bool:
        aim = self._aim
        if aim is None:
            return False
        G = pose_matrix(self._estimated_pose(self.world.time)) @ self.gp.local[aim.index]
        pos, quat = self.robot.tcp_pose()
        return grasp_ready(pose_matrix(np.concatenate([pos, quat])), aim.pre_grasp, G)

    def _switch_motion(self, path: np.ndarray) -> None:
        """Follow a new plan from where the arm has got to meanwhile: the join from the current
        command to the path is checked and charged; it skips the path's start (where the arm was
        when planning began) when it can."""
        stop = self.motion.q
        for candidate in (path[1:], path):
            if len(candidate) == 0:
                continue
            before = self.scene.checks
            with Stopwatch() as sw:
                ok = check_edge(self.scene, stop, candidate[0])
            self.clock.charge("motion_planning", (self.scene.checks - before) * self.clock.cost.collision_check, sw.seconds)
            if ok:
                self.motion.follow(candidate)
                return

    def _execute_grasp(self) -> None:
        """The grasp, under full dynamics (:mod:`.grasping`); a failed one lets the loop try
        again if the target still stands."""
        self.transport.go_dynamic(self.motion)
        g = execute_grasp(self.world, self.robot, self.gp.local[self._aim.index], self._estimated_pose,
                          self._observe_frame, self.config.grasp)
        if g.outcome == "success":
            self.grasp_time = g.grasp_time
        if g.outcome != "failed":
            raise _End(g.outcome)
        self.grasp_time = None
        self.motion = PathFollower(self.robot)
        self._aim = None

    # ------------------------------------------------------------ the agent's state

    def _state(self, q, ee_pos, ee_quat, history, t, obstacles) -> IterationState:
        latest = history.latest
        _, velocity = fit_velocity(history)
        rows = sorted(
            (np.concatenate([o.position, o.orientation, o.size]) for o in obstacles),
            key=lambda r: float(np.linalg.norm(r[:3] - ee_pos)),
        )[:MAX_OBSTACLES]
        block, mask = pad_obstacles(np.array(rows).reshape(-1, 10))
        prev = self.prev
        predicted = latest if prev.predicted is None else prev.predicted
        g = prev.grasp
        grasp_pose = np.zeros(7) if g is None else np.concatenate([g.grasp[:3, 3], _quat(g.grasp)])
        grasp_ik = np.zeros(6) if g is None else g.q_pre
        return IterationState(
            joints=q, ee_pose=np.concatenate([ee_pos, ee_quat]), target_velocity=velocity,
            target_distance=float(np.linalg.norm(latest[:3] - ee_pos)), target_pose=latest, target_bbox=self.bbox,
            predicted_pose=predicted, predicted_distance=float(np.linalg.norm(predicted[:3] - ee_pos)),
            obstacles=block, obstacle_mask=mask, prev_look_ahead=prev.look_ahead, prev_time_budget=prev.time_budget,
            prev_plan_success=prev.plan_success, prev_plan_time=prev.plan_time, prev_grasp_success=g is not None,
            prev_grasp_pose=grasp_pose, prev_grasp_time=prev.grasp_time, prev_grasp_ik=grasp_ik,
            prev_ik_distance=0.0 if g is None else float(np.linalg.norm(g.q_pre - q)), time=t, iteration=len(self.states),
        )


def _quat(T: np.ndarray) -> np.ndarray:
    return matrix_to_quat(T[:3, :3])


def run_episode(setup: str, trial: Trial, agent: Agent, agent_name: str, grasps: tuple[Grasp, ...],
                config: EpisodeConfig = EpisodeConfig(), predictor: Predictor | None = None,
                prebuilt: Prebuilt | None = None, observer: Callable[[Episode], None] | None = None) -> EpisodeResult:
    """Drive one episode with an agent in this process: ``reset``, then ``act``/``step`` to the end.

    Only what the agent's own ``reset``/``act`` raise is its error (named, the run goes on);
    anything raised inside the episode is the pipeline's and propagates."""
    episode = Episode(setup, trial, agent_name, grasps, config, predictor, prebuilt, observer)
    obs = episode.reset()
    try:
        agent.reset(episode.info)
    except BaseException as e:  # noqa: BLE001  (sys.exit and KeyboardInterrupt too: the agent's, not the pipeline's)
        return episode.fail(_agent_error(agent_name, "reset", e))
    while True:
        with Stopwatch() as sw:
            try:
                raw = agent.act(obs)
            except BaseException as e:  # an agent's bug (sys.exit too) ends its episode, named, never the run
                return episode.fail(_agent_error(agent_name, "act", e))
        obs, result = episode.step(raw, sw.seconds)
        if result is not None:
            return result


def _agent_error(agent_name: str, call: str, e: BaseException) -> str:
    """The error row's text: the runner's label for the agent, then what it raised, quoted
    (`dgbench.api.errors.raised`). An AgentError naming this very agent (the sandbox's proxy raises
    those, with the host's label) is kept as it is; one naming any other is the agent's text."""
    if isinstance(e, AgentError) and e.agent == agent_name:
        return str(e)
    return str(AgentError(agent_name, raised(call, e)))
