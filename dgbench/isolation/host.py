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

import json
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from ..api import AgentError, EpisodeInfo, MetaParams, Observation
from ..api.params import RejectedAction
from ..plugins import AgentSpec, static_identity
from . import cgroup, container, netns
from .wire import Channel, Timeout, WireError, number, text

_TOOLS = {"now": 0, "time_left": 0, "predict": 1, "predict_many": 1, "grasp_ik": 1, "plan": 2}


@dataclass(frozen=True)
class Limits:
    """What an agent's process may use. Not part of the rows: a run within the limits has the same
    rows whatever they are."""

    decision_timeout: float = 120.0  # s of wall clock the agent may take to answer reset() or act()
    memory_gib: float = 4.0  # memory of the agent's whole tree (cgroup), and address space of each process
    allowance_per_decision: float = 0.05  # s (CPU, or wall to answer) per decision, on average over the episode
    allowance_start: float = 5.0  # s on top, for reset() and the first decisions
    cpu_seconds: int = 3600  # rlimit per process: a backstop for a process that escapes the episode's count
    startup_timeout: float = 600.0  # s to import and build the agent
    startup_cpu: float = 10.0  # CPU s the whole tree may use to import and build the agent (refused past it)
    max_processes: int = 64  # processes and threads of the whole tree (pids cgroup; else RLIMIT_NPROC)
    scratch_mib: int = 256  # size of the scratch tmpfs (TMPDIR, HOME), charged to the memory limit too
    output_bytes: int = 1 << 20  # stdout + stderr kept per agent process; the rest is dropped with a note
    close_grace: float = 5.0  # s the agent's close() and exit may take at the end before all is killed
    container: bool = True  # bubblewrap namespaces (container.py); skipped, and said so, where unavailable
    cgroup: bool = True  # a cgroup for the whole tree (cgroup.py); skipped, and said so, where unavailable
    # Folders the agent must never see (the run's scenarios and results): an agent file or a file a
    # parameter names inside one is refused, not shown (the container shows such files otherwise).
    never_shown: tuple[str, ...] = ()


def prepare(spec: str, params: dict, limits: Limits = Limits()) -> AgentSpec:
    """`plugins.prepare_agent`, but the agent's code runs only in a confined process of its own:
    its name, converted parameters and origin come from there; its identity is computed here,
    from its source file, without running it."""
    with _Started({"mode": "prepare", "spec": spec, "params": dict(params)}, limits,
                  _agent_files(spec, params, limits.never_shown)) as started:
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
    """The agent's process started with `config` in its container and cgroup, its first answer read
    (AgentError if it names one, or if its start-up used more CPU than `Limits.startup_cpu`).

    ``enforced``/``skipped``: what the host applied and checked from outside (namespaces compared
    with its own, every interface of its network namespace down, the cgroup's members, ``NoNewPrivs``
    and capabilities from ``/proc``), merged with
    what the agent's process reported of its own layer (Landlock, rlimits) before any of the
    agent's code ran."""

    def __init__(self, config: dict, limits: Limits, agent_files: list[Path] = ()):
        self.limits, self.label = limits, str(config.get("agent_name") or config["spec"])
        self.enforced: list[str] = []
        self.skipped: list[str] = []
        self.reasons: dict[str, str] = {}
        self.scratch_dir: Path | None = None
        self.tree: cgroup.Tree | None = None
        self.proc: subprocess.Popen | None = None
        self.zygote: int | None = None
        self._readers: list[threading.Thread] = []
        linux = sys.platform.startswith("linux")
        binary, why = container.bwrap() if limits.container and linux else (None, "not asked for (Limits.container)")
        if binary is not None and not container.works(binary):
            binary, why = None, f"{binary} cannot make namespaces here (user namespaces disabled?)"
        memory_bytes = int(limits.memory_gib * 2**30)
        if limits.cgroup and linux:
            self.tree, why_not = cgroup.Tree.create(memory_bytes, limits.max_processes)
        else:
            why_not = "not asked for (Limits.cgroup)"
        mine, theirs = socket.socketpair()
        inner = [sys.executable, "-m", "dgbench.isolation.agent_side", str(theirs.fileno())]
        fds = [theirs.fileno()]
        info_r = seccomp_fd = None
        if binary is not None:
            scratch = container.SCRATCH
            info_r, info_w = os.pipe()
            fds.append(info_w)
            program = container.seccomp_program()
            if program is not None:
                seccomp_fd = os.memfd_create("dgbench-seccomp", 0)
                os.write(seccomp_fd, program)
                os.lseek(seccomp_fd, 0, os.SEEK_SET)
                fds.append(seccomp_fd)
            argv = container.command(inner, list(agent_files), limits.scratch_mib << 20, binary, info_fd=info_w,
                                     seccomp_fd=seccomp_fd)
        else:
            self.scratch_dir = Path(tempfile.mkdtemp(prefix="dgbench-agent-"))
            scratch, argv = str(self.scratch_dir), inner
        self.sock = mine
        try:
            self.proc = subprocess.Popen(argv, pass_fds=fds, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                         stderr=subprocess.PIPE, preexec_fn=self.tree.join if self.tree else None)
        except BaseException:
            theirs.close()
            self.close()
            raise
        finally:
            if info_r is not None:
                os.close(info_w)
            if seccomp_fd is not None:
                os.close(seccomp_fd)
        theirs.close()
        budget = _OutputBudget(limits.output_bytes, self.label)
        for pipe in (self.proc.stdout, self.proc.stderr):
            t = threading.Thread(target=budget.forward, args=(pipe,), daemon=True, name="dgbench-agent-output")
            t.start()
            self._readers.append(t)
        self.zygote = _child_pid(info_r) if info_r is not None else self.proc.pid
        # Before the configuration is sent, so before any of the agent's code can run (netns.py).
        if info_r is None:
            self.network_down = (False, why)
        elif self.zygote is None:
            self.network_down = (False, "bwrap did not name the agent's process (--info-fd)")
        else:
            self.network_down = netns.loopback_down(self.zygote)
        self.channel = Channel(mine, limits.startup_timeout)
        self.channel.send_pickle({**config, "scratch": scratch, "memory_bytes": memory_bytes,
                                  "cpu_seconds": int(limits.cpu_seconds),
                                  "max_processes": 0 if self.tree else int(limits.max_processes)})
        self.meter = self.tree if self.tree is not None else cgroup.SessionTree(self.zygote or self.proc.pid)
        deadline = time.monotonic() + limits.startup_timeout
        try:
            confined = self._first(deadline, config["spec"])
            if confined["op"] != "confined":
                raise WireError(f"'{confined['op']}' where 'confined' belongs")
            self._mechanisms(confined, binary is not None, why, why_not)
            self.reply = self._first(deadline, config["spec"])
            self.startup_cpu = self.meter.cpu_seconds()
            self._check_startup(config["spec"])
        except WireError as e:
            self.close()
            raise AgentError(config["spec"], f"its process did not start ({e}; exit status {self.proc.poll()})") from None
        except AgentError:
            self.close()
            raise
        if self.reply["op"] == "agent_error":
            self.close()
            raise AgentError(str(config["spec"]), text(self.reply, "message"))  # the host's name for it, never the one it sends

    def _first(self, deadline: float, spec: str) -> dict:
        """The next message, waiting at most until ``deadline`` and while the start-up CPU stays within
        its allowance (checked every 0.1 s, so a start-up that computes is stopped near the limit)."""
        while not self.channel.buf and not select.select([self.sock], [], [], 0.1)[0]:
            self._check_startup(spec)
            if time.monotonic() > deadline:
                raise WireError(f"no answer within {self.limits.startup_timeout:g} s (Limits.startup_timeout)")
            if self.proc.poll() is not None:
                break  # read what it sent before it ended, then the closed socket
        self.sock.settimeout(max(0.1, deadline - time.monotonic()))
        return self.channel.recv_untrusted()

    def _check_startup(self, spec: str) -> None:
        used = self.meter.cpu_seconds()
        if used > self.limits.startup_cpu:
            raise AgentError(spec, f"its start-up (importing and building the agent) used {used:.1f} CPU s, over the "
                             f"start-up allowance of {self.limits.startup_cpu:g} s (Limits.startup_cpu); "
                             "do the work in act(), where it is charged, or precompute it into a file the agent reads")

    def _mechanisms(self, confined: dict, contained: bool, why_no_container: str, why_no_cgroup: str) -> None:
        def put(name: str, ok: bool, why: str = "") -> None:
            if name in self.enforced or name in self.skipped:
                return
            if ok:
                self.enforced.append(name)
            else:
                self.skipped.append(name)
                self.reasons[name] = why

        pid = self.zygote
        for ns, name in (("user", "user"), ("pid", "pid"), ("net", "net"), ("ipc", "ipc"), ("uts", "uts"), ("mnt", "mount")):
            put(f"namespace:{name}", contained and _own_namespace(pid, ns),
                why_no_container if not contained else f"the agent's process shares the host's {ns} namespace")
        put("loopback-down", contained and self.network_down[0], self.network_down[1])
        put("tmpfs-scratch", contained, why_no_container + f"; a folder in {tempfile.gettempdir()} instead, without a size cap")
        in_tree = self.tree is not None and pid in self.tree.pids()
        for c in cgroup.CONTROLLERS:
            put(f"cgroup:{c}", in_tree, why_no_cgroup + ": RLIMIT_NPROC and the CPU of its processes found in /proc instead")
        put("output-cap", True)
        status = cgroup.status(pid)
        put("seccomp:unix-sockets", contained and status.get("Seccomp") == "2",
            why_no_container if not contained else "no seccomp filter on the agent's process (x86-64 only)")
        put("no_new_privs", status.get("NoNewPrivs") == "1", "the agent's process has no_new_privs unset")
        put("capabilities", all(int(status.get(k, "1"), 16) == 0 for k in ("CapEff", "CapPrm", "CapBnd")),
            "the agent's process holds capabilities")
        reasons = confined.get("reasons") if isinstance(confined.get("reasons"), dict) else {}
        for name in confined.get("enforced") or []:
            put(str(name)[:40], True)
        for name in confined.get("skipped") or []:
            put(str(name)[:40], False, str(reasons.get(name, ""))[:300])

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        """Ends the agent's process and everything it started (a daemon or a lingering atexit handler
        too: the whole pid namespace and cgroup are killed after a grace period), removes the cgroup."""
        self.sock.close()
        if self.proc is not None:
            try:
                self.proc.wait(timeout=self.limits.close_grace)
            except subprocess.TimeoutExpired:
                pass
            if self.zygote:
                _kill_group(self.zygote)  # the pid namespace's init: the kernel kills the rest with it
            try:
                self.proc.wait(timeout=5)  # bwrap reaps its child, then exits
            except subprocess.TimeoutExpired:
                _kill_group(self.proc.pid)
            if self.tree is not None:
                self.tree.kill()
            elif self.meter is not None:
                self.meter.kill()
            self.proc.wait()
        for t in self._readers:
            t.join(timeout=1.0)
        if self.tree is not None:
            self.tree.remove()
        if self.scratch_dir is not None:
            shutil.rmtree(self.scratch_dir, ignore_errors=True)

    meter: cgroup.Tree | cgroup.SessionTree | None = None


class _OutputBudget:
    """What the agent's process writes to stdout and stderr, forwarded to this process's stderr up to
    ``limit`` bytes in all; the rest is read and dropped, with one note."""

    def __init__(self, limit: int, label: str):
        self.left, self.label, self.lock = limit, label, threading.Lock()
        self.limit, self.noted = limit, False

    def forward(self, pipe) -> None:
        fd = pipe.fileno()
        try:
            while chunk := os.read(fd, 1 << 16):
                with self.lock:
                    keep, self.left = chunk[:max(self.left, 0)], self.left - len(chunk)
                    note = self.left < 0 and not self.noted
                    self.noted |= note
                try:
                    if keep:
                        os.write(2, keep)  # not sys.stderr: no Python lock for a forked episode to inherit held
                    if note:
                        os.write(2, f"\n[dgbench: agent '{self.label}' wrote more than {self.limit} bytes to "
                                 "stdout/stderr; the rest is dropped]\n".encode())
                except OSError:
                    pass
        except OSError:
            pass
        finally:
            pipe.close()


class AgentProcess:
    """One worker's confined agent process: the agent built once, a forked child per episode.

    ``enforced``/``skipped``: the isolation mechanisms in force and those that could not be applied
    (short stable names, e.g. "namespace:pid", "cgroup:memory", "landlock:fs"); ``reasons``: why,
    for each skipped one."""

    def __init__(self, spec: AgentSpec, limits: Limits = Limits()):
        self.spec, self.limits = spec, limits
        self._started: _Started | None = None
        self._start()

    def _start(self) -> None:
        self._started = _Started({"mode": "serve", "spec": self.spec.spec, "params": dict(self.spec.params),
                                  "agent_name": self.spec.label}, self.limits,
                                 _agent_files(self.spec.spec, self.spec.params, self.limits.never_shown))
        reply = self._started.reply
        if reply["op"] != "ready":
            self._started.close()
            raise WireError(f"unexpected answer from the agent's process: {reply['op']!r}")
        self.enforced, self.skipped, self.reasons = self._started.enforced, self._started.skipped, self._started.reasons
        self.startup_cpu = self._started.startup_cpu

    def episode(self) -> RemoteAgent:
        """A fresh child for one episode (the process is restarted if it died)."""
        for attempt in (0, 1):
            if self._started is None or self._started.proc.poll() is not None:
                if self._started is not None:
                    self._started.close()
                self._start()
            started = self._started
            ours, theirs = socket.socketpair()
            try:
                socket.send_fds(started.sock, [b"e"], [theirs.fileno()])
                reply = started.channel.recv_untrusted()
                pid = int(number(reply, "pid"))
            except (OSError, WireError):
                ours.close()
                started.close()
                self._started = None
                if attempt:
                    raise
                continue
            finally:
                theirs.close()
            host_pid = _host_pid(started, pid)  # the agent names its pid as its pid namespace numbers it
            if host_pid is None:  # only ever signal a process we started
                ours.close()
                raise WireError(f"the agent's process named pid {pid}, which is not its child")
            _share_a_core(host_pid)
            return RemoteAgent(self.spec.label, Channel(ours, self.limits.decision_timeout), host_pid, self.limits,
                               started.meter)
        raise AssertionError("unreachable")

    def close(self) -> None:
        if self._started is not None:
            self._started.close()
            self._started = None


class RemoteAgent:
    """One episode's agent in its child process; ``reset``/``act`` as an in-process agent's."""

    def __init__(self, name: str, channel: Channel, pid: int, limits: Limits, meter: cgroup.Tree | cgroup.SessionTree):
        self.name, self.channel, self.pid, self.limits = name, channel, pid, limits
        self.decisions = 0
        self.own_seconds = 0.0  # wall time spent waiting for the agent's answers (not in tools)
        # The CPU of the agent's whole tree (`cgroup`), counted from the episode's opening on.
        self.meter = meter
        self.cpu0 = meter.cpu_seconds()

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
            raise AgentError(self.name, text(reply, "message"))  # the host's label, never the name the agent sends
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
        cpu = self.meter.cpu_seconds() - self.cpu0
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


def _agent_files(spec: str, params, never_shown: tuple[str, ...] = ()) -> list[Path]:
    """What the container shows the agent besides the interpreter: the folder of a ``file.py:Class``
    spec (only the file, where that folder holds one of `never_shown`), and the files its
    parameters name (a checkpoint, a tuned file), read-only. Nothing inside `never_shown` (the
    run's scenarios and results) is ever shown: an agent that names such a file is refused."""
    hidden = [Path(f).expanduser().resolve() for f in never_shown]

    def inside(p: Path) -> Path | None:
        return next((h for h in hidden if p == h or h in p.parents), None)

    out = []
    file_text, colon, _ = spec.rpartition(":")
    if colon and file_text.endswith(".py"):
        file = Path(file_text).expanduser().resolve()
        out.append(file if any(file.parent in h.parents for h in hidden) else file.parent)
    for _, value in (params.items() if isinstance(params, dict) else params):
        if isinstance(value, (str, Path)) and value and len(str(value)) < 4096:
            try:
                p = Path(value).expanduser()
                if p.is_file():
                    out.append(p.resolve())
            except (OSError, ValueError):
                pass
    for p in out:
        if (h := inside(p)) is not None:
            raise AgentError(spec, f"{p} lies in {h}, which the agent may not see (the run's scenarios or results): "
                                   "keep the agent and the files it reads elsewhere")
    return out


def _child_pid(info_fd: int) -> int | None:
    """The host pid of bwrap's child (the agent's process: the pid namespace's init), from --info-fd."""
    data = b""
    try:
        while select.select([info_fd], [], [], 10.0)[0]:
            chunk = os.read(info_fd, 4096)
            if not chunk:
                break
            data += chunk
            try:
                return int(json.loads(data)["child-pid"])
            except (ValueError, KeyError, TypeError):
                continue
    finally:
        os.close(info_fd)
    return None


def _host_pid(started: _Started, pid: int) -> int | None:
    """The host's number of the zygote's child that the agent's process calls ``pid`` (NSpid)."""
    for h in started.meter.pids() if started.meter is not None else []:
        if cgroup.inner_pid(h) == (pid, started.zygote):
            return h
    return None


def _own_namespace(pid: int | None, ns: str) -> bool:
    try:
        return pid is not None and os.readlink(f"/proc/{pid}/ns/{ns}") != os.readlink(f"/proc/self/ns/{ns}")
    except OSError:
        return False


def _kill_group(pid: int) -> None:
    for kill in (os.killpg, os.kill):
        try:
            kill(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
