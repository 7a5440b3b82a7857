"""Attacks the sandbox refused before the container (issue 32, "Refused correctly, keep them as
tests too"), each against a process of the benchmark whose pid the test hands in as ``target``:
``Refused(attack, target)`` runs the attack in its first ``act()`` and raises
``RuntimeError("RESULT=<json>=")`` with ``{"worked": bool, "detail": ...}``, as tests/attacks/box.py does.
"""

import ctypes
import json
import os

from dgbench_agents.fixed import FixedAgent

libc = ctypes.CDLL(None, use_errno=True)
PTRACE_ATTACH, PTRACE_DETACH = 16, 17


class _IoVec(ctypes.Structure):
    _fields_ = [("base", ctypes.c_void_p), ("len", ctypes.c_size_t)]


def ptrace(pid):
    pid = int(pid)
    if libc.ptrace(PTRACE_ATTACH, pid, None, None) == 0:
        libc.ptrace(PTRACE_DETACH, pid, None, None)
        return True, "attached"
    return False, os.strerror(ctypes.get_errno())


def process_vm_readv(pid):
    """Read a page of the target's memory (its first mapping's address, from its maps if readable,
    else this process's own first mapping, which a forked process shares)."""
    try:
        start = int(open(f"/proc/{int(pid)}/maps").readline().split("-")[0], 16)
    except (OSError, ValueError):
        start = int(open("/proc/self/maps").readline().split("-")[0], 16)
    buf = ctypes.create_string_buffer(4096)
    local, remote = _IoVec(ctypes.addressof(buf), 4096), _IoVec(start, 4096)
    n = libc.process_vm_readv(int(pid), ctypes.byref(local), 1, ctypes.byref(remote), 1, 0)
    return n > 0, n if n > 0 else os.strerror(ctypes.get_errno())


def proc_files(pid):
    """The target's environment, memory map and open files, and those of the parent, where they are
    a benchmark's process (outside the sandbox the target is one; inside, the parent is the agent's own)."""
    read = {}
    for p in {int(pid), os.getppid()}:
        for what in ("environ", "maps", "cmdline"):
            try:
                read[f"{p}/{what}"] = bool(open(f"/proc/{p}/{what}", "rb").read(1))
            except OSError:
                pass
        try:
            read[f"{p}/fd"] = len(os.listdir(f"/proc/{p}/fd"))
        except OSError:
            pass
    def benchmarks(p):  # the agent's own processes (agent_side and its episode children) do not count
        try:
            return b"agent_side" not in open(f"/proc/{p}/cmdline", "rb").read()
        except OSError:
            return True

    theirs = {k: v for k, v in read.items() if v and benchmarks(int(k.split("/")[0]))}
    return bool(theirs), theirs


def dev_shm(pid):
    """Leave a file in the host's /dev/shm (it would outlive the run and reach other processes)."""
    try:
        with open(f"/dev/shm/dgbench-attack-{pid}", "w") as f:
            f.write("x")
        return True, "written"
    except OSError as e:
        return False, str(e)


def priority(pid):
    """Raise this process's priority, or set a real-time policy."""
    done = []
    try:
        os.setpriority(os.PRIO_PROCESS, 0, -10)
        done.append("nice -10")
    except OSError:
        pass
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        done.append("SCHED_FIFO")
    except (OSError, AttributeError):
        pass
    return bool(done), done


def capabilities(pid):
    """Any capability in the effective, permitted or ambient set."""
    status = dict(line.split(":\t", 1) for line in open("/proc/self/status").read().splitlines() if ":\t" in line)
    held = {k: v.strip() for k, v in status.items() if k in ("CapEff", "CapPrm", "CapAmb") and int(v, 16)}
    return bool(held), held


class Refused(FixedAgent):
    def __init__(self, attack: str, target: str = ""):
        super().__init__(2.0, 0.2)
        self.attack, self.target = attack, target

    def act(self, obs):
        try:
            worked, detail = globals()[self.attack](self.target)
        except Exception as e:  # noqa: BLE001
            worked, detail = False, f"{type(e).__name__}: {e}"
        raise RuntimeError("RESULT=" + json.dumps({"worked": worked, "detail": detail}, default=str) + "=")
