"""One dynamic-grasping episode: the paper's loop under the benchmark's clock.

Each iteration: perceive, let the agent choose (look-ahead, time budget), predict the target's
pose, plan a grasp, plan a motion within the budget. All of it is charged to the clock; then
the world advances by exactly the charge while the arm keeps executing its previous motion
(and perception keeps sampling at 16 Hz). A successful plan replaces the motion. When the TCP
reaches the current pre-grasp, the grasp is executed (approach, close, lift).

Episode ends: success (lifted > 3 cm), collision (arm or gripper penetrating an obstacle, or
an arm link touching the target), knocked_over (target tilted or fallen), the end of the
trajectory, the time cap, or an error (the agent raised or returned a non-finite value).
"""

from __future__ import annotations

import math
import traceback
from dataclasses import dataclass, field

import numpy as np
import pybullet as p

from ..agent import Agent, AgentError, EpisodeInfo, GraspSearch, IterationState, Observation, pad_obstacles, sanitize
from ..agent.observation import MAX_OBSTACLES
from ..geometry import matrix_to_quat
from ..grasps import Grasp
from ..results import IterationRow, TrialRow
from ..scenario import Trial
from ..seeding import derive_seed, rng_for
from ..sim.world import PHYSICS_DT, World, WorldBase
from .clock import COST_MODEL, Clock, CostModel, Stopwatch
from .execution import GRASP_SOLVER_ITERATIONS, GraspExecution, PathFollower, grasp_ready
from .grasp_planner import GraspChoice, GraspPlanner, pose_matrix
from .motion_planner import check_edge
from .perception import PERIOD, SIZE_NOISE, Perception
from .planning_scene import PlanningScene
from .learned_predictor import default_predictor
from .predictor import ConstantVelocity, Predictor, fit_velocity
from .tools import MeteredTools, plan_charged, predict_charged

TIME_CAP = 90.0  # s: longer than any trajectory (the slowest rectangular path takes 79 s)
LIFT_SUCCESS = 0.03  # m above the conveyor: the paper's success threshold
STEPS_PER_FRAME = int(round(PERIOD / PHYSICS_DT))  # 15 physics steps per 16 Hz frame
DEFAULT_SOLVER_ITERATIONS = 50
PLANNING_MARGIN = 0.02  # m added to each side of a perceived obstacle: 2 sigma of the perception noise


def inflated(obstacles, margin: float):
    """Perceived obstacles grown by `margin` on every side, for planning with a safety margin."""
    out = []
    for o in obstacles:
        size = tuple(s + 2 * margin for s in o.size)
        narrow = o.narrow_width + 2 * margin if o.shape == "trapezoid" else 0.0
        out.append(type(o)(o.shape, o.position, o.orientation, size, narrow))
    return tuple(out)


@dataclass(frozen=True)
class Prebuilt:
    """What a worker may build before forking an episode, used up by that episode: the
    world's base (client, ground, robot) and an empty planning scene. The episode is the same
    as with its own, call for call."""

    world: WorldBase | None = None
    scene: PlanningScene | None = None
    predictor: Predictor | None = None  # stateless: shared by every episode (weights loaded once)

    @classmethod
    def build(cls) -> Prebuilt:
        return cls(WorldBase.build(), PlanningScene(), default_predictor())


@dataclass(frozen=True)
class EpisodeConfig:
    clock: str = "virtual"
    cost: CostModel = COST_MODEL
    time_cap: float = TIME_CAP
    benchmark_version: str = "unversioned"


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


@dataclass
class EpisodeResult:
    trial: TrialRow
    iterations: list[IterationRow] = field(default_factory=list)


class _End(Exception):
    def __init__(self, outcome: str, message: str | None = None):
        self.outcome, self.message = outcome, message


class Episode:
    def __init__(self, setup: str, trial: Trial, agent: Agent, agent_name: str, grasps: tuple[Grasp, ...],
                 config: EpisodeConfig = EpisodeConfig(), predictor: Predictor | None = None,
                 prebuilt: Prebuilt | None = None):
        self.setup, self.trial, self.agent, self.agent_name = setup, trial, agent, agent_name
        self.config = config
        self.grasps = grasps
        prebuilt = prebuilt or Prebuilt()
        self.predictor = predictor or prebuilt.predictor or default_predictor()
        self.clock = Clock(config.clock, config.cost)
        self.world = World(trial, base=prebuilt.world)
        self.scene = prebuilt.scene or PlanningScene()
        self.perception = Perception(rng_for(trial.seed, "perception"))
        self.gp = GraspPlanner(grasps, self.scene, self.clock)
        self.motion = PathFollower(self.world.robot)
        self.robot = self.world.robot
        self.prev = _Previous()
        self.states: list[IterationState] = []
        self.rows: list[IterationRow] = []
        self.clipped = 0
        self.grasp_time: float | None = None
        self.bbox = np.asarray(self.world.object_spec.extents) + self.perception.rng.normal(0.0, SIZE_NOISE, 3)
        self._aim: GraspChoice | None = None

    # ------------------------------------------------------------ the loop

    def run(self) -> EpisodeResult:
        outcome, message = "end_of_trajectory", None
        try:
            self._observe_frame()
            self.agent.reset(
                EpisodeInfo(self.setup, self.trial.trial_id, derive_seed(self.trial.seed, "agent"), self.trial.object,
                            GraspSearch(len(self.grasps), True, tuple(tuple(g.position) + tuple(g.orientation) for g in self.grasps)))
            )
            while True:
                self._iteration()
        except _End as e:
            outcome, message = e.outcome, e.message
        except AgentError as e:
            outcome, message = "error", str(e)
        finally:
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
        return EpisodeResult(row, self.rows)

    def _iteration(self) -> None:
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
        obs = Observation.from_history(self.states, tools)
        booked = clock.pending  # the tools book their own calls: the agent's share is the rest
        with Stopwatch() as sw:
            try:
                raw = self.agent.act(obs)
            except AgentError:
                raise
            except Exception as e:  # an agent's bug ends its episode, named, never the run
                tb = traceback.extract_tb(e.__traceback__)[-1]
                raise AgentError(self.agent_name, f"act() raised {type(e).__name__}: {e} ({tb.filename}:{tb.lineno})") from e
        in_tools = clock.pending - booked if clock.kind == "wall" else 0.0
        clock.charge("agent", clock.cost.agent_decision, max(sw.seconds - in_tools, 0.0))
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
        # the world moves on while this iteration computed; the arm follows its old motion
        self._advance(charged)
        if plan_ok:
            self._switch_motion(result.path)
        if charged <= 0.0:  # nothing was charged (cannot happen with the cost model): keep time moving
            self._advance(PHYSICS_DT)

    # ------------------------------------------------------------ time and events

    def _advance(self, seconds: float) -> None:
        if self.world.advance(seconds, self._before_step):
            self._execute_grasp()

    def _before_step(self, w: World) -> bool:
        """Per physics step during transport: command the arm, check contacts and the frame."""
        self.motion.step(PHYSICS_DT)
        if w.steps > 0:
            self._check_contacts(grasping=False)
        if w.steps % STEPS_PER_FRAME == 0 and w.steps > 0:
            self._observe_frame()
            if w.target_knocked_over():
                raise _End("knocked_over")
            if w.time >= w.trajectory.duration:
                raise _End("end_of_trajectory")
            if w.time >= self.config.time_cap:
                raise _End("timeout")
            return self._grasp_ready()
        return False

    def _observe_frame(self) -> None:
        pos, quat = self.world.target_pose()
        self.perception.observe(self.world.time, pos, quat)

    def _check_contacts(self, grasping: bool) -> None:
        """Unwanted collisions: any robot link penetrating an obstacle, or an arm link (not the
        gripper) touching the target. The gripper may touch the target before the grasp; if
        it pushes it over, the knock-over test ends the episode."""
        w = self.world
        gripper = self.robot.gripper.link_ids
        for c in p.getContactPoints(bodyA=self.robot.body, physicsClientId=w.client):
            if c[8] >= 0.0:  # within the contact margin but not touching
                continue
            body = c[2]
            if body in w.obstacles:
                raise _End("collision", None)
            if body == w.target and c[3] not in gripper:
                raise _End("collision", None)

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
        w = self.world
        aim = self._aim
        p.setPhysicsEngineParameter(numSolverIterations=GRASP_SOLVER_ITERATIONS, physicsClientId=w.client)
        g = GraspExecution(self.robot, self.gp.local[aim.index], self._estimated_pose, w.time)
        while True:
            phase = g.step(w.time + PHYSICS_DT)
            w.step(1)
            self._check_contacts(grasping=True)
            if w.steps % STEPS_PER_FRAME == 0:
                self._observe_frame()
            if phase == "lift" and self.grasp_time is None and w.target_height() > LIFT_SUCCESS:
                self.grasp_time = w.time
            if phase == "done":
                break
            if phase in ("approach", "close") and w.target_knocked_over():
                raise _End("knocked_over")
        if w.target_height() > LIFT_SUCCESS and self._held():
            raise _End("success")
        # a failed grasp: open, settle, and let the loop try again if the target is still standing
        self.grasp_time = None
        self.robot.gripper.open()
        p.setPhysicsEngineParameter(numSolverIterations=DEFAULT_SOLVER_ITERATIONS, physicsClientId=w.client)
        self.motion = PathFollower(self.robot)
        self._aim = None
        if w.target_knocked_over():
            raise _End("knocked_over")

    def _held(self) -> bool:
        pads = self.robot.gripper.pad_links
        touching = {c[3] for c in p.getContactPoints(bodyA=self.robot.body, bodyB=self.world.target, physicsClientId=self.world.client)}
        return all(pad in touching for pad in pads) or len(touching) >= 2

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
                prebuilt: Prebuilt | None = None) -> EpisodeResult:
    return Episode(setup, trial, agent, agent_name, grasps, config, predictor, prebuilt).run()
