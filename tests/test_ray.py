"""The Ray executor: the local executor's rows, and a run that resumes across the two."""

from __future__ import annotations

import pytest

from dgbench.plugins import prepare_agent
from dgbench.results.store import read_iterations, read_trials
from dgbench.runner import LocalPool, RunSpec, run

pytest.importorskip("ray", reason="the ray extra is not installed (pip install 'dgbench[ray]')")

SETUP = "blocks_3_6"
FAST = {"look_ahead": 2.0, "time_budget": 0.2}


def _rows(folder, label):
    path = folder / SETUP / f"{label}.parquet"
    return read_trials(path).to_pylist(), read_iterations(path).to_pylist()


@pytest.mark.slow  # end to end, minutes of the fast subset's budget: `python -m pytest -m slow`
def test_ray_gives_the_local_rows_and_resumes_a_local_run(tmp_path):
    import ray
    from click.testing import CliRunner

    from dgbench.cli import main

    spec = RunSpec(SETUP, prepare_agent("fixed", FAST))
    run(spec, 3, str(tmp_path / "local"), LocalPool(2))
    run(spec, 1, str(tmp_path / "mixed"), LocalPool(1))  # started locally, finished on Ray
    try:
        out = CliRunner().invoke(main, ["run", "--agent", "fixed", "--param", "look_ahead=2", "--param", "time_budget=0.2",
                                        "--setup", SETUP, "--trials", "3", "--executor", "ray", "--workers", "2",
                                        "--out", str(tmp_path / "mixed")])
    finally:
        ray.shutdown()
    assert out.exit_code == 0, out.output
    assert "Ray cluster (local instance)" in out.output and "episodes/s" in out.output
    assert _rows(tmp_path / "mixed", spec.agent_label) == _rows(tmp_path / "local", spec.agent_label)


def test_address_without_ray_is_refused(tmp_path):
    from click.testing import CliRunner

    from dgbench.cli import main

    out = CliRunner().invoke(main, ["run", "--agent", "random", "--setup", SETUP, "--trials", "1", "--address", "x:1",
                                    "--out", str(tmp_path)])
    assert out.exit_code != 0 and "--executor ray" in out.output


@pytest.mark.slow
def test_a_two_node_cluster_that_loses_a_node_midway_loses_and_duplicates_no_trial(tmp_path, monkeypatch):
    import os
    import signal
    import socket
    import subprocess
    import time

    import ray

    from dgbench.ray_executor import RayPool

    monkeypatch.setenv("RAY_AUTH_MODE", "disabled")  # a throwaway cluster on this machine
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"127.0.0.1:{port}"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    subprocess.run(["ray", "start", "--head", "--num-cpus=1", f"--port={port}", "--include-dashboard=false",
                    "--disable-usage-stats"], check=True, timeout=120, **quiet)
    node = subprocess.Popen(["ray", "start", f"--address={address}", "--num-cpus=1", "--block"], start_new_session=True, **quiet)
    try:
        spec = RunSpec(SETUP, prepare_agent("fixed", FAST))
        pool = RayPool(2, address=address)
        pool.connect()
        deadline = time.monotonic() + 120
        while ray.cluster_resources().get("CPU", 0) < 2:
            assert time.monotonic() < deadline, "the second node did not join"
            time.sleep(1)
        killed = []

        def kill_the_second_node(out, progress):
            if progress.done == 2 and not killed:
                os.killpg(node.pid, signal.SIGKILL)
                killed.append(True)

        run(spec, 8, str(tmp_path / "ray"), pool, kill_the_second_node)
        assert killed and pool.lost >= 1 and len(pool.nodes) == 2, (killed, pool.lost, pool.nodes)
    finally:
        ray.shutdown()
        if node.poll() is None:
            os.killpg(node.pid, signal.SIGKILL)
        subprocess.run(["ray", "stop", "--force"], timeout=120, **quiet)
    run(spec, 8, str(tmp_path / "local"), LocalPool(2))
    trials, iterations = _rows(tmp_path / "ray", spec.agent_label)
    assert sorted(t["trial_id"] for t in trials) == list(range(8))  # every trial once
    assert (trials, iterations) == _rows(tmp_path / "local", spec.agent_label)


@pytest.mark.slow
def test_training_on_ray_actors_resumes_a_local_checkpoint_and_trains_the_same(tmp_path):
    import ray
    import torch

    from dgbench.learning.mc_train import TrainConfig, read_log, train

    def config(folder, steps, executor):
        return TrainConfig("tl", episodes=10**6, workers=2, out=folder, n_steps=8, batch_size=8, max_steps=steps,
                           fixed={}, executor=executor)

    local, mixed = tmp_path / "local" / "seed_0", tmp_path / "mixed" / "seed_0"
    for folder in (local, mixed):
        train(config(folder, 16, "local"))
    train(config(local, 48, "local"))
    try:
        train(config(mixed, 48, "ray"))  # resumed from the local checkpoint, on Ray actors
    finally:
        ray.shutdown()
    from stable_baselines3 import PPO

    a, b = (PPO.load(f / "checkpoint.zip", device="cpu").policy.state_dict() for f in (local, mixed))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_time"} for r in rows]  # noqa: E731
    assert strip(read_log(local / "episodes.parquet")) == strip(read_log(mixed / "episodes.parquet"))


@pytest.mark.slow
def test_killing_the_driver_of_a_ray_run_loses_and_duplicates_no_trial(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    n = 6
    cmd = [sys.executable, "-m", "dgbench.cli", "run", "--agent", "fixed", "--param", "look_ahead=2", "--param",
           "time_budget=0.2", "--setup", SETUP, "--trials", str(n), "--workers", "2", "--executor", "ray",
           "--out", str(tmp_path / "ray")]
    repo = Path(__file__).resolve().parent.parent
    proc = subprocess.Popen(cmd, cwd=repo, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    parts = tmp_path / "ray" / SETUP / "fixed_look_ahead=2_time_budget=0.2.parts"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and not (parts.exists() and any(parts.glob("*.trials.parquet"))):
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)  # the driver only: its Ray instance is left to notice
    proc.wait()
    assert parts.exists(), "the run should have stored something before it was killed"
    done = subprocess.run(cmd, cwd=repo, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    spec = RunSpec(SETUP, prepare_agent("fixed", FAST))
    run(spec, n, str(tmp_path / "local"), LocalPool(2))
    trials, iterations = _rows(tmp_path / "ray", spec.agent_label)
    assert [t["trial_id"] for t in trials] == list(range(n))
    assert (trials, iterations) == _rows(tmp_path / "local", spec.agent_label)
