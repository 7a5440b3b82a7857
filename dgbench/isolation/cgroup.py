"""Limits and accounting for the agent's whole process tree: a cgroup of its own, else its process group.

`Tree.create` makes, beneath the driver's own cgroup in each cgroup v1 hierarchy, a group
``dgbench-<uuid>`` for memory (``memory.limit_in_bytes``: every process of the tree together,
tmpfs and memfd pages included), pids (``pids.max``: processes and threads) and cpuacct
(``cpuacct.usage``: the CPU time of every process and thread that was ever in it, the dead ones
included). The agent's process is put into it before it execs (`Tree.join`, run between fork and
exec), so nothing the agent starts is outside it. At the end `Tree.kill` kills every process still
in it (a ``setsid`` daemon too) and `Tree.remove` removes the groups.

Where no cgroup can be made (not root, no cgroup v1 file system), `SessionTree` stands in: the
agent's process limits its own process count (``RLIMIT_NPROC``, in `confine`) and its CPU is the
sum over the processes of its pid namespace or session read from ``/proc``; the host reports
the cgroup mechanisms as skipped.
"""

from __future__ import annotations

import os
import signal
import time
import uuid
from pathlib import Path

ROOT = Path("/sys/fs/cgroup")
CONTROLLERS = ("memory", "pids", "cpuacct")
CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _own_group(controller: str) -> Path | None:
    """This process's group in a v1 hierarchy (``/proc/self/cgroup``), or None without one."""
    try:
        lines = Path("/proc/self/cgroup").read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        _, names, path = line.split(":", 2)
        if controller in names.split(","):
            for mount in (ROOT / controller, ROOT / names):
                if (mount / "cgroup.procs").exists():
                    return mount / path.lstrip("/")
    return None


class Tree:
    """One cgroup per controller for one agent process and all it starts."""

    def __init__(self, dirs: dict[str, Path]):
        self.dirs = dirs
        self._procs = [os.fsencode(d / "cgroup.procs") for d in dirs.values()]
        self._usage = dirs["cpuacct"] / "cpuacct.usage"

    @classmethod
    def create(cls, memory_bytes: int, max_pids: int) -> tuple[Tree | None, str]:
        """The groups with their limits set, or (None, why not)."""
        name = f"dgbench-{uuid.uuid4().hex}"
        made: dict[str, Path] = {}
        try:
            for c in CONTROLLERS:
                parent = _own_group(c)
                if parent is None:
                    raise OSError(f"no cgroup v1 '{c}' hierarchy mounted under {ROOT}")
                (parent / name).mkdir()
                made[c] = parent / name
            (made["memory"] / "memory.limit_in_bytes").write_text(str(memory_bytes))
            memsw = made["memory"] / "memory.memsw.limit_in_bytes"
            if memsw.exists():  # swap too, where there is swap
                memsw.write_text(str(memory_bytes))
            (made["pids"] / "pids.max").write_text(str(max_pids))
        except OSError as e:
            for d in made.values():
                _rmdir(d)
            return None, f"no cgroup could be made ({e})"
        return cls(made), ""

    def join(self) -> None:
        """Moves the calling process into every group (between fork and exec: plain syscalls only)."""
        for procs in self._procs:
            fd = os.open(procs, os.O_WRONLY)
            try:
                os.write(fd, b"0")
            finally:
                os.close(fd)

    def cpu_seconds(self) -> float:
        """CPU time of every process and thread that has been in the group, from the kernel."""
        try:
            return int(self._usage.read_text()) / 1e9
        except (OSError, ValueError):
            return 0.0

    def pids(self) -> list[int]:
        pids: set[int] = set()
        for d in self.dirs.values():
            try:
                pids.update(int(p) for p in (d / "cgroup.procs").read_text().split())
            except OSError:
                pass
        return sorted(pids)

    def kill(self, timeout: float = 5.0) -> bool:
        """SIGKILLs every process in the groups until none is left (pids.max bounds a fork race);
        True when they are empty."""
        deadline = time.monotonic() + timeout
        while True:
            pids = self.pids()
            if not pids:
                return True
            if time.monotonic() > deadline:
                return False
            for pid in pids:
                try:
                    os.kill(pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    pass
            time.sleep(0.005)

    def remove(self) -> None:
        for d in self.dirs.values():
            _rmdir(d)


def _rmdir(d: Path) -> None:
    for _ in range(200):  # a killed process leaves its group a moment after it is reaped
        try:
            d.rmdir()
            return
        except FileNotFoundError:
            return
        except OSError:
            time.sleep(0.01)


class SessionTree:
    """The fallback: the processes of one pid namespace (that of ``leader``, a host pid) or, without
    one, of the leader's session, found in ``/proc``. CPU of processes that ended unreaped is lost."""

    def __init__(self, leader: int):
        self.leader = leader
        self._ns = _pid_ns(leader)
        self._outer = _pid_ns(os.getpid())

    def members(self) -> list[int]:
        out = []
        for entry in os.listdir("/proc"):
            if not entry.isdigit():
                continue
            pid = int(entry)
            if self._ns is not None and self._ns != self._outer:
                if _pid_ns(pid) == self._ns:
                    out.append(pid)
            elif _session(pid) == self.leader:
                out.append(pid)
        return out

    def cpu_seconds(self) -> float:
        total = 0
        for pid in self.members():
            fields = stat(pid)
            if fields:
                total += sum(int(v) for v in fields[11:15])  # utime stime cutime cstime
        return total / CLK_TCK

    def pids(self) -> list[int]:
        return self.members()

    def kill(self, timeout: float = 5.0) -> bool:
        for pid in self.members():
            try:
                os.kill(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        return True

    def remove(self) -> None:
        pass


def stat(pid: int) -> list[str] | None:
    """Fields of ``/proc/<pid>/stat`` after the command name (field 3 on), or None."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rpartition(")")[2].split()
    except OSError:
        return None


def _session(pid: int) -> int | None:
    fields = stat(pid)
    return int(fields[3]) if fields else None


def _pid_ns(pid: int) -> str | None:
    try:
        return os.readlink(f"/proc/{pid}/ns/pid")
    except OSError:
        return None


def status(pid: int | None) -> dict[str, str]:
    """The fields of ``/proc/<pid>/status`` (empty where the process is gone)."""
    try:
        lines = Path(f"/proc/{pid}/status").read_text().splitlines()
    except OSError:
        return {}
    return {k: v.strip() for k, _, v in (line.partition(":") for line in lines)}


def inner_pid(host_pid: int) -> tuple[int, int] | None:
    """(pid in its innermost pid namespace, parent's host pid) of a host pid (``NSpid``, ``PPid``)."""
    fields = status(host_pid)
    try:
        return int(fields["NSpid"].split()[-1]), int(fields["PPid"])
    except (KeyError, ValueError, IndexError):
        return None
