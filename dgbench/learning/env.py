"""The meta-control environment: one step is one iteration of the dynamic grasping pipeline.

``dgbench/MetaControl-v0`` (paper, Sec. "Learning a Meta-controller"): the observation is the
agent interface's 5-iteration stacked state as its flat float32 array (``FLAT_DIM`` = 565), the
action (T_L, T_T) in Box([0, 0], [8, 4]), the reward 1 when the object is grasped and lifted
and 0 otherwise. An episode terminates on success, collision, knock-over or an error, and is
truncated at the end of the trajectory or the time cap.

How a step runs. The episode loop calls its agent; here the agent is a proxy in another
process. A server process, spawned fresh by the environment (so it never planned), forks one
child per ``reset``; the child seeds OMPL first (a trial plans in a fresh process, DESIGN.md
§ Determinism) and runs the benchmark's own episode. Each time the episode asks its agent, the
child sends the observation through the environment's pipe and waits for the action that
``step`` sends. The episode is therefore exactly the benchmark's. Scenes are drawn from the training seed space of the setup (never the frozen
evaluation trials); the scene index comes from the environment's generator, seeded by
``reset(seed=...)``.

    import gymnasium as gym
    env = gym.make("dgbench.learning.env:dgbench/MetaControl-v0")  # imports the module, which registers it
"""

from __future__ import annotations

import multiprocessing as mp
import os
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from ..agent import ACTION_HIGH, ACTION_LOW, Agent, MetaParams
from ..agent.observation import FLAT_DIM
from ..grasps import load_grasps
from ..pipeline.episode import EpisodeConfig, Prebuilt, run_episode
from ..pipeline.planning_scene import warm_up
from ..seeding import derive_seed
from ..setups import SETUPS, training_trial

ENV_ID = "dgbench/MetaControl-v0"
TERMINAL = ("success", "collision", "knocked_over", "error")  # the others are time limits: truncated
SCENES = 2**31  # training scene indices are drawn from [0, SCENES)


@dataclass(frozen=True)
class EpisodeEnd:
    """What the child sends when its episode is over."""

    outcome: str
    success: bool
    grasp_time: float | None
    episode_time: float


class _PipeAgent(Agent):
    """The episode's agent in the child: asks the environment for every action."""

    name = "meta_control_env"

    def __init__(self, conn):
        self.conn = conn

    def act(self, obs):
        self.conn.send(("obs", obs.flat()))
        action = self.conn.recv()
        if action is None:  # the environment was reset or closed mid-episode
            raise SystemExit(0)
        return MetaParams(float(action[0]), float(action[1]))


def _serve(conn, setup: str) -> None:
    """The fork server, a fresh (spawned) process that never plans: per request, fork a child
    that runs one episode talking to the environment over ``conn``, then report its exit."""
    from ..pipeline.motion_planner import seed_ompl
    from ..sim.assets import suppress_stderr
    from ..sim.clearance import RobotClearance

    with suppress_stderr():
        import pybullet  # noqa: F401  (its build banner)
    warm_up()
    checker, grasps, prebuilt = RobotClearance(), load_grasps(), Prebuilt.build()
    while True:
        request = conn.recv()
        if request is None:
            return
        trial = training_trial(SETUPS[setup], int(request), checker)
        pid = os.fork()
        if pid == 0:  # the child: the benchmark's episode, then leave without cleanup
            code = 0
            try:
                seed_ompl(derive_seed(trial.seed, "planner"))
                agent = _PipeAgent(conn)
                r = run_episode(setup, trial, agent, agent.name, grasps[trial.object],
                                EpisodeConfig(benchmark_version="training"), prebuilt=prebuilt).trial
                conn.send(("end", EpisodeEnd(r.outcome, r.success, r.grasp_time, r.episode_time)))
            except BaseException:  # noqa: BLE001  (an abort, or a failure the environment reports)
                code = 1
            os._exit(code)
        _, status = os.waitpid(pid, 0)
        conn.send(("exit", os.waitstatus_to_exitcode(status)))


class MetaControlEnv(gym.Env):
    """See the module docstring. ``setup``: the training setup (the paper trains on blocks_3_6).

    Episodes are forked by a server process spawned fresh for this environment, so the
    environment works in any process, also one that has planned before (OMPL's generator can be
    seeded only in a process that never used it)."""

    metadata = {"render_modes": []}

    def __init__(self, setup: str = "blocks_3_6"):
        if setup not in SETUPS:
            raise ValueError(f"unknown setup {setup!r}; expected one of {sorted(SETUPS)}")
        self.setup = setup
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (FLAT_DIM,), np.float32)
        self.action_space = gym.spaces.Box(np.asarray(ACTION_LOW, np.float32), np.asarray(ACTION_HIGH, np.float32))
        ctx = mp.get_context("spawn")
        self._conn, theirs = ctx.Pipe()
        self._server = ctx.Process(target=_serve, args=(theirs, setup), daemon=True, name="dgbench-env-server")
        self._server.start()
        theirs.close()
        self._running = False  # an episode is in progress
        self._last = np.zeros(FLAT_DIM, np.float32)
        self.scene_index: int | None = None

    # ------------------------------------------------------------------ gymnasium

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._abort()
        index = int(self.np_random.integers(SCENES)) if not options or "scene" not in options else int(options["scene"])
        self.scene_index = index
        self._conn.send(index)
        self._running = True
        kind, payload = self._receive()
        if kind != "obs":  # an episode that ends before its first decision cannot happen
            raise RuntimeError(f"scene {index}: the episode ended before its first iteration ({payload})")
        self._last = payload
        return payload, {"scene": index}

    def step(self, action):
        if not self._running:
            raise RuntimeError("step() before reset(), or after the episode ended")
        a = np.asarray(action, dtype=np.float64).reshape(2)
        self._conn.send(a)
        kind, payload = self._receive()
        if kind == "obs":
            self._last = payload
            return payload, 0.0, False, False, {}
        end: EpisodeEnd = payload
        self._wait_exit()
        info = {"outcome": end.outcome, "grasp_time": end.grasp_time, "episode_time": end.episode_time,
                "scene": self.scene_index}
        terminated = end.outcome in TERMINAL
        return self._last, float(end.success), terminated, not terminated, info

    def close(self):
        if getattr(self, "_server", None) is not None:
            try:
                self._abort()
                self._conn.send(None)
            except (OSError, EOFError, BrokenPipeError):
                pass
            self._server.join(timeout=10)
            if self._server.is_alive():
                self._server.kill()
            self._server = None
        super().close()

    # ------------------------------------------------------------------ the episode process

    def _receive(self):
        message = self._conn.recv()
        if message[0] == "exit":  # the episode process ended without its result
            self._running = False
            raise RuntimeError(f"scene {self.scene_index}: the episode process died (exit code {message[1]}) "
                               "without a result")
        return message

    def _wait_exit(self) -> None:
        self._running = False
        message = self._conn.recv()
        if message[0] != "exit":
            raise RuntimeError(f"scene {self.scene_index}: unexpected message {message[0]!r} after the episode's end")

    def _abort(self) -> None:
        """End an episode in progress: the child's next act() sees None and leaves."""
        if not self._running:
            return
        self._conn.send(None)
        while self._conn.recv()[0] != "exit":  # an observation sent meanwhile, then the exit
            self._conn.send(None)
        self._running = False


def register() -> None:
    """Register ``dgbench/MetaControl-v0`` with gymnasium (idempotent)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="dgbench.learning.env:MetaControlEnv")


register()
