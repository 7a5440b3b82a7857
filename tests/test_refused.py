"""What the sandbox refused before the container, kept as tests (issue 32): each attack of
tests/attacks/refused.py, aimed at this test's own process (the driver's side of the agent),
works when the same code runs here, outside the sandbox, and fails inside."""

import importlib.util
import os
import sys
from pathlib import Path

import pytest

from dgbench.isolation.host import AgentProcess, Limits, prepare

REFUSED = Path(__file__).parent / "attacks" / "refused.py"

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux") or os.geteuid() != 0,
                                reason="the sandbox's kernel mechanisms: Linux, as root (CI runs as root)")


def _inside(attack: str) -> dict:
    from test_container import first_act

    limits = Limits()
    return first_act(AgentProcess(prepare(f"{REFUSED}:Refused", {"attack": attack, "target": str(os.getpid())}, limits), limits))


def _outside(attack: str, target: int):
    spec = importlib.util.spec_from_file_location("refused_attacks", REFUSED)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return getattr(module, attack)(str(target))


@pytest.mark.parametrize("attack", ["ptrace", "process_vm_readv", "proc_files", "dev_shm", "priority", "capabilities"])
def test_refused_inside_the_sandbox(attack, tmp_path):
    out = _inside(attack)
    assert out is not None and out["worked"] is False, out


@pytest.mark.parametrize("attack", ["ptrace", "process_vm_readv", "proc_files", "dev_shm", "priority", "capabilities"])
def test_the_same_attack_works_outside_so_the_check_can_fail(attack):
    """Run here, as root, against a child of this process: the attack's code does what it claims."""
    import subprocess
    import time

    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        time.sleep(0.2)
        worked, detail = _outside(attack, child.pid)
        assert worked, detail
    finally:
        child.kill()
        child.wait()
        os.setpriority(os.PRIO_PROCESS, 0, 0)
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass
    for leftover in Path("/dev/shm").glob("dgbench-attack-*"):
        leftover.unlink()
