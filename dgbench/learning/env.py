"""The meta-control environment: one step is one iteration of the dynamic grasping pipeline.

``dgbench/MetaControl-v0`` (paper, Sec. "Learning a Meta-controller"): the observation is the
agent interface's 5-iteration stacked state as its flat float32 array (``FLAT_DIM`` = 565), the
action (T_L, T_T) in Box([0, 0], [8, 4]), the reward 1 when the object is grasped and lifted
and 0 otherwise. An episode terminates on success, collision, knock-over or an error, and is
truncated at the end of the trajectory or the time cap.

How a step runs. The episode loop calls its agent; here the agent is a proxy in another
process. ``reset`` forks a child from this process, which seeds OMPL first (a trial plans in a
fresh process, DESIGN.md § Determinism) and runs the benchmark's own episode; each time the
episode asks its agent, the child sends the observation through a pipe and waits for the
action that ``step`` sends. The episode is therefore exactly the benchmark's, and this process
never plans. Scenes are drawn from the training seed space of the setup (never the frozen
evaluation trials); the scene index comes from the environment's generator, seeded by
``reset(seed=...)``.

    import gymnasium as gym
    env = gym.make("dgbench.learning.env:dgbench/MetaControl-v0")  # imports the module, which registers it
"""

from __future__ import annotations

import os
import pickle
import signal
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
    """The episode's agent in the child: asks the parent for every action."""

    name = "meta_control_env"

    def __init__(self, fd_out: int, fd_in: int):
        self.out, self.inp = os.fdopen(fd_out, "wb"), os.fdopen(fd_in, "rb")

    def act(self, obs):
        _send(self.out, ("obs", obs.flat()))
        action = pickle.load(self.inp)
        return MetaParams(float(action[0]), float(action[1]))


def _send(f, message) -> None:
    pickle.dump(message, f)
    f.flush()


class MetaControlEnv(gym.Env):
    """See the module docstring. ``setup``: the training setup (the paper trains on blocks_3_6)."""

    metadata = {"render_modes": []}

    def __init__(self, setup: str = "blocks_3_6"):
        if setup not in SETUPS:
            raise ValueError(f"unknown setup {setup!r}; expected one of {sorted(SETUPS)}")
        self.setup = setup
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (FLAT_DIM,), np.float32)
        self.action_space = gym.spaces.Box(np.asarray(ACTION_LOW, np.float32), np.asarray(ACTION_HIGH, np.float32))
        from ..sim.clearance import RobotClearance

        warm_up()
        self._checker = RobotClearance()
        self._grasps = load_grasps()
        self._prebuilt = Prebuilt.build()
        self._child: tuple[int, object, object] | None = None  # pid, to-child, from-child
        self._last = np.zeros(FLAT_DIM, np.float32)
        self.scene_index: int | None = None

    # ------------------------------------------------------------------ gymnasium

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._stop_child()
        index = int(self.np_random.integers(SCENES)) if not options or "scene" not in options else int(options["scene"])
        self.scene_index = index
        trial = training_trial(SETUPS[self.setup], index, self._checker)
        self._start_child(trial)
        kind, payload = self._receive()
        if kind != "obs":  # an episode that ends before its first decision cannot happen
            raise RuntimeError(f"scene {index}: the episode ended before its first iteration ({payload})")
        self._last = payload
        return payload, {"scene": index}

    def step(self, action):
        if self._child is None:
            raise RuntimeError("step() before reset(), or after the episode ended")
        a = np.asarray(action, dtype=np.float64).reshape(2)
        _send(self._child[1], a)
        kind, payload = self._receive()
        if kind == "obs":
            self._last = payload
            return payload, 0.0, False, False, {}
        end: EpisodeEnd = payload
        self._stop_child()
        info = {"outcome": end.outcome, "grasp_time": end.grasp_time, "episode_time": end.episode_time,
                "scene": self.scene_index}
        terminated = end.outcome in TERMINAL
        return self._last, float(end.success), terminated, not terminated, info

    def close(self):
        self._stop_child()
        super().close()

    # ------------------------------------------------------------------ the child

    def _start_child(self, trial) -> None:
        down_r, down_w = os.pipe()  # parent -> child: actions
        up_r, up_w = os.pipe()  # child -> parent: observations, the end
        pid = os.fork()
        if pid == 0:  # the child: run the benchmark's episode, then leave without cleanup
            code = 0
            try:
                os.close(down_w)
                os.close(up_r)
                from ..pipeline.motion_planner import seed_ompl

                seed_ompl(derive_seed(trial.seed, "planner"))
                agent = _PipeAgent(up_w, down_r)
                r = run_episode(self.setup, trial, agent, agent.name, self._grasps[trial.object],
                                EpisodeConfig(benchmark_version="training"), prebuilt=self._prebuilt).trial
                _send(agent.out, ("end", EpisodeEnd(r.outcome, r.success, r.grasp_time, r.episode_time)))
            except BaseException:  # noqa: BLE001  (the parent sees the pipe close)
                code = 1
            os._exit(code)
        os.close(down_r)
        os.close(up_w)
        self._child = (pid, os.fdopen(down_w, "wb"), os.fdopen(up_r, "rb"))

    def _receive(self):
        try:
            return pickle.load(self._child[2])
        except EOFError:
            pid = self._child[0]
            self._stop_child()
            raise RuntimeError(f"scene {self.scene_index}: the episode process {pid} died without a result") from None

    def _stop_child(self) -> None:
        if self._child is None:
            return
        pid, to_child, from_child = self._child
        self._child = None
        for f in (to_child, from_child):
            try:
                f.close()
            except OSError:
                pass
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        os.waitpid(pid, 0)


def register() -> None:
    """Register ``dgbench/MetaControl-v0`` with gymnasium (idempotent)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="dgbench.learning.env:MetaControlEnv")


register()
