"""The gymnasium environment: the benchmark's own episode, one step per iteration, forked per reset.

Scenes 1 and 2 of the training space are short with (2, 1): scene 1 collides after 9 steps,
scene 2 succeeds after 11 (a second or so each)."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import dgbench  # noqa: E402
from dgbench.learning.env import ENV_ID, MetaControlEnv, _ompl_used  # noqa: E402
from dgbench.scenario.setups import SETUPS, training_trial  # noqa: E402
from dgbench.scenario.suites import load_setup  # noqa: E402
from dgbench.seeding import train_seed  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ACTION = np.array([2.0, 1.0], np.float32)
SHORT, COLLIDES = 2, 1  # scene indices (see the module docstring)
PREFIX_STEPS = 3  # steps the subprocess checks take


@pytest.fixture(scope="module")
def env():
    e = MetaControlEnv()
    yield e
    e.close()


def _run(env, scene: int):
    obs, info = env.reset(options={"scene": scene})
    assert info == {"scene": scene}
    observations, rewards = [obs], []
    while True:
        obs, r, terminated, truncated, info = env.step(ACTION)
        observations.append(obs)
        rewards.append(r)
        if terminated or truncated:
            return observations, rewards, terminated, truncated, info


def _digest(observations) -> str:
    h = hashlib.sha256()
    for o in observations:
        h.update(np.asarray(o, np.float32).tobytes())
    return h.hexdigest()


def _children(pid: int | None = None) -> dict[int, str]:
    """This process's (or pid's) child processes, with their state letter (Z: a zombie)."""
    pid = os.getpid() if pid is None else pid
    out = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            fields = stat.rsplit(")", 1)[1].split()
            if int(fields[1]) == pid:
                out[int(d.name)] = fields[0]
    return out


def _alive(pid: int) -> bool:
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


# ------------------------------------------------------------------------------ registration


def test_registered_once_by_importing_dgbench():
    assert dgbench.ENV_ID == ENV_ID == "dgbench/MetaControl-v0"
    spec = gym.registry[ENV_ID]
    assert spec.entry_point == "dgbench.learning.env:MetaControlEnv"
    dgbench.register_envs()  # idempotent: no re-registration warning, the same spec
    assert gym.registry[ENV_ID] is spec
    e = gym.make(ENV_ID)
    try:
        assert isinstance(e.unwrapped, MetaControlEnv)
        assert e.action_space.low.tolist() == [0.0, 0.0] and e.action_space.high.tolist() == [8.0, 4.0]
        assert e.observation_space.shape == (565,) and e.observation_space.dtype == np.float32
    finally:
        e.close()


def test_gymnasium_entry_point_is_declared():
    """gymnasium >= 1.0 does not load the group itself; it is declared for the tools that do."""
    eps = {ep.name: ep.value for ep in metadata.entry_points(group="gymnasium.envs")}
    assert eps.get("dgbench") == "dgbench:register_envs"


# ------------------------------------------------------------------------------ episodes


def test_passes_gymnasiums_env_checker(env):
    from gymnasium.utils.env_checker import check_env

    check_env(env, skip_render_check=True)
    env.reset(options={"scene": SHORT})  # leave no long episode behind


def test_success_terminates_with_reward_one(env):
    observations, rewards, terminated, truncated, info = _run(env, SHORT)
    assert info["outcome"] == "success" and info["scene"] == SHORT and info["grasp_time"] > 0
    assert rewards == [0.0] * (len(rewards) - 1) + [1.0]
    assert terminated and not truncated
    assert all(o.shape == (565,) and o.dtype == np.float32 for o in observations)
    assert np.array_equal(observations[-1], observations[-2])  # the end repeats the last observation
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step(ACTION)


def test_collision_terminates_with_reward_zero(env):
    _, rewards, terminated, truncated, info = _run(env, COLLIDES)
    assert info["outcome"] == "collision" and info["grasp_time"] is None
    assert rewards == [0.0] * len(rewards)
    assert terminated and not truncated


def test_same_scene_same_actions_same_episode(env):
    a = _run(env, SHORT)
    b = _run(env, SHORT)
    assert len(a[0]) == len(b[0]) and all(np.array_equal(x, y) for x, y in zip(a[0], b[0]))
    assert a[1:] == b[1:]
    c = _run(env, COLLIDES)
    assert _digest(c[0]) != _digest(a[0])


def test_seeded_reset_draws_the_same_scene(env):
    o1, i1 = env.reset(seed=123)
    o2, i2 = env.reset(seed=123)
    assert i1 == i2 and np.array_equal(o1, o2)
    _, i3 = env.reset(seed=124)
    assert i3 != i1
    env.reset(options={"scene": SHORT})  # leave no long episode behind


def test_scenes_come_from_the_training_seed_space(env):
    env.reset(seed=0)
    index = env.scene_index
    from dgbench.sim.clearance import RobotClearance

    trial = training_trial(SETUPS["blocks_3_6"], index, RobotClearance())
    assert trial.seed == train_seed("blocks_3_6", index)
    assert trial.seed not in {t.seed for t in load_setup("blocks_3_6").trials}


def test_reset_and_close_mid_episode_leave_no_process():
    before = _children()
    e = MetaControlEnv()
    e.reset(options={"scene": SHORT})
    e.step(ACTION)
    first = set(_children()) - set(before)
    assert first, "the episode runs in a child (or the host) of this process"
    e.reset(options={"scene": SHORT})  # mid-episode: the first episode's child leaves
    e.step(ACTION)
    if e.fork_from == "this process":
        assert not (first & set(_children())), "the aborted episode's child is still there (or a zombie)"
    e.close()  # mid-episode
    left = {pid: s for pid, s in _children().items() if pid not in before}
    assert not left, f"processes left after close(): {left}"
    e.close()  # twice is fine


def test_the_episode_is_forked_from_here_unless_this_process_planned(env):
    env.reset(options={"scene": SHORT})
    assert env.fork_from == ("host" if _ompl_used() else "this process")


# ------------------------------------------------------------------------------ from a user's process

BODY = f"""
import hashlib, json, numpy as np
obs, info = env.reset(options={{"scene": {SHORT}}})
h = hashlib.sha256(obs.tobytes())
for _ in range({PREFIX_STEPS}):
    obs, r, terminated, truncated, info = env.step(np.array([2.0, 1.0], np.float32))
    h.update(obs.tobytes())
u = env.unwrapped
print("RESULT", json.dumps({{"digest": h.hexdigest(), "fork_from": u.fork_from, "reason": u.host_reason,
                            "child": u._procs.pid}}), flush=True)
"""


@pytest.fixture(scope="module")
def expected(env):
    obs, _ = env.reset(options={"scene": SHORT})
    observations = [obs] + [env.step(ACTION)[0] for _ in range(PREFIX_STEPS)]
    return _digest(observations)


def _result(proc: subprocess.CompletedProcess) -> dict:
    assert proc.returncode in (0, -signal.SIGKILL), proc.stderr[-3000:]
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert lines, f"no result; stdout {proc.stdout[-1000:]!r}, stderr {proc.stderr[-3000:]}"
    return json.loads(lines[-1][len("RESULT "):])


def _python(args, **kw) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=120, cwd=kw.pop("cwd"),
                          env=env, **kw)


def test_plain_script_without_main_guard(tmp_path, expected):
    """The user's script: gymnasium first, the environment made at top level, no main guard."""
    script = tmp_path / "train_me.py"
    script.write_text('import gymnasium as gym\nenv = gym.make("dgbench:dgbench/MetaControl-v0")\n' + BODY
                      + "env.close()\n")
    r = _result(_python([str(script)], cwd=tmp_path))
    assert r["digest"] == expected


def test_python_dash_c_and_no_orphan_when_killed(tmp_path, expected):
    """`python -c` with `import dgbench` first (episodes fork from it); killed without close()
    mid-episode, it leaves no episode process behind."""
    code = ('import dgbench, gymnasium as gym\nenv = gym.make("dgbench/MetaControl-v0")\n' + BODY
            + "import os, signal\nos.kill(os.getpid(), signal.SIGKILL)\n")
    r = _result(_python(["-c", code], cwd=tmp_path))
    assert r["digest"] == expected
    assert r["fork_from"] == "this process" and r["reason"] is None
    child = r["child"]
    deadline = time.monotonic() + 5
    while _alive(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(child), f"the episode process {child} outlived its killed parent"


def test_script_on_stdin(tmp_path, expected):
    code = 'import gymnasium as gym\nenv = gym.make("dgbench:dgbench/MetaControl-v0")\n' + BODY + "env.close()\n"
    r = _result(_python(["-"], input=code, cwd=tmp_path))
    assert r["digest"] == expected


def test_ipython_cells_as_in_a_notebook(tmp_path, expected):
    """A notebook's kernel runs cells in an IPython shell (no ipykernel here: the shell itself)."""
    pytest.importorskip("IPython")
    cells = ['import gymnasium as gym\nenv = gym.make("dgbench:dgbench/MetaControl-v0")', BODY, "env.close()"]
    code = ("from IPython.core.interactiveshell import InteractiveShell\n"
            "shell = InteractiveShell.instance()\n"
            f"for cell in {cells!r}:\n"
            "    shell.run_cell(cell).raise_error()\n")
    r = _result(_python(["-c", code], cwd=tmp_path))
    assert r["digest"] == expected


def test_a_process_that_has_planned_forks_from_its_host(tmp_path, expected):
    """Once this process has planned, OMPL cannot be seeded in its forks: the host forks them,
    and the episode is the same."""
    code = ("import dgbench, numpy as np, gymnasium as gym\n"
            "from dgbench.pipeline import motion_planner\n"
            "from dgbench.collision.planning_scene import PlanningScene\n"
            "from dgbench.scenario.setups import HOME\n"
            "with PlanningScene() as scene:\n"
            "    motion_planner.plan(scene, HOME, np.asarray(HOME) + 0.1, budget_checks=50)\n"
            "env = gym.make('dgbench/MetaControl-v0')\n" + BODY
            + "host = env.unwrapped._procs.host.proc\nenv.close()\nassert host.poll() is not None\n"
            "import os\nassert not [p for p in os.listdir('/proc') if p.isdigit() and "
            "open(f'/proc/{p}/stat').read().rsplit(')', 1)[1].split()[1] == str(os.getpid())]\n"
            "print('CLOSED', flush=True)\n")
    proc = _python(["-c", code], cwd=tmp_path)
    r = _result(proc)
    assert r["fork_from"] == "host" and "OMPL" in r["reason"]
    assert r["digest"] == expected
    assert "CLOSED" in proc.stdout, proc.stderr[-3000:]
