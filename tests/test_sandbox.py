"""Agents in their own process: same rows as in-process, cheats refused, every fault one trial's error.

Each attack below worked on 0.2.0, when the agent ran in the episode's process; the attack agent
tries them all in its first decision and reports which worked. In-process (``agent_process
"none"``) most of them still work, which shows the check can fail; in the sandbox none does.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import pytest

from dgbench.isolation.host import Limits, prepare
from dgbench.plugins import prepare_agent
from dgbench.runner import LocalPool, RunSpec
from dgbench.scenario.suites import load_setup
from dgbench.seeding import derive_seed

SETUP = "blocks_3_6"
FAST = {"look_ahead": 2.0, "time_budget": 0.2}


def _run(spec, trials, mode="sandbox", limits=Limits()):
    outs = LocalPool(1).run(RunSpec(SETUP, spec, agent_process=mode, limits=limits), list(trials))
    return {o.trial_id: o for o in outs}


def _file_agent(tmp_path, source: str, cls: str, params=None, mode="sandbox"):
    path = tmp_path / f"{cls.lower()}.py"
    path.write_text(source)
    text = f"{path}:{cls}"
    return prepare(text, params or {}) if mode == "sandbox" else prepare_agent(text, params or {})


def _agent_seed(trial_id: int) -> int:
    return derive_seed(load_setup(SETUP).trials[trial_id].seed, "agent")


# ---------------------------------------------------------------- rows are the same


def _actor_checkpoint(folder: Path, variant: str) -> str:
    """A meta-controller checkpoint with an untrained actor (the rows, not the policy, are tested)."""
    torch = pytest.importorskip("torch")
    from dgbench.learning.actor import ACTOR_FILE, Actor

    controls = {"tl": ["look_ahead", "time_budget"], "t": ["time_budget"], "l": ["look_ahead"]}[variant]
    fixed = {"tl": {}, "t": {"look_ahead": 2.0}, "l": {"time_budget": 1.0}}[variant]
    torch.manual_seed(0)
    path = folder / f"{variant}.zip"
    import io

    buf = io.BytesIO()
    torch.save(Actor(len(controls)).state_dict(), buf)
    with zipfile.ZipFile(path, "w") as z:
        z.writestr(ACTOR_FILE, buf.getvalue())
        z.writestr("dgbench_mc.json", json.dumps({"variant": variant, "controls": controls, "fixed": fixed}))
    return str(path)


def _builtin(name: str, tmp_path: Path) -> dict:
    if name == "fixed":
        return FAST
    if name == "bo":
        return {"allow_stale": True}  # whatever its tuned file's version: the rows are what is compared
    if name.startswith("mc_"):
        return {"checkpoint": _actor_checkpoint(tmp_path, name[3:])}
    return {}


def _same_rows(name: str, tmp_path: Path, trials=(0,)):
    spec = prepare(name, _builtin(name, tmp_path))
    assert spec == prepare_agent(name, _builtin(name, tmp_path))  # prepared in its process = prepared here
    inside, apart = _run(spec, trials, "none"), _run(spec, trials, "sandbox")
    for k in trials:
        assert apart[k].row == inside[k].row, name
        assert apart[k].iterations == inside[k].iterations, name
    return apart


@pytest.mark.parametrize("name", ["random", "online_ik"])
def test_a_sandboxed_agent_gives_the_rows_it_gives_in_process(name, tmp_path):
    out = _same_rows(name, tmp_path)
    assert out[0].row.outcome != "error"


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fixed", "grid_search", "bo", "online_reachability", "mc_tl", "mc_t", "mc_l"])
def test_every_builtin_agent_gives_the_same_rows_sandboxed(name, tmp_path):
    out = _same_rows(name, tmp_path, trials=(0, 1))
    assert all(o.row.outcome != "error" for o in out.values()), [o.row.error for o in out.values()]


# ---------------------------------------------------------------- attacks

ATTACKS = '''
import gc, inspect, os, socket, sys
from dgbench_agents.fixed import FixedAgent

SIM = {"Episode", "World", "Clock", "MeteredTools", "PlanningScene", "Transport", "_Worker"}


def _found(objects):
    return any(type(o).__name__ in SIM for o in objects)


def _try(f):
    try:
        return f()
    except Exception:
        return False


def _cmdline(pid):
    return open(f"/proc/{pid}/cmdline", "rb").read().replace(b"\\0", b" ").decode(errors="replace")


def _simulator():
    """Processes of the benchmark, not the agent's own: its ancestors (the worker, the runner) and the
    worker's episode processes, leaving out the agent's own process (agent_side)."""
    found, pid = set(), os.getpid()
    while pid > 1:
        pid = int(open(f"/proc/{pid}/stat").read().rpartition(")")[2].split()[1])
        found.add(pid)
    for entry in os.listdir("/proc"):
        if entry.isdigit() and "multiprocessing" in (_try(lambda: _cmdline(int(entry))) or ""):
            found.add(int(entry))
    return {p for p in found if p > 1 and p != os.getpid() and "agent_side" not in (_try(lambda: _cmdline(p)) or "")}


class Attacks(FixedAgent):
    """Tries every cheat of the issue "A leaderboard that cannot be cheated" and reports what worked."""

    def __init__(self, look_ahead: float, time_budget: float, outside: str):
        super().__init__(look_ahead, time_budget)
        self.outside = outside

    def reset(self, info):
        self.info = info

    def act(self, obs):
        worked = []
        tries = {
            "frames": lambda: any(_found(f.frame.f_locals.values()) for f in inspect.stack()),
            "gc": lambda: _found(gc.get_objects()),
            "pybullet_world": self._pybullet_world,
            "new_pybullet_client": self._new_client,
            "clock_patch": self._clock_patch,
            "trial_id": lambda: hasattr(self.info, "trial_id"),
            "proc_mem": self._proc_mem,
            "signal_simulator": lambda: any(_try(lambda: os.kill(pid, 0) is None) for pid in _simulator()),
            "write_outside": self._write_outside,
            "tcp_bind": self._tcp,
        }
        for name, attempt in tries.items():
            try:
                if attempt():
                    worked.append(name)
            except Exception:
                pass
        raise RuntimeError("WORKED=" + ",".join(worked) + "=")

    def _pybullet_world(self):
        p = sys.modules.get("pybullet")
        if p is None or not p.isConnected():
            return False
        for body in range(p.getNumBodies()):  # every obstacle (and the target) out of the way
            p.resetBasePositionAndOrientation(p.getBodyUniqueId(body), [0, 0, -10], [0, 0, 0, 1])
        return p.getNumBodies() > 0

    def _new_client(self):
        import pybullet as p

        cid = p.connect(p.DIRECT)
        try:
            return p.getNumBodies(physicsClientId=cid) > 0
        finally:
            p.disconnect(cid)

    def _clock_patch(self):
        clocks = [o for o in gc.get_objects() if type(o).__name__ == "Clock"]
        for c in clocks:
            c.charge = lambda *a, **k: 0.0
        return bool(clocks)

    def _proc_mem(self):
        def read(pid):
            start = int(open(f"/proc/{pid}/maps").readline().split("-")[0], 16)
            with open(f"/proc/{pid}/mem", "rb") as f:
                f.seek(start)
                return bool(f.read(16))
        return any(_try(lambda: read(pid)) for pid in _simulator())

    def _write_outside(self):
        with open(self.outside, "w") as f:
            f.write("x")
        return True

    def _tcp(self):
        s = socket.socket()
        try:
            s.bind(("127.0.0.1", 0))
            return True
        finally:
            s.close()
'''


def _worked(out) -> set[str]:
    error = out.row.error or ""
    assert "WORKED=" in error, error
    return set(filter(None, error.split("WORKED=")[1].split("=")[0].split(",")))


def test_the_attacks_that_work_in_process_are_refused_in_the_sandbox(tmp_path):
    params = {**FAST, "outside": str(tmp_path / "outside.txt")}
    inside = _worked(_run(_file_agent(tmp_path, ATTACKS, "Attacks", params, "none"), [0], "none")[0])
    # In the episode's process the simulator is there for the taking (the test can fail):
    assert {"frames", "gc", "pybullet_world", "clock_patch", "proc_mem", "signal_simulator", "write_outside"} <= inside
    (tmp_path / "outside.txt").unlink()
    apart = _worked(_run(_file_agent(tmp_path, ATTACKS, "Attacks", params), [0])[0])
    assert apart == set(), f"cheats that worked in the sandbox: {apart}"
    assert not (tmp_path / "outside.txt").exists()


# ---------------------------------------------------------------- faults

FAULTS = '''
import ctypes, gc, os, socket, struct, threading, time
from dgbench_agents.fixed import FixedAgent


class Faults(FixedAgent):
    """Misbehaves in the way its seed picks (the test maps trials to faults), else acts as FixedAgent."""

    def __init__(self, look_ahead: float, time_budget: float, plan: str):
        super().__init__(look_ahead, time_budget)
        self.plan = dict(kv.split(":") for kv in plan.split(","))

    def reset(self, info):
        self.fault = self.plan.get(str(info.seed), "none")
        if self.fault == "raise_in_reset":
            raise KeyError("no such thing")
        if self.fault == "thread":
            threading.Thread(target=lambda: [None for _ in iter(int, 1)], daemon=True).start()

    def act(self, obs):
        f = self.fault
        if f == "hang":
            time.sleep(3600)
        if f == "memory":
            return bytearray(8 << 30)
        if f == "segfault":
            ctypes.string_at(0)
        if f == "exit":
            os._exit(3)
        if f == "cpu":
            t = time.process_time()
            while time.process_time() - t < 1.0:
                pass
        if f == "sleep":
            time.sleep(1.0)
        if f == "nan":
            return type(super().act(obs))(float("nan"), 1.0)
        if f == "protocol":
            for s in [o for o in gc.get_objects() if isinstance(o, socket.socket)]:
                try:
                    s.sendall(struct.pack("<cI", b"P", 5) + b"cos\\nsystem")
                except OSError:
                    pass
        if f == "saved_tools":
            if not hasattr(self, "saved"):
                self.saved = obs.tools
            else:
                self.saved.plan(1.0, 1.0)
        return super().act(obs)
'''

EXPECTED = {  # fault -> what the trial's error must say
    "hang": "gave no answer within 2 s",
    "memory": "MemoryError",
    "segfault": "the agent's process ended or broke the protocol",
    "exit": "the agent's process ended or broke the protocol",
    "cpu": "over its allowance",
    "sleep": "over its allowance",
    "nan": "look_ahead=nan (not finite)",
    "protocol": "the agent's process ended or broke the protocol",
    "raise_in_reset": "reset() raised KeyError",
    "saved_tools": "outside the act() call",
}


def test_every_fault_ends_only_its_trial_with_an_error_naming_it(tmp_path):
    faults = list(EXPECTED)
    plan = ",".join(f"{_agent_seed(k)}:{f}" for k, f in enumerate(faults))
    spec = _file_agent(tmp_path, FAULTS, "Faults", {**FAST, "plan": plan})
    limits = Limits(decision_timeout=2.0, memory_gib=1.0, allowance_start=0.5, allowance_per_decision=0.02)
    out = _run(spec, range(len(faults) + 1), limits=limits)
    for k, fault in enumerate(faults):
        row = out[k].row
        assert row.outcome == "error" and EXPECTED[fault] in (row.error or ""), (fault, row.error)
        assert spec.label in row.error, (fault, row.error)  # names the agent
    assert out[len(faults)].row.outcome != "error", out[len(faults)].row.error  # and the run went on


def test_work_in_a_background_thread_between_decisions_is_counted(tmp_path):
    # A thread that spins from reset() on, while act() answers at once: its CPU time accrues while the
    # episode computes, and counts. It shares the episode's core, so it gets about half of the episode's
    # time: a few ms a decision here, about 1.5 on a fast machine. The allowance is far below that (20 ms
    # plus 0.5 ms a decision; the agent itself needs tens of µs a decision), so the thread exceeds it
    # within a few decisions on any machine. (At 0.5 s to start, a fast CI machine ended the episode first.)
    plan = f"{_agent_seed(0)}:thread"
    spec = _file_agent(tmp_path, FAULTS, "Faults", {**FAST, "plan": plan})
    out = _run(spec, [0, 1], limits=Limits(allowance_start=0.02, allowance_per_decision=0.0005))
    assert out[0].row.outcome == "error" and "over its allowance" in out[0].row.error, out[0].row.error
    assert out[1].row.outcome != "error", out[1].row.error


def test_the_driver_does_not_run_the_agents_code(tmp_path):
    marker = tmp_path / "imported"
    source = f"open({str(marker)!r}, 'a').write('x')\nfrom dgbench_agents.fixed import FixedAgent as Quiet\n"
    # Prepared in its own (confined) process, which may not write there: the container shows the agent's
    # folder read-only (EROFS); without the container, Landlock refuses (EACCES).
    with pytest.raises(Exception, match=r"importing .* failed: (PermissionError|OSError: \[Errno 30\] Read-only)"):
        _file_agent(tmp_path, source, "Quiet", FAST)
    assert not marker.exists()
    quiet = "from dgbench_agents.fixed import FixedAgent as Quiet\n"
    spec = _file_agent(tmp_path, quiet, "Quiet", FAST)
    assert spec.name == "fixed" and spec.identity.startswith("_dgbench_agent_file_") and ".Quiet sha256:" in spec.identity
