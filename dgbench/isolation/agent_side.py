"""The agent's process: confined first, then the agent built, then one forked child per episode.

Started by `host.AgentProcess` as ``python -m dgbench.isolation.agent_side FD`` on one end of a
socket pair. It reads its configuration (trusted, from the host), confines itself
(`confine`) before any of the agent's code is imported, then either

* ``prepare``: resolves the agent and converts its parameters (what `dgbench run` needs before
  it starts workers, so that not even the driver imports the agent's code), answers, and exits; or
* ``serve``: builds the agent once, answers ``ready``, and for every episode the host opens
  forks a child that serves that episode on the socket it was handed, so every episode starts
  from the agent as built, as the in-process runner's forked episodes do.

This module imports the agent API and the plugin registry only: nothing of the simulator is in
this process for an agent to find.
"""

from __future__ import annotations

import os
import signal
import socket
import sys
from pathlib import Path

from ..api import (
    HISTORY,
    AgentError,
    EpisodeInfo,
    GraspIK,
    IterationState,
    Observation,
    PlanOutcome,
    Tools,
    ToolsUnavailable,
    sanitize,
)
from ..api.errors import raised
from .confine import confine, die_with_parent
from .wire import Channel, WireError

_RAISABLE = {e.__name__: e for e in (ValueError, TypeError, ToolsUnavailable, RuntimeError)}


def main(argv: list[str]) -> int:
    sock = socket.socket(fileno=int(argv[1]))
    control = Channel(sock)
    config = control.recv_trusted()
    scratch = Path(config["scratch"])
    scratch.mkdir(parents=True, exist_ok=True)
    os.environ["TMPDIR"] = str(scratch)  # tempfile's folder: the one place the agent may write
    confined = confine(scratch, int(config["memory_bytes"]), int(config["cpu_seconds"]), int(config.get("max_processes", 0)))
    # Before any of the agent's code runs, so that the report is this module's, not the agent's:
    control.send_json({"op": "confined", "enforced": confined.enforced, "skipped": confined.skipped,
                       "reasons": confined.reasons})
    from .. import plugins  # after confine: resolving an agent runs its module's code
    try:
        if config["mode"] == "list":
            control.send_json({"op": "listed", "agents": _listing(plugins)})
            return 0
        if config["mode"] == "prepare":
            chosen = plugins.prepare_agent(config["spec"], config["params"], check=True)
            control.send_json({"op": "prepared", "name": chosen.name, "params": [list(p) for p in chosen.params],
                             "origin": chosen.origin})
            return 0
        agent = plugins.make_agent(config["spec"], dict(config["params"]))
    except AgentError as e:
        control.send_json({"op": "agent_error", "agent": str(e.agent), "message": str(e.message)})
        return 1
    except BaseException as e:  # noqa: BLE001  (what make_agent does not name: report it, do not hang the host)
        control.send_json({"op": "agent_error", "agent": str(config["spec"]), "message": f"{type(e).__name__}: {e}"})
        return 1
    control.send_json({"op": "ready"})
    signal.signal(signal.SIGCHLD, signal.SIG_IGN)  # episodes' children reap themselves
    while True:
        try:
            _, fds, _, _ = socket.recv_fds(sock, 16, 1)
        except OSError:
            fds = []
        if not fds:  # the host closed: the run is over
            _close(agent)
            return 0
        pid = os.fork()
        if pid == 0:
            sock.close()
            os.setpgid(0, 0)  # its own group, which the host kills at the episode's end
            die_with_parent()  # a fork does not inherit the zygote's death signal
            signal.signal(signal.SIGCHLD, signal.SIG_DFL)
            code = 0
            try:
                _serve_episode(agent, config["agent_name"], Channel(socket.socket(fileno=fds[0])))
            except BaseException:  # noqa: BLE001
                code = 1
            os._exit(code)
        os.close(fds[0])
        control.send_json({"op": "forked", "pid": pid})


def _listing(plugins) -> list[dict]:
    """What ``dgbench list-agents`` shows of every registered agent, as plain data."""
    rows = []
    for a in plugins.list_agents():
        row = {"name": a.name, "origin": a.origin, "error": a.error, "parameters": [], "reads": ""}
        if a.cls is not None:
            try:
                row["parameters"] = [str(p) for p in plugins.agent_parameters(a.cls)]
                reads = getattr(a.cls, "reads", None)
                row["reads"] = str(reads()) if callable(reads) else ""
            except Exception as e:  # noqa: BLE001  (one broken agent does not hide the others)
                row["error"] = f"{type(e).__name__}: {e}"
        rows.append(row)
    return rows


class _RemoteTools(Tools):
    """The metered tools, executed by the episode on the other end of the socket."""

    def __init__(self, channel: Channel):
        self._channel = channel
        self.open = True

    def _call(self, name: str, *args):
        if not self.open:
            raise ToolsUnavailable(f"Tools.{name}() was called outside the act() call that got these tools")
        self._channel.send_json({"op": "tool", "name": name, "args": list(args)})
        kind, value = self._channel.recv_trusted()
        if kind == "raise":
            raise _RAISABLE.get(value[0], RuntimeError)(value[1])
        return value

    def now(self) -> float:
        return self._call("now")

    def time_left(self) -> float:
        return self._call("time_left")

    def predict(self, look_ahead: float) -> object:
        return self._call("predict", _plain(look_ahead))

    def predict_many(self, look_aheads) -> object:
        import numpy as np

        return self._call("predict_many", [_plain(t) for t in np.atleast_1d(np.asarray(look_aheads, dtype=object))])

    def grasp_ik(self, object_pose) -> GraspIK:
        import numpy as np

        return self._call("grasp_ik", [_plain(v) for v in np.ravel(np.asarray(object_pose, dtype=object))])

    def plan(self, look_ahead: float, budget: float) -> PlanOutcome:
        return self._call("plan", _plain(look_ahead), _plain(budget))


def _plain(v):
    """A tool argument as JSON can carry it exactly (a float's repr round-trips); the episode checks it."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return str(v)


def _serve_episode(agent, name: str, channel: Channel) -> None:
    states: list[IterationState] = []
    pad = IterationState.zeros()  # the padding state, built once
    while True:
        try:
            message = channel.recv_trusted()
        except WireError:
            return
        op = message[0]
        if op == "end":
            return
        if op == "reset":
            info: EpisodeInfo = message[1]
            try:
                agent.reset(info)
            except BaseException as e:  # noqa: BLE001  (sys.exit and KeyboardInterrupt too)
                channel.send_json(_raised(name, "reset", e))
                continue
            channel.send_json({"op": "ok"})
            continue
        states.append(IterationState.from_row64(message[1]))  # ("act", the current iteration's state)
        recent = states[-HISTORY:]
        tools = _RemoteTools(channel)
        obs = Observation((pad,) * (HISTORY - len(recent)) + tuple(recent),
                          (False,) * (HISTORY - len(recent)) + (True,) * len(recent), tools)
        try:
            raw = agent.act(obs)
        except BaseException as e:  # noqa: BLE001
            channel.send_json(_raised(name, "act", e))
            continue
        finally:
            tools.open = False
        try:
            sanitize(raw, name)  # the episode applies the rule again to the numbers; here only what it refuses
        except AgentError as e:
            channel.send_json({"op": "rejected", "message": str(e.message)})
            continue
        channel.send_json({"op": "action", "look_ahead": float(raw.look_ahead), "time_budget": float(raw.time_budget)})


def _close(agent) -> None:
    close = getattr(agent, "close", None)
    if callable(close):
        try:
            close()
        except Exception:  # noqa: BLE001  (the run is over; nothing to report it to)
            pass


def _raised(name: str, call: str, e: BaseException) -> dict:
    """The in-process runner's wording (pipeline.episode._agent_error), so rows agree: an AgentError
    naming this agent as it is, anything else (an AgentError naming another agent too) quoted."""
    if isinstance(e, AgentError) and e.agent == name:
        return {"op": "agent_error", "message": str(e.message)}
    return {"op": "raised", "message": raised(call, e)}


if __name__ == "__main__":
    sys.exit(main(sys.argv))
