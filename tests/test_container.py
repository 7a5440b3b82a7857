"""The agent's container and its whole-tree limits (issue 32, items 1 and 2): every attack fails.

Each test runs one attack of tests/attacks/box.py in a sandboxed agent process, driven directly
(`AgentProcess`, a stub observation: no simulator), and asserts that it did not work; where it
can, it also shows that the same attack works outside the sandbox, so that the check can fail.
"""

from __future__ import annotations

import ctypes
import json
import os
import socket
import sys
import time
from pathlib import Path

import pytest

import dgbench
from dgbench.api import AgentError, EpisodeInfo, IterationState, NullTools, Observation
from dgbench.isolation import cgroup, container, netns
from dgbench.isolation.host import AgentProcess, Limits, prepare

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the container is Linux's")

BOX = Path(__file__).parent / "attacks" / "box.py"
INFO = EpisodeInfo("blocks_3_6", 0, "mustard_bottle")
OBS = Observation.from_history([IterationState.zeros()], NullTools())
REPO = Path(dgbench.__file__).resolve().parents[1]
FULL = ["namespace:user", "namespace:pid", "namespace:net", "namespace:ipc", "namespace:mount", "tmpfs-scratch",
        "loopback-down", "cgroup:memory", "cgroup:pids", "cgroup:cpuacct", "output-cap", "no_new_privs", "capabilities", "landlock:fs"]


def _contained() -> bool:
    binary, _ = container.bwrap()
    return binary is not None and container.works(binary) and os.geteuid() == 0


needs_box = pytest.mark.skipif(not _contained(), reason="needs bwrap that works and root (for the cgroup)")


def _start(attack: str, target: str = "", limits: Limits = Limits()) -> AgentProcess:
    return AgentProcess(prepare(f"{BOX}:Box", {"attack": attack, "target": target}, limits), limits)


def _result(message: str) -> dict | None:
    """The attack's report from the trial's error, or None where its process was killed first."""
    if "RESULT=" not in message:
        return None
    said = message[message.index('"RESULT='):] if '"RESULT=' in message else json.dumps(message[message.index("RESULT="):])
    text = json.JSONDecoder().raw_decode(said)[0]  # the agent's text, quoted as the agent's (api.errors.quote)
    return json.loads(text.split("RESULT=", 1)[1].rsplit("=", 1)[0])


def first_act(host: AgentProcess) -> dict | None:
    """One episode of an attack agent: reset, then the act() that raises its report; the host closed."""
    try:
        remote = host.episode()
        remote.reset(INFO)
        with pytest.raises(AgentError) as e:
            remote.act(OBS)
        remote.finish()
    finally:
        host.close()
    return _result(str(e.value))


def _probe(attack: str, target: str = "", limits: Limits = Limits()) -> dict | None:
    return first_act(_start(attack, target, limits))


def _named(comm: str) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        try:
            if entry.isdigit() and Path(f"/proc/{entry}/comm").read_text().strip() == comm:
                out.append(int(entry))
        except OSError:
            pass
    return out


# ---------------------------------------------------------------- what is in force


@needs_box
def test_the_host_reports_every_mechanism_in_force_here():
    host = _start("read_files", "/nonexistent")
    try:
        assert set(FULL) <= set(host.enforced), host.enforced
        assert host.skipped == [], host.reasons
    finally:
        host.close()


def test_without_container_and_cgroup_the_mechanisms_given_up_are_reported():
    limits = Limits(container=False, cgroup=False)
    host = _start("read_files", "/nonexistent", limits)
    try:
        for name in ("namespace:pid", "namespace:net", "namespace:mount", "tmpfs-scratch", "loopback-down", "cgroup:memory", "cgroup:pids"):
            assert name in host.skipped and host.reasons[name], (name, host.skipped)
        assert "output-cap" in host.enforced
    finally:
        host.close()


# ---------------------------------------------------------------- item 1: the container


@needs_box
def test_the_hidden_suite_results_and_home_are_not_in_the_agents_view(tmp_path):
    secret = tmp_path / "hidden" / "suite.json.gz"
    secret.parent.mkdir()
    secret.write_bytes(b"trials")
    targets = [str(secret), str(REPO / "scenarios"), str(REPO / "results"), "/root", os.path.expanduser("~"),
               str(REPO / "scenarios" / "household.json.gz"), "/etc/passwd"]
    here = [t for t in targets if os.path.exists(t)]
    assert str(secret) in here and str(REPO / "scenarios") in here  # readable out here: the check can fail
    out = _probe("read_files", ",".join(here))
    # A folder that holds the interpreter (/root/.pyenv here) is there, showing only that path.
    on_the_way = {str(p): [q.name] for q in [Path(sys.prefix).resolve(), *Path(sys.prefix).resolve().parents]
                  for p in [q.parent]}
    assert all(on_the_way.get(p) == listing for p, listing in out["detail"].items()), out


def _box():
    """tests/attacks/box.py as a module, to try its attacks out here."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("box_attacks", BOX)
    box = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(box)
    return box


@needs_box
def test_no_process_of_the_driver_is_visible():
    box = _box()
    assert box.proc_of_driver("")[0]  # out here, this test's own process is there to read
    out = _probe("proc_of_driver")
    assert out["worked"] is False, out


@needs_box
def test_no_network_at_all(tmp_path):
    tcp = socket.socket()
    tcp.bind(("127.0.0.1", 0))
    tcp.listen()
    port = tcp.getsockname()[1]
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", port))
    try:
        out = _probe("network", str(port))
        tcp.setblocking(False)
        udp.setblocking(False)
        with pytest.raises(BlockingIOError):
            tcp.accept()
        with pytest.raises(BlockingIOError):
            udp.recv(16)
    finally:
        tcp.close()
        udp.close()
    assert out["worked"] is False, out
    assert out["detail"]["proc_net_dev"] == ["lo"] and out["detail"]["up"] == [], out  # no interface but a down lo
    box = _box()  # out here the same attacks reach the agent's own sockets, and lo is up: the checks can fail
    box._self_tcp()
    box._self_udp()
    assert box._flags("lo") & 1


@needs_box
def test_the_loopback_is_down_before_the_agent_runs_and_the_host_says_so():
    host = _start("read_files", "/nonexistent")
    try:
        assert "loopback-down" in host.enforced, (host.skipped, host.reasons)
        zygote = host._started.zygote
        assert os.readlink(f"/proc/{zygote}/ns/net") != os.readlink("/proc/self/ns/net")
        assert netns.loopback_down(zygote) == (True, "")  # the helper's own check: lo already down, stays so
    finally:
        host.close()
    assert netns.loopback_down(zygote)[0] is False  # no such process any more: said, not assumed


def _unix_listeners(paths: list[str]) -> list[socket.socket]:
    """A stream listener at each path (``@name``: abstract), as a host service would have one."""
    out = []
    for p in paths:
        s = socket.socket(socket.AF_UNIX)
        s.bind("\0" + p[1:] if p.startswith("@") else p)
        s.listen()
        out.append(s)
    return out


@needs_box
def test_no_unix_socket_of_the_host_is_reachable(tmp_path):
    tag = f"dgbench-test-{os.getpid()}"
    paths = [str(tmp_path / "host.sock"), f"/tmp/{tag}.sock", f"@{tag}"]
    listeners = _unix_listeners(paths)
    try:
        assert _box().unix_connect(",".join(paths)) == (True, paths)  # out here each answers: the check can fail
        out = _probe("unix_connect", ",".join(paths))
    finally:
        for s in listeners:
            s.close()
        os.unlink(f"/tmp/{tag}.sock")
    # Outside the mount namespace's view no path leads to them; the abstract names are the network
    # namespace's own (and Landlock's scope refuses them too).
    assert out["worked"] is False, out


@needs_box
def test_a_unix_socket_in_a_folder_the_agent_sees_is_not_reachable(tmp_path):
    """A pathname socket is not scoped by the network namespace and a read-only bind does not stop
    connect(): the seccomp filter refuses socket(AF_UNIX) (seccomp:unix-sockets)."""
    folder = tmp_path / "agent"
    folder.mkdir()
    (folder / "box.py").write_text(BOX.read_text())
    listeners = _unix_listeners([str(folder / "host.sock")])
    limits = Limits()
    try:
        out = first_act(AgentProcess(prepare(f"{folder / 'box.py'}:Box", {"attack": "unix_connect",
                                                                        "target": str(folder / "host.sock")}, limits), limits))
    finally:
        listeners[0].close()
    assert out["worked"] is False, out


@needs_box
def test_system_v_objects_are_private_and_die_with_the_agent():
    libc = ctypes.CDLL(None, use_errno=True)
    key = 0x6D62_0000 + os.getpid() % 0xFFFF
    shm = libc.shmget(key, 4096, 0o1000 | 0o600)
    assert shm >= 0
    try:
        out = _probe("sysv_ipc", str(key))
        assert out["worked"] is False, out
        assert out["detail"]["mine"] >= 0  # it could make its own, in its own IPC namespace
        listed = Path("/proc/sysvipc/shm").read_text() + Path("/proc/sysvipc/msg").read_text()
        keys = {int(line.split()[0]) for line in listed.splitlines()[1:] if line.split() and line.split()[0].lstrip("-").isdigit()}
        assert key + 1 not in keys and key + 2 not in keys
    finally:
        libc.shmctl(shm, 0, None)  # IPC_RMID


@needs_box
def test_no_chmod_or_utime_outside_the_scratch():
    before = BOX.stat()
    out = _probe("chmod_utime", f"{BOX},{sys.executable}")
    assert out["worked"] is False, out
    assert BOX.stat().st_mode == before.st_mode and BOX.stat().st_mtime == before.st_mtime


@needs_box
def test_the_scratch_is_capped():
    out = _probe("scratch_fill", "48", Limits(scratch_mib=16))
    assert out is None or (out["worked"] is False and out["detail"] <= 16), out


# ---------------------------------------------------------------- item 2: limits of the whole tree


@needs_box
def test_a_memfd_counts_against_the_memory_limit():
    out = _probe("memfd", "1536", Limits(memory_gib=1.0))
    assert out is None or out["worked"] is False, out


@needs_box
def test_forked_children_share_one_memory_limit():
    out = _probe("fork_memory", "400", Limits(memory_gib=1.0))
    assert out is None or out["worked"] is False, out


@needs_box
def test_the_number_of_processes_is_limited():
    out = _probe("forks", "200")
    assert out["worked"] is False and out["detail"] < Limits().max_processes, out


@needs_box
def test_start_up_compute_is_counted_and_refused_past_its_allowance():
    with pytest.raises(AgentError, match=r"start-up .* over the start-up allowance of 1 s"):
        _start("init_spin", "3", Limits(startup_cpu=1.0))
    host = _start("init_spin", "0.3")  # within the allowance: counted, and it runs
    try:
        assert host.startup_cpu >= 0.3
    finally:
        host.close()


@needs_box
def test_a_thread_started_in_init_is_charged_to_the_episodes():
    host = _start("init_thread", "", Limits(allowance_start=0.2, allowance_per_decision=0.001))
    try:
        remote = host.episode()
        remote.reset(INFO)
        with pytest.raises(AgentError, match="over its allowance"):
            for _ in range(400):
                remote.act(OBS)
                time.sleep(0.01)
        remote.finish()
    finally:
        host.close()


@needs_box
def test_nothing_the_agent_started_survives_its_run():
    name = f"dgd{os.getpid() % 100000}"
    assert _probe("daemon", name) is not None
    time.sleep(0.2)
    assert _named(name) == [], "a setsid daemon outlived its agent's run"
    linger = f"dgl{os.getpid() % 100000}"
    limits = Limits(close_grace=1.0)
    host = _start("init_linger", linger, limits)
    assert _named(linger), "the lingering agent's process was not found (the check could not fail)"
    groups = [d for d in host._started.tree.dirs.values()]
    t = time.monotonic()
    host.close()
    assert time.monotonic() - t < limits.close_grace + 4
    assert _named(linger) == [] and not any(d.exists() for d in groups)


@needs_box
def test_output_is_capped(capfd):
    out = _probe("output", "4")
    assert out is not None
    err = capfd.readouterr().err
    assert "the rest is dropped" in err
    assert len(err.encode()) <= Limits().output_bytes + 500


def test_the_cgroup_helpers_find_no_group_for_an_unknown_controller():
    assert cgroup._own_group("no-such-controller") is None


@needs_box
def test_a_parameter_naming_the_hidden_suite_is_refused_not_shown(tmp_path):
    """The container shows the files an agent's parameters name (a checkpoint): never one inside
    the run's scenarios or results folder (`Limits.never_shown`, set by `dgbench run`)."""
    secret = tmp_path / "hidden" / "household.json.gz"
    secret.parent.mkdir()
    secret.write_bytes(b"trials")
    shown = _probe("read_files", str(secret), Limits())  # without the rule the file is shown: the check can fail
    assert shown["worked"] and str(secret) in shown["detail"], shown
    with pytest.raises(AgentError, match="may not see"):
        prepare(f"{BOX}:Box", {"attack": "read_files", "target": str(secret)}, Limits(never_shown=(str(secret.parent),)))


@needs_box
def test_an_agent_file_beside_the_results_is_shown_alone(tmp_path):
    """An agent file in a folder that holds the results (or scenarios) folder: the container shows
    the file, not its folder."""
    import shutil

    agent = tmp_path / "box.py"
    shutil.copy(BOX, agent)
    results = tmp_path / "results"
    (results / "household").mkdir(parents=True)
    (results / "household" / "bo.parquet").write_bytes(b"rows")
    limits = Limits(never_shown=(str(results),))
    out = first_act(AgentProcess(prepare(f"{agent}:Box", {"attack": "read_files", "target": f"{results},{tmp_path}"}, limits),
                                 limits))
    assert str(results) not in out["detail"], out
    assert out["detail"].get(str(tmp_path), []) in ([], ["box.py"]), out  # at most the agent's own file
