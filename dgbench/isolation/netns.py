"""The container's network: every interface of the agent's network namespace down, set from the host.

bwrap's ``--unshare-net`` gives the agent a namespace of its own whose one interface, ``lo``, bwrap
brings up; inside, with no capabilities, the agent cannot change that, and neither can the agent's
process before it runs the agent. So the host does it, in the moment after bwrap has named the
agent's process (``--info-fd``) and before the host sends it its configuration, that is, before any
of the agent's code is imported: `loopback_down` runs this file as a short-lived helper process
(``python -I -S netns.py PID``: so the driver's own namespace never changes, and the helper imports
nothing but the standard library), which enters the namespace (``setns`` on ``/proc/PID/ns/net``;
the driver, root in the initial user namespace, owns the agent's namespaces and so has
CAP_NET_ADMIN there), waits for bwrap to have brought ``lo`` up (or to have exec'd the agent's
process, after which bwrap changes nothing), clears ``IFF_UP`` on it (``SIOCSIFFLAGS``), and then
reads back the flags of every interface of the namespace: it prints them, and the host reports
"loopback-down" enforced only if none is up.

With ``lo`` down the namespace has no route at all: no TCP, UDP, MPTCP or other IP socket reaches
even another socket of the agent's own (a connection to a listener it opened on 127.0.0.1 gets
no answer; IPv6 has no address left).
"""

from __future__ import annotations

import ctypes
import fcntl
import json
import os
import socket
import struct
import subprocess
import sys
import time

CLONE_NEWNET = 0x40000000
SIOCGIFFLAGS, SIOCSIFFLAGS = 0x8913, 0x8914
IFF_UP = 0x1
_IFREQ = "16sh"  # struct ifreq as these ioctls read it: the name, then ifr_flags (a short)


def _flags(sock: socket.socket, name: str) -> int:
    return struct.unpack_from(_IFREQ, fcntl.ioctl(sock, SIOCGIFFLAGS, struct.pack(_IFREQ, name.encode(), 0)))[1]


def _comm(pid: int) -> str:
    with open(f"/proc/{pid}/comm") as f:
        return f.read().strip()


def _helper(pid: int, wait: float) -> dict:
    """In the helper process: enter ``pid``'s network namespace, take ``lo`` down, report every interface."""
    libc = ctypes.CDLL(None, use_errno=True)
    fd = os.open(f"/proc/{pid}/ns/net", os.O_RDONLY)
    try:
        if libc.setns(fd, CLONE_NEWNET) != 0:
            return {"error": f"setns into /proc/{pid}/ns/net: {os.strerror(ctypes.get_errno())}"}
    finally:
        os.close(fd)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    deadline = time.monotonic() + wait
    # bwrap's child brings lo up after it has named its pid; until then a cleared flag would be set again.
    while not _flags(sock, "lo") & IFF_UP and _comm(pid) == "bwrap":
        if time.monotonic() > deadline:
            return {"error": f"bwrap did not set up the network within {wait:g} s"}
        time.sleep(0.001)
    flags = _flags(sock, "lo")
    if flags & IFF_UP:
        fcntl.ioctl(sock, SIOCSIFFLAGS, struct.pack(_IFREQ, b"lo", flags & ~IFF_UP & 0xFFFF))
    return {"interfaces": {name: _flags(sock, name) for _, name in socket.if_nameindex()}}


def loopback_down(pid: int, timeout: float = 10.0) -> tuple[bool, str]:
    """Takes down every interface of the network namespace of host pid ``pid`` (see above), from a
    helper process; (True, "") when the helper read back that none is up, else (False, why not)."""
    try:
        done = subprocess.run([sys.executable, "-I", "-S", os.path.abspath(__file__), str(pid), str(timeout)],
                              stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=timeout + 5)
        report = json.loads(done.stdout or "{}")
    except (OSError, subprocess.SubprocessError, ValueError) as e:
        return False, f"the helper that takes the loopback down failed ({type(e).__name__}: {e})"
    if done.returncode != 0 or "error" in report or not isinstance(report.get("interfaces"), dict):
        why = report.get("error") or (done.stderr.strip().splitlines() or ["no report"])[-1]
        return False, f"the agent's loopback could not be taken down ({str(why)[:200]})"
    up = sorted(name for name, flags in report["interfaces"].items() if int(flags) & IFF_UP)
    if up:
        return False, f"interface(s) {', '.join(up)} still up in the agent's network namespace"
    return True, ""


if __name__ == "__main__":
    try:
        print(json.dumps(_helper(int(sys.argv[1]), float(sys.argv[2]))))
    except OSError as e:
        print(json.dumps({"error": f"{type(e).__name__}: {e}"}))
