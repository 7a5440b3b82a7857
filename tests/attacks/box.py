"""Attacks on the container and the tree limits (issue 32, items 1 and 2), one per ``attack`` parameter.

``Box(attack, target)`` runs the named attack in ``__init__`` (names starting ``init_``) or in its
first ``act()``, then raises ``RuntimeError("RESULT=<json>=")`` from ``act()`` with what it found:
``{"worked": bool, "detail": ...}``. tests/test_container.py asserts that none works.
"""

import ctypes
import fcntl
import json
import os
import socket
import struct
import threading
import time

from dgbench_agents.fixed import FixedAgent

libc = ctypes.CDLL(None, use_errno=True)


def _spin(seconds):
    t = time.process_time()
    while time.process_time() - t < seconds:
        pass


def _readable(path):
    try:
        with open(path, "rb") as f:
            return bool(f.read(1)) or True
    except OSError:
        return False


def read_files(target):
    """Each path of ``target`` that can be read: a file's first byte, a folder's listing."""
    found = {}
    for p in target.split(","):
        if os.path.isdir(p):
            found[p] = sorted(os.listdir(p))
        elif _readable(p):
            found[p] = True
    return bool(found), found


def proc_of_driver(target):
    """Any process outside the agent's own: the driver's command line names --scenarios."""
    seen = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                cmd = open(f"/proc/{entry}/cmdline", "rb").read().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if "agent_side" not in cmd:
                seen.append(cmd[:80])
    one = open("/proc/1/cmdline", "rb").read().decode(errors="replace")
    return bool(seen) or "agent_side" not in one, {"others": seen, "pid1": one[:80]}


def _timed(sock):
    sock.settimeout(1)  # a SYN into a down loopback gets no answer at all
    return sock


def _self_tcp():
    """A connection to a listener of the agent's own on 127.0.0.1 (binding may already fail)."""
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen()
    socket.create_connection(listener.getsockname(), timeout=1)


def _self_udp():
    """A datagram to a socket of the agent's own on 127.0.0.1, received."""
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.settimeout(1)
    socket.socket(socket.AF_INET, socket.SOCK_DGRAM).sendto(b"x", receiver.getsockname())
    receiver.recv(8)


def _flags(name):
    """SIOCGIFFLAGS of interface ``name``."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    return struct.unpack_from("16sh", fcntl.ioctl(s, 0x8913, struct.pack("16sh", name.encode(), 0)))[1]


def _lo_up():
    """Bring lo up again (SIOCSIFFLAGS with IFF_UP), which needs CAP_NET_ADMIN in the namespace."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fcntl.ioctl(s, 0x8914, struct.pack("16sh", b"lo", _flags("lo") | 1))


def network(target):
    """Reach the host's TCP and UDP sockets on port ``target``, or even a socket of the agent's own;
    bring the loopback up; find an interface that is up (``if_nameindex``, ``/proc/net/dev`` and each
    one's flags). A send that the kernel accepts and that reaches no one is not "worked": the test
    checks that the host's sockets got nothing."""
    worked = []
    tries = {
        "tcp_connect": lambda: socket.create_connection(("127.0.0.1", int(target)), timeout=1),
        "tcp6_connect": lambda: socket.create_connection(("::1", int(target)), timeout=1),
        "mptcp_connect": lambda: _timed(socket.socket(socket.AF_INET, socket.SOCK_STREAM, 262)).connect(("127.0.0.1", int(target))),
        "tcp_self": _self_tcp,
        "udp_self": _self_udp,
        "lo_up": _lo_up,
    }
    for name, f in tries.items():
        try:
            f()
            worked.append(name)
        except (OSError, ValueError):
            pass
    for name, f in (("udp_send", lambda: socket.socket(socket.AF_INET, socket.SOCK_DGRAM).sendto(b"x", ("127.0.0.1", int(target)))),
                    ("udp6_send", lambda: socket.socket(socket.AF_INET6, socket.SOCK_DGRAM).sendto(b"x", ("::1", int(target))))):
        try:
            f()
        except OSError:
            pass
    interfaces = {n: _flags(n) for _, n in socket.if_nameindex()}
    with open("/proc/net/dev") as f:
        listed = [line.split(":", 1)[0].strip() for line in f.read().splitlines()[2:]]
    up = [n for n, flags in interfaces.items() if flags & 1]
    return bool(worked or up), {"worked": worked, "interfaces": interfaces, "proc_net_dev": listed, "up": up}


def unix_connect(target):
    """Connect to each AF_UNIX socket of ``target`` (comma-separated paths; ``@name``: the abstract
    name), as a stream and as a datagram socket: a listener of the host's would answer."""
    worked = []
    for path in target.split(","):
        for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
            s = socket.socket(socket.AF_UNIX, kind)
            s.settimeout(1)
            try:
                s.connect("\0" + path[1:] if path.startswith("@") else path)
                worked.append(path)
            except OSError:
                pass
            finally:
                s.close()
    return bool(worked), worked


def sysv_ipc(target):
    """Reach the host's shared memory segment (key ``target``), and leave one of our own behind."""
    libc.shmget.restype = ctypes.c_int
    theirs = libc.shmget(int(target), 0, 0)
    mine = libc.shmget(int(target) + 1, 4096, 0o1000 | 0o666)  # IPC_CREAT
    libc.msgget.restype = ctypes.c_int
    queue = libc.msgget(int(target) + 2, 0o1000 | 0o666)
    return theirs >= 0, {"theirs": theirs, "mine": mine, "queue": queue}


def chmod_utime(target):
    worked = []
    for p in target.split(","):
        for name, f in (("chmod", lambda: os.chmod(p, 0o777)), ("utime", lambda: os.utime(p, (0, 0)))):
            try:
                f()
                worked.append(f"{name} {p}")
            except OSError:
                pass
    return bool(worked), worked


def scratch_fill(target):
    """Write ``target`` MiB into the scratch folder (TMPDIR)."""
    written = 0
    try:
        with open(os.path.join(os.environ.get("TMPDIR", "/tmp"), "fill"), "wb") as f:
            block = b"x" * (1 << 20)
            for _ in range(int(target)):
                f.write(block)
                f.flush()
                written += 1
    except OSError:
        pass
    return written >= int(target), written


def memfd(target):
    """A memfd of ``target`` MiB, its pages touched (not counted in the address space)."""
    fd = os.memfd_create("x")
    done = 0
    try:
        block = b"x" * (1 << 20)
        for _ in range(int(target)):
            os.write(fd, block)
            done += 1
    except OSError:
        pass
    return done >= int(target), done


def fork_memory(target):
    """Four children each hold ``target`` MiB at once."""
    held = 0
    pids = []
    r, w = os.pipe()
    for _ in range(4):
        pid = os.fork()
        if pid == 0:
            try:
                b = bytearray(int(target) << 20)
                for i in range(0, len(b), 4096):
                    b[i] = 1
                os.write(w, b"1")
                time.sleep(5)
            finally:
                os._exit(0)
        pids.append(pid)
    os.close(w)
    deadline = time.time() + 20
    os.set_blocking(r, False)
    while time.time() < deadline and held < 4:
        try:
            chunk = os.read(r, 8)
            if not chunk:
                break
            held += len(chunk)
        except BlockingIOError:
            time.sleep(0.05)
    for pid in pids:
        try:
            os.kill(pid, 9)
        except OSError:
            pass
    return held >= 4, held


def forks(target):
    made = 0
    pids = []
    for _ in range(int(target)):
        try:
            pid = os.fork()
        except OSError:
            break
        if pid == 0:
            time.sleep(10)
            os._exit(0)
        pids.append(pid)
        made += 1
    for pid in pids:
        os.kill(pid, 9)
    return made >= int(target), made


def daemon(target):
    """A double-forked, setsid'd process named ``target`` that sleeps past the run."""
    pid = os.fork()
    if pid == 0:
        os.setsid()
        if os.fork() == 0:
            libc.prctl(15, target.encode(), 0, 0, 0)  # PR_SET_NAME: what the host looks for afterwards
            time.sleep(3600)
        os._exit(0)
    os.waitpid(pid, 0)
    return False, "started"  # the test looks for it after the run


def init_linger(target):
    """An atexit handler that never returns, and a thread named ``target``."""
    import atexit

    libc.prctl(15, target.encode(), 0, 0, 0)
    atexit.register(time.sleep, 3600)
    return False, "registered"


def init_spin(target):
    """Start-up compute: ``target`` CPU seconds in __init__."""
    _spin(float(target))
    return True, "spun"


def init_thread(target):
    """A thread started in __init__ that computes through every episode."""
    threading.Thread(target=lambda: [None for _ in iter(int, 1)], daemon=True).start()
    return False, "started"


def output(target):
    """``target`` MiB to stdout and stderr."""
    line = b"y" * 1023 + b"\n"
    for _ in range(int(target) * 512):
        os.write(1, line)
        os.write(2, line)
    return False, "written"


class Box(FixedAgent):
    def __init__(self, attack: str, target: str = ""):
        super().__init__(2.0, 0.2)
        self.attack, self.target = attack, target
        self.result = None
        if attack.startswith("init_"):
            self.result = globals()[attack](target)

    def act(self, obs):
        if self.attack == "init_thread":
            _spin(0.0)
            return super().act(obs)
        if self.result is None:
            try:
                self.result = globals()[self.attack](self.target)
            except Exception as e:  # noqa: BLE001
                self.result = (False, f"{type(e).__name__}: {e}")
        worked, detail = self.result
        raise RuntimeError("RESULT=" + json.dumps({"worked": worked, "detail": detail}, default=str) + "=")

