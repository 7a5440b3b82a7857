"""The benchmark's side of an agent in its own process: start it, open an episode, relay act().

`AgentProcess` starts the confined process (`agent_side`) of one worker, which builds the agent
once; `AgentProcess.episode()` has it fork a child for one episode and returns a `RemoteAgent`,
which the episode drives exactly like an in-process agent (``reset``, ``act``). Inside ``act`` it
sends the current iteration's state, executes the agent's tool calls on the episode's real
`Tools` (charged exactly as in-process), and returns the action. What the agent sends back is
untrusted JSON (`wire`), checked here. Every fault ends only the trial, as an `AgentError`:
no answer within the decision timeout (the child is killed), a dead process, a message the
protocol does not allow, CPU past the allowance.

The allowance: the virtual clock charges every decision the cost model's constant; in exchange
an agent may use at most ``allowance_start + allowance_per_decision * decisions`` seconds in an
episode, counted both as its process's CPU time (all its threads, between decisions too, read
from the kernel's accounting in ``/proc/<pid>/stat``, never from the agent) and as the wall
time it takes to answer (tool calls excluded: the episode runs those), whichever is larger:
so neither a background thread nor a sleep while something else computes is free. An agent
far below the allowance (the built-ins use well under a millisecond per decision) always
passes and one far above always fails; only one near the limit can go either way.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from ..api import AgentError, EpisodeInfo, MetaParams, Observation
from ..api.params import RejectedAction
from ..plugins import AgentSpec, static_identity
from .wire import Channel, Timeout, WireError, number, text

_CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
_TOOLS = {"now": 0, "time_left": 0, "predict": 1, "predict_many": 1, "grasp_ik": 1, "plan": 2}


@dataclass(frozen=True)
class Limits:
    """What an agent's process may use. Not part of the rows: a run within the limits has the same
    rows whatever they are."""

    decision_timeout: float = 120.0  # s of wall clock the agent may take to answer reset() or act()
    memory_gib: float = 4.0  # address space of the agent's process
    allowance_per_decision: float = 0.05  # s (CPU, or wall to answer) per decision, on average over the episode
    allowance_start: float = 5.0  # s on top, for reset() and the first decisions
    cpu_seconds: int = 3600  # rlimit per process: a backstop for a process that escapes the episode's count
    startup_timeout: float = 600.0  # s to import and build the agent


def prepare(spec: str, params: dict, limits: Limits = Limits()) -> AgentSpec:
    """`plugins.prepare_agent`, but the agent's code runs only in a confined process of its own:
    its name, converted parameters and origin come from there; its identity is computed here,
    from its source file, without running it."""
    with _Started({"mode": "prepare", "spec": spec, "params": dict(params)}, limits) as started:
        reply = started.reply
    if reply["op"] != "prepared" or not isinstance(reply.get("params"), list):
        raise WireError(f"unexpected answer to prepare: {reply.get('op')!r}")
    pairs = []
    for pair in reply["params"]:
        if not (isinstance(pair, list) and len(pair) == 2 and isinstance(pair[0], str)):
            raise WireError("malformed parameters in the answer to prepare")
        if pair[1] is not None and not isinstance(pair[1], (bool, int, float, str)):
            raise WireError(f"parameter {pair[0]!r} is not plain data")
        pairs.append((pair[0], pair[1]))
    return AgentSpec(spec, text(reply, "name", 200), tuple(sorted(pairs)), text(reply, "origin", 500), static_identity(spec))


def list_isolated(limits: Limits = Limits()) -> list[dict]:
    """`plugins.list_agents` as plain rows (name, parameters, reads, origin, error), loaded only in a
    confined process of its own: listing installed plugins runs none of their code here."""
    with _Started({"mode": "list", "spec": "list-agents", "params": {}}, limits) as started:
        reply = started.reply
    rows = reply.get("agents")
    if reply["op"] != "listed" or not isinstance(rows, list):
        raise WireError(f"unexpected answer to list: {reply.get('op')!r}")
    out = []
    for r in rows:
        if not isinstance(r, dict):
            raise WireError("a malformed row in the agent list")
        params = r.get("parameters")
        out.append({"name": text(r, "name", 200), "origin": text(r, "origin", 500),
                    "error": text(r, "error") if isinstance(r.get("error"), str) else None,
                    "parameters": [str(p)[:200] for p in params] if isinstance(params, list) else [],
                    "reads": text(r, "reads", 500) if isinstance(r.get("reads"), str) else ""})
    return out


class _Started:
    """The agent's process started with `config`, its first answer read (AgentError if it names one)."""

    def __init__(self, config: dict, limits: Limits):
        self.scratch = Path(tempfile.mkdtemp(prefix="dgbench-agent-"))
        mine, theirs = socket.socketpair()
        self.proc = subprocess.Popen([sys.executable, "-m", "dgbench.isolation.agent_side", str(theirs.fileno())],
                                     pass_fds=[theirs.fileno()], stdin=subprocess.DEVNULL)
        theirs.close()
        self.sock = mine
        self.channel = Channel(mine, limits.startup_timeout)
        self.channel.send_pickle({**config, "scratch": str(self.scratch), "memory_bytes": int(limits.memory_gib * 2**30),
                           "cpu_seconds": int(limits.cpu_seconds)})
        try:
            self.reply = self.channel.recv_untrusted()
        except WireError as e:
            self.close()
            raise AgentError(config["spec"], f"its process did not start ({e}; exit status {self.proc.poll()})") from None
        if self.reply["op"] == "agent_error":
            self.close()
            raise AgentError(text(self.reply, "agent", 200), text(self.reply, "message"))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        self.sock.close()
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            _kill_group(self.proc.pid)
            self.proc.wait()
        shutil.rmtree(self.scratch, ignore_errors=True)


class AgentProcess:
    """One worker's confined agent process: the agent built once, a forked child per episode."""

    def __init__(self, spec: AgentSpec, limits: Limits = Limits()):
        self.spec, self.limits = spec, limits
        self._started: _Started | None = None
        self._start()

    def _start(self) -> None:
        self._started = _Started({"mode": "serve", "spec": self.spec.spec, "params": dict(self.spec.params),
                                  "agent_name": self.spec.label}, self.limits)
        reply = self._started.reply
        if reply["op"] != "ready":
            raise WireError(f"unexpected answer from the agent's process: {reply['op']!r}")
        self.enforced = [str(x) for x in reply.get("enforced", [])]
        self.skipped = [str(x) for x in reply.get("skipped", [])]

    def episode(self) -> RemoteAgent:
        """A fresh child for one episode (the process is restarted if it died)."""
        for attempt in (0, 1):
            if self._started is None or self._started.proc.poll() is not None:
                if self._started is not None:
                    self._started.close()
                self._start()
            ours, theirs = socket.socketpair()
            try:
                socket.send_fds(self._started.sock, [b"e"], [theirs.fileno()])
                reply = self._started.channel.recv_untrusted()
                pid = int(number(reply, "pid"))
            except (OSError, WireError):
                ours.close()
                self._started.close()
                self._started = None
                if attempt:
                    raise
                continue
            finally:
                theirs.close()
            if _parent_of(pid) != self._started.proc.pid:  # only ever signal the process we started
                ours.close()
                raise WireError(f"the agent's process named pid {pid}, which is not its child")
            _share_a_core(pid)
            return RemoteAgent(self.spec.label, Channel(ours, self.limits.decision_timeout), pid, self.limits)
        raise AssertionError("unreachable")

    def close(self) -> None:
        if self._started is not None:
            self._started.close()
            self._started = None


class RemoteAgent:
    """One episode's agent in its child process; ``reset``/``act`` as an in-process agent's."""

    def __init__(self, name: str, channel: Channel, pid: int, limits: Limits):
        self.name, self.channel, self.pid, self.limits = name, channel, pid, limits
        self.decisions = 0
        self.own_seconds = 0.0  # wall time spent waiting for the agent's answers (not in tools)

    def reset(self, info: EpisodeInfo) -> None:
        self._send(("reset", info), "reset")
        self._answer("reset")

    def act(self, obs: Observation):
        self._send(("act", obs.latest.to_row64()), "act")
        tools = obs.tools
        while True:
            reply = self._answer("act")
            op = reply["op"]
            if op == "tool":
                self._send(self._tool(tools, reply), "act")
                continue
            self.decisions += 1
            self._check_cpu()
            if op == "action":
                return MetaParams(number(reply, "look_ahead"), number(reply, "time_budget"))
            if op == "rejected":
                return RejectedAction(text(reply, "message"))
            raise WireError(f"'{op}' where an action belongs")

    def finish(self) -> None:
        """Ends the episode's child and whatever it started in its group (called by the worker)."""
        self.channel.close()
        _kill_group(self.pid)

    def detach(self) -> None:
        """Closes this process's copy of the socket (the worker's, after forking the episode)."""
        self.channel.close()

    # ------------------------------------------------------------------

    def _send(self, message, call: str) -> None:
        try:
            self.channel.send_pickle(message)
        except WireError as e:
            raise AgentError(self.name, f"{call}(): the agent's process is gone ({e})") from None

    def _answer(self, call: str) -> dict:
        t0 = time.perf_counter()
        try:
            reply = self.channel.recv_untrusted()
        except Timeout:
            _kill_group(self.pid)
            raise AgentError(self.name, f"{call}() gave no answer within {self.limits.decision_timeout:g} s "
                             "(--decision-timeout); its process was killed") from None
        except WireError as e:
            _kill_group(self.pid)
            raise AgentError(self.name, f"{call}(): {e}; the agent's process ended or broke the protocol "
                             f"(memory limit {self.limits.memory_gib:g} GiB)") from None
        finally:
            self.own_seconds += time.perf_counter() - t0
        op = reply["op"]
        if op == "raised":
            raise AgentError(self.name, text(reply, "message"))
        if op == "agent_error":
            raise AgentError(text(reply, "agent", 200), text(reply, "message"))
        if call == "reset" and op != "ok":
            raise AgentError(self.name, f"reset(): '{op}' where 'ok' belongs")
        return reply

    def _tool(self, tools, reply: dict):
        name, args = reply.get("name"), reply.get("args")
        if name not in _TOOLS or not isinstance(args, list) or len(args) != _TOOLS[name]:
            raise AgentError(self.name, f"act(): a tool call the protocol does not allow: {str(name)[:40]!r}")
        if name in ("predict_many", "grasp_ik") and (not isinstance(args[0], list) or len(args[0]) > 4096):
            raise AgentError(self.name, f"act(): {name}() needs a list of numbers")
        try:
            return ("ok", getattr(tools, name)(*args))
        except (ValueError, TypeError) as e:  # a bad argument: the agent's to catch, as in-process
            return ("raise", (type(e).__name__, str(e)))
        except AgentError:
            raise
        except RuntimeError as e:  # ToolsUnavailable and the like
            return ("raise", (type(e).__name__, str(e)))

    def _check_cpu(self) -> None:
        cpu = _cpu_seconds(self.pid) or 0.0
        allowed = self.limits.allowance_start + self.limits.allowance_per_decision * self.decisions
        if max(cpu, self.own_seconds) > allowed:
            raise AgentError(self.name, f"used {cpu:.2f} CPU s and {self.own_seconds:.2f} s to answer in {self.decisions} "
                             f"decisions, over its allowance of {self.limits.allowance_start:g} s + "
                             f"{self.limits.allowance_per_decision:g} s per decision (--agent-allowance; the virtual clock "
                             "charges a decision a constant, so an agent's own computation is limited instead)")


def _share_a_core(pid: int) -> None:
    """Runs the agent's child on the core this worker is pinned to, if it is pinned to one (the runner
    pins sandboxed workers, `runner.LocalPool`): the episode and its agent take turns, and waking a
    process on another core costs far more than a switch on one (in virtual machines above all)."""
    try:
        mine = os.sched_getaffinity(0)
        if len(mine) == 1:
            os.sched_setaffinity(pid, mine)
    except (OSError, AttributeError):
        pass


def _stat(pid: int) -> list[str] | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rpartition(")")[2].split()
    except OSError:
        return None


def _parent_of(pid: int) -> int | None:
    fields = _stat(pid)
    return int(fields[1]) if fields else None


def _cpu_seconds(pid: int) -> float | None:
    """utime + stime + the reaped children's, from the kernel (field 14..17 of /proc/<pid>/stat)."""
    fields = _stat(pid)
    if not fields:
        return None
    return sum(int(v) for v in fields[11:15]) / _CLK_TCK


def _kill_group(pid: int) -> None:
    for kill in (os.killpg, os.kill):
        try:
            kill(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
