"""What the agent's process may not do, enforced by the Linux kernel before the agent's code loads.

`confine` applies, in this order, and reports what took effect (`Confinement.enforced`, short
stable names; `Confinement.skipped` with `Confinement.reasons` for what did not):

* a new session (process group) of its own, and death with its parent (``PR_SET_PDEATHSIG``);
* resource limits: address space (``RLIMIT_AS``, the memory limit), CPU seconds per process
  (``RLIMIT_CPU``, a backstop for a process that escapes the per-decision allowance), no core files,
  and, where the host has no cgroup for the agent's tree, a process count (``RLIMIT_NPROC``);
* ``PR_SET_NO_NEW_PRIVS``, and no capabilities (bounding set dropped, then all sets emptied),
  so that a root user's agent cannot raise its limits back or reach other users' files;
* Landlock (Linux >= 5.13): writes, file creation and removal only beneath the scratch folder
  (and ``/dev/null``); with ABI >= 4 no TCP bind or connect; with ABI >= 6 no signals to and no
  abstract unix sockets of processes outside the agent's own; Landlock also refuses ``ptrace``
  and ``/proc/<pid>/mem`` of processes outside the domain. Reads stay allowed (Python must import).

This is the second layer: the first is the container (`container`) and the cgroup (`cgroup`) the
host puts the process in. Where a mechanism is missing (another OS, an old kernel), it is skipped
and said so: the separate process and the wire format (`wire`) still isolate the simulator's memory.
"""

from __future__ import annotations

import ctypes
import os
import resource
import signal
import sys
from dataclasses import dataclass, field
from pathlib import Path

_SYS_CREATE_RULESET, _SYS_ADD_RULE, _SYS_RESTRICT_SELF = 444, 445, 446  # the same on every architecture
_CREATE_RULESET_VERSION = 1
_RULE_PATH_BENEATH = 1
_FS = {"write_file": 1 << 1, "remove_dir": 1 << 4, "remove_file": 1 << 5, "make_char": 1 << 6, "make_dir": 1 << 7,
       "make_reg": 1 << 8, "make_sock": 1 << 9, "make_fifo": 1 << 10, "make_block": 1 << 11, "make_sym": 1 << 12}
_REFER, _TRUNCATE, _IOCTL_DEV = 1 << 13, 1 << 14, 1 << 15  # ABI 2, 3, 5
_NET_BIND_TCP, _NET_CONNECT_TCP = 1 << 0, 1 << 1  # ABI 4
_SCOPE_ABSTRACT_UNIX, _SCOPE_SIGNAL = 1 << 0, 1 << 1  # ABI 6
_PR_SET_PDEATHSIG, _PR_CAPBSET_DROP, _PR_SET_NO_NEW_PRIVS = 1, 24, 38


class _RulesetAttr(ctypes.Structure):
    _fields_ = [("handled_access_fs", ctypes.c_uint64), ("handled_access_net", ctypes.c_uint64),
                ("scoped", ctypes.c_uint64)]


class _PathBeneath(ctypes.Structure):
    _pack_ = 1
    _fields_ = [("allowed_access", ctypes.c_uint64), ("parent_fd", ctypes.c_int32)]


class _CapHeader(ctypes.Structure):
    _fields_ = [("version", ctypes.c_uint32), ("pid", ctypes.c_int)]


class _CapData(ctypes.Structure):
    _fields_ = [("effective", ctypes.c_uint32), ("permitted", ctypes.c_uint32), ("inheritable", ctypes.c_uint32)]


@dataclass
class Confinement:
    enforced: list[str] = field(default_factory=list)  # e.g. "no_new_privs", "landlock:fs"
    skipped: list[str] = field(default_factory=list)  # the same names
    reasons: dict[str, str] = field(default_factory=dict)  # skipped name -> why

    def skip(self, name: str, why: str) -> None:
        self.skipped.append(name)
        self.reasons[name] = why


def _libc():
    libc = ctypes.CDLL(None, use_errno=True)
    libc.syscall.restype = ctypes.c_long
    return libc


def die_with_parent() -> None:
    """Linux: this process gets SIGKILL when its parent dies (``PR_SET_PDEATHSIG``; a no-op elsewhere)."""
    if sys.platform.startswith("linux"):
        _libc().prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)


def confine(scratch: Path, memory_bytes: int, cpu_seconds: int, max_processes: int = 0) -> Confinement:
    """Confines this process (and what it forks) for good; call before loading the agent.
    ``max_processes`` > 0 sets RLIMIT_NPROC (the fallback where the host has no pids cgroup)."""
    out = Confinement()
    if not sys.platform.startswith("linux"):
        for name in ("rlimits", "no_new_privs", "capabilities", "landlock:fs"):
            out.skip(name, f"{sys.platform}: no confinement beyond the separate process")
        return out
    libc = _libc()
    try:
        os.setsid()
    except OSError:
        pass  # already a session leader
    die_with_parent()
    out.enforced.append("die_with_parent")
    resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, memory_bytes))
    resource.setrlimit(resource.RLIMIT_CPU, (cpu_seconds, cpu_seconds))
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    out.enforced.append("rlimits")  # address space and CPU seconds per process, no core files
    if max_processes > 0:
        resource.setrlimit(resource.RLIMIT_NPROC, (max_processes, max_processes))
        if os.getuid() == 0:  # the kernel exempts root from RLIMIT_NPROC
            out.skip("rlimit:nproc", "the agent's process runs as root, which RLIMIT_NPROC does not limit")
        else:
            out.enforced.append("rlimit:nproc")
    if libc.prctl(_PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) != 0:
        out.skip("no_new_privs", os.strerror(ctypes.get_errno()))
    else:
        out.enforced.append("no_new_privs")
    _drop_capabilities(libc, out)
    _landlock(libc, scratch, out)
    return out


def _drop_capabilities(libc, out: Confinement) -> None:
    for cap in range(64):
        libc.prctl(_PR_CAPBSET_DROP, cap, 0, 0, 0)  # EINVAL past the last capability, EPERM without CAP_SETPCAP
    data = (_CapData * 2)()
    if libc.capset(ctypes.byref(_CapHeader(0x20080522, 0)), data) != 0:
        out.skip("capabilities", os.strerror(ctypes.get_errno()))
    else:
        out.enforced.append("capabilities")


def _landlock(libc, scratch: Path, out: Confinement) -> None:
    abi = libc.syscall(_SYS_CREATE_RULESET, None, ctypes.c_size_t(0), _CREATE_RULESET_VERSION)
    if abi < 1:
        out.skip("landlock:fs", "Landlock unavailable (" + os.strerror(ctypes.get_errno()) + "): writes are not restricted")
        return
    fs = sum(_FS.values()) | (_REFER if abi >= 2 else 0) | (_TRUNCATE if abi >= 3 else 0) | (_IOCTL_DEV if abi >= 5 else 0)
    net = _NET_BIND_TCP | _NET_CONNECT_TCP if abi >= 4 else 0
    scoped = _SCOPE_ABSTRACT_UNIX | _SCOPE_SIGNAL if abi >= 6 else 0
    attr = _RulesetAttr(fs, net, scoped)
    size = 24 if abi >= 6 else 16 if abi >= 4 else 8
    ruleset = libc.syscall(_SYS_CREATE_RULESET, ctypes.byref(attr), ctypes.c_size_t(size), 0)
    if ruleset < 0:
        out.skip("landlock:fs", "Landlock ruleset: " + os.strerror(ctypes.get_errno()))
        return
    try:
        file_rights = _FS["write_file"] | (_TRUNCATE if abi >= 3 else 0) | (_IOCTL_DEV if abi >= 5 else 0)
        for path, rights in ((scratch, fs), (Path("/dev/null"), file_rights)):
            fd = os.open(path, os.O_PATH | os.O_CLOEXEC)
            try:
                rule = _PathBeneath(rights, fd)
                if libc.syscall(_SYS_ADD_RULE, ruleset, _RULE_PATH_BENEATH, ctypes.byref(rule), 0) != 0:
                    raise OSError(ctypes.get_errno(), f"landlock_add_rule {path}")
            finally:
                os.close(fd)
        if libc.syscall(_SYS_RESTRICT_SELF, ruleset, 0) != 0:
            raise OSError(ctypes.get_errno(), "landlock_restrict_self")
    except OSError as e:
        out.skip("landlock:fs", f"Landlock: {e}")
        return
    finally:
        os.close(ruleset)
    out.enforced.append("landlock:fs")  # writes only beneath the scratch folder
    if net:
        out.enforced.append("landlock:tcp")  # no TCP bind or connect
    else:
        out.skip("landlock:tcp", f"Landlock ABI {abi} < 4")
    if scoped:
        out.enforced.append("landlock:scope")  # no signals or abstract sockets beyond its own processes
    else:
        out.skip("landlock:scope", f"Landlock ABI {abi} < 6")
