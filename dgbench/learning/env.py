"""The meta-control environment: one step is one iteration of the dynamic grasping pipeline.

``dgbench/MetaControl-v0`` (paper, Sec. "Learning a Meta-controller"): the observation is the
agent interface's 5-iteration stacked state as its flat float32 array (``FLAT_DIM`` = 565), the
action (T_L, T_T) in Box([0, 0], [8, 4]), the reward 1 when the object is grasped and lifted
and 0 otherwise. An episode terminates on success, collision, knock-over or an error, and is
truncated at the end of the trajectory or the time cap. Scenes are drawn from the training seed
space of the setup (never the frozen evaluation trials); the scene index comes from the
environment's generator, seeded by ``reset(seed=...)``, or from ``reset(options={"scene": k})``.

    import gymnasium as gym
    import dgbench  # registers dgbench/MetaControl-v0 (dgbench.register_envs)
    env = gym.make("dgbench/MetaControl-v0")
    # or, with nothing imported: gym.make("dgbench:dgbench/MetaControl-v0")

How a step runs. Each ``reset`` forks one child process that builds the benchmark's own
:class:`~dgbench.pipeline.episode.Episode` for the scene and serves it over a pipe: the child
sends the observation, the environment's ``step`` sends the action, the child calls
``Episode.step`` and answers with the next observation or the episode's end. A trial plans in
a fresh process whose first act is to seed OMPL (DESIGN.md § Determinism), so the child seeds
OMPL from the trial's seed before anything else, and the episode is exactly the benchmark's.
What every episode needs (the robot's world base, the planning scenes, the predictor, the
grasps) is built once in the forking process before its first fork, so a fork is cheap. An
episode left unfinished (``reset`` or ``close`` mid-episode) is told to leave and reaped;
the children also die with the process that forked them.

Where the children fork from. ``os.fork`` needs no re-import of ``__main__``, so the
environment works from a script without a main guard, ``python -c``, a script on stdin and a
notebook. The children fork from the calling process itself, unless forking there would give
episodes that are not the benchmark's: when the process has already used (or seeded) OMPL,
whose generator can then no longer be seeded, or when it loaded numpy before dgbench pinned
the numerics (``import gymnasium`` before ``import dgbench``: :mod:`dgbench.numerics`). Then
the environment starts a host interpreter of its own (``sys.executable -c``, importing this
module first), which forks the episodes and hands each one's pipe to the environment; the
host never plans. ``env.unwrapped.fork_from`` says which ("this process" or "host"), and
``host_reason`` why. The host path is the only difference; the episodes are the same.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import traceback
import weakref
from dataclasses import dataclass
from multiprocessing import Pipe
from multiprocessing.connection import Connection
from pathlib import Path

import gymnasium as gym
import numpy as np

from .. import ENV_ID, register_envs
from ..api import ACTION_HIGH, ACTION_LOW, MetaParams
from ..api.observation import FLAT_DIM
from ..scenario.setups import SETUPS

TERMINAL = ("success", "collision", "knocked_over", "error")  # the others are time limits: truncated
SCENES = 2**31  # training scene indices are drawn from [0, SCENES)
AGENT_NAME = "meta_control_env"
REAP_SECONDS = 5.0  # how long an episode told to leave may take before it is killed


@dataclass(frozen=True)
class EpisodeEnd:
    """What the child sends when its episode is over."""

    outcome: str
    success: bool
    grasp_time: float | None
    episode_time: float


# ---------------------------------------------------------------------------------- the child


def _die_with_parent(parent: int) -> None:
    """Linux: SIGKILL this process when the thread that forked it dies (no orphan episodes)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:  # the parent died before the prctl took effect
        os._exit(1)


def _serve_episode(conn: Connection, setup: str, index: int, parts: _Parts) -> None:
    """In a fresh child: seed OMPL first, then serve one episode's observations over ``conn``."""
    from ..pipeline.episode import Episode, EpisodeConfig
    from ..pipeline.motion_planner import seed_ompl
    from ..scenario.setups import training_trial
    from ..seeding import derive_seed

    try:
        trial = training_trial(SETUPS[setup], index, parts.checker)
        seed_ompl(derive_seed(trial.seed, "planner"))
        episode = Episode(setup, trial, AGENT_NAME, parts.grasps[trial.object],
                          EpisodeConfig(benchmark_version="training"), prebuilt=parts.prebuilt)
        obs = episode.reset()
        conn.send(("obs", obs.flat()))
        while True:
            action = conn.recv()
            if action is None:  # the environment was reset or closed mid-episode
                return
            obs, result = episode.step(MetaParams(float(action[0]), float(action[1])))
            if result is not None:
                r = result.trial
                conn.send(("end", EpisodeEnd(r.outcome, r.success, r.grasp_time, r.episode_time)))
                return
            conn.send(("obs", obs.flat()))
    except EOFError:  # the environment went away
        return
    except BaseException as e:  # noqa: BLE001  (a pipeline failure: the environment raises it)
        try:
            conn.send(("error", f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=8)}"))
        except OSError:
            pass


@dataclass
class _Parts:
    """What every episode of one forking process shares, built there once before the first fork."""

    checker: object
    grasps: dict
    prebuilt: object

    @classmethod
    def build(cls) -> _Parts:
        from ..sim.assets import import_pybullet_quietly

        import_pybullet_quietly()
        from ..pipeline.episode import Prebuilt, warm_up
        from ..scenario.grasps import load_grasps
        from ..sim.clearance import RobotClearance

        warm_up()
        return cls(RobotClearance(), load_grasps(), Prebuilt.build())


class _Forker:
    """Forks episode children from this process (which must never have planned)."""

    def __init__(self, setup: str):
        self.setup = setup
        self._parts: _Parts | None = None

    def fork(self, index: int, close_in_child: tuple = ()) -> tuple[Connection, int]:
        if _ompl_used():  # the children could not seed OMPL
            raise RuntimeError("cannot fork episodes from a process that has used OMPL")
        if self._parts is None:
            self._parts = _Parts.build()
        ours, theirs = Pipe()
        parent = os.getpid()
        pid = os.fork()
        if pid == 0:  # the child: one episode, then leave without any cleanup (os._exit)
            try:
                signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's; it tells us to leave
                _die_with_parent(parent)
                ours.close()
                for c in close_in_child:
                    c.close()
                _serve_episode(theirs, self.setup, index, self._parts)
            finally:
                os._exit(0)
        theirs.close()
        return ours, pid


def _ompl_used() -> bool:
    """Whether this process has planned or seeded OMPL (through dgbench's planner: the only way
    an episode would; a process that never imported it has done neither)."""
    planner = sys.modules.get("dgbench.pipeline.motion_planner")
    return planner is not None and (planner._OMPL_RNG.used or planner._OMPL_RNG.seed is not None)


def _reap(pid: int) -> None:
    """Wait for a child that was told to leave (or has ended), killing it after REAP_SECONDS."""
    deadline = time.monotonic() + REAP_SECONDS
    try:
        while os.waitpid(pid, os.WNOHANG) == (0, 0):
            if time.monotonic() > deadline:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                return
            time.sleep(0.002)
    except ChildProcessError:  # already reaped
        pass


# ---------------------------------------------------------------------------------- the host


def _host_main(fd: int, setup: str) -> None:
    """The host interpreter: per request (a scene index) fork an episode child and send the
    environment its end of the child's pipe; leave when the environment says so or goes away."""
    from multiprocessing import reduction

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the environment's
    control = Connection(fd)
    forker, children = _Forker(setup), []
    try:
        while True:
            try:
                request = control.recv()
            except EOFError:
                break
            if request is None:
                break
            for pid in list(children):  # reap the episodes that ended meanwhile
                if os.waitpid(pid, os.WNOHANG) != (0, 0):
                    children.remove(pid)
            try:
                ours, pid = forker.fork(int(request), close_in_child=(control,))
            except Exception as e:  # noqa: BLE001  (building the parts failed: the environment raises it)
                control.send(("error", f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=8)}"))
                continue
            children.append(pid)
            control.send(("child", pid))
            reduction.send_handle(control, ours.fileno(), os.getppid())
            ours.close()
    finally:
        for pid in children:  # told to leave by the environment before it let the host go
            _reap(pid)
        os._exit(0)


class _Host:
    """The environment's own host interpreter (see the module docstring)."""

    def __init__(self, setup: str):
        ours, theirs = Pipe()
        root = str(Path(__file__).resolve().parents[2])  # where this dgbench is importable from
        code = (f"import sys\nif {root!r} not in sys.path: sys.path.insert(0, {root!r})\n"
                f"from dgbench.learning.env import _host_main\n_host_main({theirs.fileno()}, {setup!r})")
        self.proc = subprocess.Popen([sys.executable, "-c", code], pass_fds=(theirs.fileno(),),
                                     stdin=subprocess.DEVNULL)
        theirs.close()
        self.conn = ours

    def fork(self, index: int) -> tuple[Connection, None]:
        from multiprocessing import reduction

        try:
            self.conn.send(index)
            kind, payload = self.conn.recv()
            if kind == "error":
                raise RuntimeError(f"the environment's host process could not fork scene {index}: {payload}")
            return Connection(reduction.recv_handle(self.conn)), None
        except (EOFError, OSError):
            raise RuntimeError(f"the environment's host process died (exit code {self.proc.poll()})") from None

    def close(self) -> None:
        try:
            self.conn.send(None)
        except OSError:
            pass
        self.conn.close()
        try:
            self.proc.wait(timeout=REAP_SECONDS + 5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _host_reason(numerics_late: bool) -> str | None:
    """Why episodes cannot fork from this process, or None when they can."""
    if _ompl_used():
        return "this process has used OMPL, whose generator its children could not seed"
    if numerics_late:
        return "this process loaded numpy before dgbench pinned the numerics"
    return None


def _numerics_late() -> bool:
    """Whether this process missed the pinned numerics that a fresh interpreter would get."""
    from .. import numerics

    pinned_env = all(os.environ.get(k) == v for k, v in numerics.PINNED.items())
    return numerics.pinnable() and pinned_env and bool(numerics.check())


class _Processes:
    """The live processes of one environment, apart from it, so that a finalizer can end them."""

    def __init__(self):
        self.conn: Connection | None = None  # the episode in progress
        self.pid: int | None = None  # its process, when this process forked it (else the host reaps it)
        self.host: _Host | None = None

    def end_episode(self) -> None:
        if self.conn is not None:
            try:
                self.conn.send(None)  # the child's next recv() sees it and leaves
            except OSError:
                pass
            self.conn.close()
            self.conn = None
        if self.pid is not None:
            _reap(self.pid)
            self.pid = None

    def close(self) -> None:
        self.end_episode()
        if self.host is not None:
            self.host.close()
            self.host = None


# ---------------------------------------------------------------------------------- the environment


class MetaControlEnv(gym.Env):
    """See the module docstring. ``setup``: the training setup (the paper trains on blocks_3_6)."""

    metadata = {"render_modes": []}

    def __init__(self, setup: str = "blocks_3_6"):
        if setup not in SETUPS:
            raise ValueError(f"unknown setup {setup!r}; expected one of {sorted(SETUPS)}")
        self.setup = setup
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (FLAT_DIM,), np.float32)
        self.action_space = gym.spaces.Box(np.asarray(ACTION_LOW, np.float32), np.asarray(ACTION_HIGH, np.float32))
        self._procs = _Processes()
        self._finalizer = weakref.finalize(self, _Processes.close, self._procs)
        self._forker = _Forker(setup)
        self._numerics_late: bool | None = None
        self.host_reason: str | None = None  # why episodes fork from the host, once they do
        self._running = False  # an episode is in progress
        self._last = np.zeros(FLAT_DIM, np.float32)
        self.scene_index: int | None = None

    @property
    def fork_from(self) -> str:
        """Where the episodes fork from: "this process" or "host" (see the module docstring)."""
        return "host" if self._procs.host is not None else "this process"

    # ------------------------------------------------------------------ gymnasium

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._running = False
        self._procs.end_episode()
        index = int(self.np_random.integers(SCENES)) if not options or "scene" not in options else int(options["scene"])
        self.scene_index = index
        procs = self._procs
        if procs.host is None:
            if self._numerics_late is None:
                self._numerics_late = _numerics_late()  # fixed once numpy is loaded
            self.host_reason = _host_reason(self._numerics_late)
            if self.host_reason is not None:
                procs.host = _Host(self.setup)
        if procs.host is not None:
            procs.conn, procs.pid = procs.host.fork(index)
        else:
            procs.conn, procs.pid = self._forker.fork(index)
        self._running = True
        kind, payload = self._receive()
        if kind != "obs":  # an episode that ends before its first decision cannot happen
            self._end()
            raise RuntimeError(f"scene {index}: the episode ended before its first iteration ({payload})")
        self._last = payload
        return payload, {"scene": index}

    def step(self, action):
        if not self._running:
            raise RuntimeError("step() before reset(), or after the episode ended")
        a = np.asarray(action, dtype=np.float64).reshape(2)
        try:
            self._procs.conn.send(a)
        except OSError:
            pass  # the child is gone: _receive says so
        kind, payload = self._receive()
        if kind == "obs":
            self._last = payload
            return payload, 0.0, False, False, {}
        self._end()
        end: EpisodeEnd = payload
        info = {"outcome": end.outcome, "grasp_time": end.grasp_time, "episode_time": end.episode_time,
                "scene": self.scene_index}
        terminated = end.outcome in TERMINAL
        return self._last, float(end.success), terminated, not terminated, info

    def close(self):
        self._running = False
        self._finalizer()  # ends the episode in progress and the host; once
        super().close()

    # ------------------------------------------------------------------ the episode process

    def _receive(self):
        try:
            message = self._procs.conn.recv()
        except (EOFError, OSError):
            message = ("error", "the episode process died without a result")
        if message[0] == "error":
            self._end()
            raise RuntimeError(f"scene {self.scene_index}: {message[1]}")
        return message

    def _end(self) -> None:
        """The episode is over (its child leaves by itself): close its pipe and reap it."""
        self._running = False
        procs = self._procs
        if procs.conn is not None:
            procs.conn.close()
            procs.conn = None
        if procs.pid is not None:
            _reap(procs.pid)
            procs.pid = None


register_envs()  # the one registration, dgbench's (a no-op once `import dgbench` has run it)

__all__ = ["ENV_ID", "EpisodeEnd", "MetaControlEnv", "SCENES", "TERMINAL"]
