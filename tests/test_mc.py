"""The PPO meta-controller: policy layers, the std schedule, the variant wrapper, training, the agents."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("stable_baselines3")
import gymnasium as gym  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv  # noqa: E402

from dgbench.api import ACTION_HIGH, ACTION_LOW, FLAT_DIM, IterationState, MetaParams, Observation  # noqa: E402
from dgbench.learning.mc_train import (  # noqa: E402
    TrainConfig,
    TrainingError,
    VariantAction,
    read_log,
    read_meta,
    resolve_fixed,
    resolve_mean_init,
    train,
)
from dgbench.learning.ppo import GAMMA, LstmExtractor, StdSchedule, build_ppo, std_at  # noqa: E402

torch.set_num_threads(1)


class _Stub(gym.Env):
    """A constant observation, episodes of 3 steps: the policy's shapes without the simulator."""

    def __init__(self, n_actions: int = 2):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (FLAT_DIM,), np.float32)
        self.action_space = gym.spaces.Box(np.zeros(n_actions, np.float32), np.full(n_actions, 4, np.float32))
        self.t, self.actions = 0, []

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(FLAT_DIM, np.float32), {}

    def step(self, action):
        self.actions.append(np.asarray(action))
        self.t += 1
        return np.zeros(FLAT_DIM, np.float32), 0.0, self.t >= 3, False, {"outcome": "collision"}


class _Busy(_Stub):
    """A stub whose reset spends 0.3 s of CPU (in whatever process runs it)."""

    def reset(self, *, seed=None, options=None):
        import time

        t0 = time.process_time()
        while time.process_time() - t0 < 0.3:
            pass
        return super().reset(seed=seed, options=options)


@pytest.mark.parametrize("n", [1, 2])
def test_policy_shapes_and_separate_lstm_actor_critic(n):
    model = build_ppo(DummyVecEnv([lambda: _Stub(n)]), seed=0, n_steps=8, batch_size=8)
    p = model.policy
    assert model.gamma == GAMMA == 0.95
    ex = p.mlp_extractor
    assert isinstance(ex, LstmExtractor) and ex.actor is not ex.critic
    for net in (ex.actor, ex.critic):
        assert net.lstm.input_size == 113 and net.lstm.hidden_size == 64 and net.lstm.num_layers == 1
        assert net.fc[0].in_features == 64 and net.fc[0].out_features == 64
    assert ex.actor.lstm.weight_ih_l0.data_ptr() != ex.critic.lstm.weight_ih_l0.data_ptr()
    obs = torch.randn(7, FLAT_DIM)
    dist = p.get_distribution(obs)
    assert dist.distribution.mean.shape == (7, n)
    assert p.predict_values(obs).shape == (7, 1)
    assert not p.log_std.requires_grad  # scheduled, not learned
    # the critic does not depend on the actor's weights
    v0 = p.predict_values(obs).detach().clone()
    with torch.no_grad():
        ex.actor.lstm.weight_ih_l0.add_(1.0)
    assert torch.equal(p.predict_values(obs), v0)


def test_the_policy_starts_at_the_mean_it_is_given_and_refuses_one_outside_the_box():
    obs = torch.randn(5, FLAT_DIM)
    centre = build_ppo(DummyVecEnv([lambda: _Stub(2)]), seed=0, n_steps=8, batch_size=8).policy
    assert centre.action_net.bias.tolist() == [2.0, 2.0]  # the stub's box is [0, 4] x [0, 4]
    tuned = build_ppo(DummyVecEnv([lambda: _Stub(2)]), seed=0, mean_init=[2.0, 1.0], n_steps=8, batch_size=8).policy
    assert tuned.action_net.bias.tolist() == [2.0, 1.0]
    mean = tuned.get_distribution(obs).distribution.mean
    assert torch.allclose(mean, torch.tensor([2.0, 1.0]), atol=0.1)  # the output layer starts near zero
    with pytest.raises(ValueError, match="outside the action box"):
        build_ppo(DummyVecEnv([lambda: _Stub(2)]), seed=0, mean_init=[5.0, 1.0], n_steps=8, batch_size=8)


def test_the_tuned_start_takes_the_variants_controlled_values_of_the_grid_pair(monkeypatch, tmp_path):
    import dgbench.api.tuned as tuned
    from dgbench.api.tuned import read

    pair = read(tuned.default_path("grid_search"), "grid_search")
    assert resolve_mean_init("tl", "tuned") == [pair.look_ahead, pair.time_budget]
    assert resolve_mean_init("t", "tuned") == [pair.time_budget] and resolve_mean_init("l", "tuned") == [pair.look_ahead]
    assert resolve_mean_init("tl", "centre") is None
    monkeypatch.setattr(tuned, "default_path", lambda method: tmp_path / "grid_search.json")
    with pytest.raises(TrainingError, match="grid_search.json.*dgbench tune grid.*--init-mean centre"):
        resolve_mean_init("tl", "tuned")
    with pytest.raises(TrainingError, match="unknown --init-mean"):
        resolve_mean_init("tl", "corner")


def test_std_schedule():
    assert std_at(0) == 1.0 and std_at(4999) == 1.0
    assert std_at(5000) == pytest.approx(0.95) and std_at(10000) == pytest.approx(0.90)
    assert std_at(94999) == pytest.approx(0.10)
    assert std_at(95000) == pytest.approx(0.05) and std_at(10**7) == pytest.approx(0.05)
    assert min(std_at(e) for e in range(0, 200000, 1000)) >= 0.05 - 1e-12
    with pytest.raises(ValueError):
        std_at(-1)
    # compressed: 0.05 per 500 episodes reaches the floor at 9,500
    assert std_at(499, 500) == 1.0 and std_at(500, 500) == pytest.approx(0.95)
    assert std_at(9_499, 500) == pytest.approx(0.10) and std_at(9_500, 500) == pytest.approx(0.05)
    with pytest.raises(ValueError):
        std_at(10, 0)


def test_callback_applies_the_schedule(tmp_path, monkeypatch):
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path / "sb3"))  # where SB3's default logger would make its folder
    model = build_ppo(DummyVecEnv([_Stub]), seed=0, n_steps=8, batch_size=8)
    cb = StdSchedule(episodes=94_999)  # a resumed run: the next finished episode crosses 95,000
    model.learn(total_timesteps=8, callback=cb)
    assert not (tmp_path / "sb3").exists()  # no log folder left behind, at every learn()
    assert cb.episodes >= 95_000
    assert model.policy.std == pytest.approx(0.05)
    cb = StdSchedule(episodes=4_998)
    model.learn(total_timesteps=8, callback=cb, reset_num_timesteps=False)
    assert model.policy.std == pytest.approx(0.95)


@pytest.mark.parametrize("variant, given, expected", [
    ("tl", [1.5, 0.5], [1.5, 0.5]),
    ("t", [0.7], [2.0, 0.7]),  # MC(T): T_L fixed at 2.0, the policy gives T_T
    ("l", [6.0], [6.0, 1.0]),  # MC(L): T_T fixed at 1.0, the policy gives T_L
])
def test_variant_wrapper_maps_actions(variant, given, expected):
    base = _Stub(2)
    base.action_space = gym.spaces.Box(np.asarray(ACTION_LOW, np.float32), np.asarray(ACTION_HIGH, np.float32))
    env = base if variant == "tl" else VariantAction(base, variant, {"look_ahead": 2.0, "time_budget": 1.0})
    assert env.action_space.shape == (len(given),)
    env.reset(seed=0)
    env.step(np.asarray(given, np.float32))
    np.testing.assert_allclose(base.actions[-1], expected)
    if variant == "t":
        assert env.action_space.high.tolist() == [4.0]
    if variant == "l":
        assert env.action_space.high.tolist() == [8.0]


def test_fixed_value_needs_an_option_or_the_tuned_file(monkeypatch, tmp_path):
    import dgbench.api.tuned as tuned

    monkeypatch.setattr(tuned, "default_path", lambda method: tmp_path / "grid_search.json")
    assert resolve_fixed("tl") == {}
    assert resolve_fixed("t", look_ahead=2.5) == {"look_ahead": 2.5}
    with pytest.raises(TrainingError, match="--fixed-time-budget.*grid_search.json.*dgbench tune grid"):
        resolve_fixed("l")
    with pytest.raises(TrainingError, match="outside"):
        resolve_fixed("l", time_budget=9.0)
    with pytest.raises(TrainingError, match="no fixed value for look_ahead"):
        VariantAction(_Stub(2), "t", {})


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A 24-step run of mc_tl on the real environment, then a resume to 48 steps."""
    out = tmp_path_factory.mktemp("mc") / "mc_tl" / "seed_0"
    first = train(TrainConfig("tl", episodes=10**6, out=out, n_steps=8, batch_size=8, max_steps=24))
    second = train(TrainConfig("tl", episodes=10**6, out=out, n_steps=8, batch_size=8, max_steps=48))
    return out, first, second


def test_tiny_run_writes_checkpoint_and_log_and_resumes(tiny_run):
    out, first, second = tiny_run
    assert first.steps >= 24 and first.resumed_from == 0
    assert second.resumed_from == first.steps and second.steps >= 48 > first.steps  # the step counter continues
    meta = read_meta(out / "checkpoint.zip")
    assert meta["variant"] == "tl" and meta["steps"] == second.steps and meta["episodes"] == second.episodes
    rows = read_log(out / "episodes.parquet")
    assert len(rows) == second.episodes
    assert [r["episode"] for r in rows] == list(range(len(rows)))
    assert all(r["std"] == 1.0 and r["steps"] >= 1 for r in rows)
    assert not list(out.glob("*.tmp"))
    # core-seconds, counted from the first episode and carried across the resume
    assert meta["cpu_seconds_from_episode"] == 0 and meta["cpu_seconds"] > 0


def test_curve_over_seed_folders(tmp_path):
    from dgbench.learning.mc_train import _write_log, plot_curve

    for seed, n in ((0, 30), (1, 20)):
        (tmp_path / f"seed_{seed}").mkdir()
        rows = [{"episode": i, "outcome": "success", "success": i % 2 == 0, "steps": 5, "wall_time": float(i), "std": 1.0}
                for i in range(n)]
        _write_log(rows, tmp_path / f"seed_{seed}" / "episodes.parquet")
    running = [r["running_success"] for r in __import__("pyarrow.parquet").parquet.read_table(
        tmp_path / "seed_0" / "episodes.parquet").to_pylist()]
    assert running[0] == 1.0 and running[1] == 0.5 and running[-1] == pytest.approx(0.5)
    assert plot_curve(tmp_path) == tmp_path / "training_curve.png" and (tmp_path / "training_curve.png").stat().st_size > 0


def test_seed_curves_run_to_the_longest_seed(tmp_path):
    """A seed that has just started does not cut the finished ones: the mean runs out to the longest
    log, over the seeds that reached each episode, and the spread only where two or more did."""
    from dgbench.learning.mc_train import _write_log, seed_curves, seeds_text

    for seed, n, won in ((0, 30, True), (1, 10, False)):
        (tmp_path / f"seed_{seed}").mkdir()
        rows = [{"episode": i, "outcome": "success" if won else "collision", "success": won, "steps": 5,
                 "wall_time": float(i), "std": 1.0 - 0.01 * i} for i in range(n)]
        _write_log(rows, tmp_path / f"seed_{seed}" / "episodes.parquet")
    mean, sd, stds, lengths = seed_curves(tmp_path)
    assert lengths == [30, 10] and len(mean) == len(stds) == 30
    assert mean[:10] == pytest.approx(0.5) and sd[:10] == pytest.approx(0.5)
    assert mean[10:] == pytest.approx(1.0) and np.isnan(sd[10:]).all()
    assert stds[-1] == pytest.approx(0.71)
    assert seeds_text(lengths) == "30 and 10" and seeds_text([7500, 7500]) == "7,500"


def test_train_curves_tables_the_cost_and_draws_every_variant(tiny_run, tmp_path):
    from click.testing import CliRunner

    from dgbench.cli import main
    from dgbench.learning.mc_curves import summarize

    out, _, second = tiny_run
    (row,) = summarize(out.parents[1])
    assert row["agent"] == "mc_tl" and row["seeds"] == 1 and row["episodes"] == second.episodes
    assert row["steps"] == second.steps and row["core_hours"] > 0 and row["core_hours_counted_from"] == 0
    assert row["per_seed"] == [(out.name, second.episodes, row["running_success"])]
    r = CliRunner().invoke(main, ["train", "curves", "--training", str(out.parents[1]), "--figure", str(tmp_path / "c.png")])
    assert r.exit_code == 0, r.output
    assert "mc_tl" in r.output and (tmp_path / "c.png").stat().st_size > 0
    (tmp_path / "empty").mkdir()
    r = CliRunner().invoke(main, ["train", "curves", "--training", str(tmp_path / "empty"), "--figure", str(tmp_path / "d.png")])
    assert r.exit_code != 0 and "no mc_<variant>/seed_<S>/ run" in r.output and not (tmp_path / "d.png").exists()


def test_resume_refuses_another_variant(tiny_run):
    out, _, _ = tiny_run
    with pytest.raises(TrainingError, match="mc_tl checkpoint"):
        train(TrainConfig("t", episodes=1, out=out, fixed={"look_ahead": 2.0}, max_steps=1))
    assert read_meta(out / "checkpoint.zip")["std_every"] == 5000  # the paper's, recorded
    with pytest.raises(TrainingError, match="--std-every 5000, not 50"):
        train(TrainConfig("tl", episodes=1, out=out, max_steps=1, std_every=50))
    meta = read_meta(out / "checkpoint.zip")
    assert meta["init_mean"] == "tuned" and len(meta["mean_init"]) == 2  # the default start, recorded
    with pytest.raises(TrainingError, match="--init-mean tuned, not centre"):
        train(TrainConfig("tl", episodes=1, out=out, max_steps=1, init_mean="centre"))


def test_agent_from_the_tiny_run(tiny_run):
    from stable_baselines3 import PPO

    from dgbench_agents.mc import MCLAgent, MCTLAgent

    out, _, _ = tiny_run
    agent = MCTLAgent(checkpoint=str(out / "checkpoint.zip"))
    obs = Observation.from_history([IterationState.zeros()])
    p = agent.act(obs)
    assert isinstance(p, MetaParams)
    assert ACTION_LOW[0] <= p.look_ahead <= ACTION_HIGH[0] and ACTION_LOW[1] <= p.time_budget <= ACTION_HIGH[1]
    mean = PPO.load(out / "checkpoint.zip", device="cpu").predict(obs.flat(), deterministic=True)[0]
    np.testing.assert_allclose([p.look_ahead, p.time_budget], np.clip(mean, ACTION_LOW, ACTION_HIGH), atol=1e-5)
    with pytest.raises(ValueError, match="mc_tl checkpoint; this agent is mc_l"):
        MCLAgent(checkpoint=str(out / "checkpoint.zip"))


def test_exported_checkpoint_is_slim_and_acts_the_same(tiny_run, tmp_path):
    from dgbench.learning.mc_train import export_actor, snapshot_due
    from dgbench_agents.mc import MCTLAgent

    out, _, _ = tiny_run
    slim = export_actor(out / "checkpoint.zip", tmp_path / "tl.zip", {"exported_from": "here"})
    assert slim.stat().st_size < (out / "checkpoint.zip").stat().st_size / 2
    assert read_meta(slim)["exported_from"] == "here" and read_meta(slim)["episodes"] == read_meta(out / "checkpoint.zip")["episodes"]
    obs = Observation.from_history([IterationState.zeros()])
    assert MCTLAgent(checkpoint=str(slim)).act(obs) == MCTLAgent(checkpoint=str(out / "checkpoint.zip")).act(obs)
    assert snapshot_due(999, 1000) and snapshot_due(990, 2003) and not snapshot_due(1000, 1999) and not snapshot_due(5, 5)


def test_the_record_says_how_it_was_trained_and_the_leaderboard_names_it(tiny_run, tmp_path):
    """The checkpoint's record carries its command, commit, running success and dgbench version;
    LEADERBOARD.md's lines name a shipped checkpoint with its schedule beside the paper's, and
    say which are not shipped."""
    from dgbench import __version__
    from dgbench.learning.mc_record import leaderboard_notes
    from dgbench.results.leaderboard import trained_lines

    def leaderboard_lines(paths):
        return trained_lines(leaderboard_notes(paths))
    from dgbench.learning.mc_train import export_actor

    out, _, second = tiny_run
    meta = read_meta(out / "checkpoint.zip")
    assert meta["command"] == ("dgbench train mc --variant tl --episodes 1000000 --seed 0 --std-every 5000 "
                               "--init-mean tuned --workers 1")
    assert meta["dgbench_version"] == __version__ and len(meta["commit"]) in (0, 40)
    from dgbench.learning.mc_train import training_benchmark_version

    assert meta["benchmark_version"] == training_benchmark_version("blocks_3_6")
    assert meta["benchmark_version"].startswith("suite-") and meta["benchmark_version"].endswith(f"dgbench-{__version__}")
    assert meta["running_success"] == pytest.approx(second.success_rate)
    slim = export_actor(out / "checkpoint.zip", tmp_path / "tl.zip")
    lines = leaderboard_lines({"tl": slim, "t": tmp_path / "t.zip"})
    assert "- `mc_t`: not shipped yet (dgbench/data/mc/t.zip)" in lines
    (tl,) = [line for line in lines if line.startswith("- `mc_tl`")]
    assert f"{meta['episodes']:,} episodes on `blocks_3_6`" in tl and f"benchmark `{meta['benchmark_version']}`" in tl and "every 5,000 episodes (the paper's)" in tl and meta["command"] in tl
    look, budget = meta["mean_init"]
    assert f"started at the grid search's tuned pair (T_L {look:g} s, T_T {budget:g} s)" in tl and " core-hours; " in tl
    from dgbench.learning.mc_record import start_text

    assert start_text({"init_mean": "tuned", "mean_init": [1.0], "controls": ["time_budget"], "fixed": {"look_ahead": 2.0}}) == (
        "T_L fixed at 2 s; started at the grid search's tuned value (T_T 1 s)")
    (tmp_path / "bad.zip").write_text("not a zip")
    assert "not a dgbench meta-controller checkpoint" in leaderboard_lines({"l": tmp_path / "bad.zip"})[-1]
    meta["std_every"] = 500
    from dgbench.learning.mc_record import schedule_text

    assert schedule_text(meta) == ("std from 1 down by 0.05 every 500 episodes "
                                   "(compressed 10x against the paper's 5,000 and 150,000 episodes)")


def test_agent_without_checkpoint_says_how_to_make_one(tmp_path, monkeypatch):
    import dgbench_agents.mc as mc

    monkeypatch.setattr(mc, "shipped_path", lambda variant: tmp_path / f"{variant}.zip")  # as before one ships
    with pytest.raises(ValueError, match=r"no checkpoint at .*tl\.zip.*dgbench train mc --variant tl"):
        mc.MCTLAgent()


def test_the_shipped_mc_tl_acts_out_of_the_box():
    from dgbench.learning.mc_record import read_record, shipped_path
    from dgbench_agents.mc import MCTLAgent

    record = read_record(shipped_path("tl"))
    assert record["variant"] == "tl" and record["episodes"] >= 1000 and record["benchmark_version"].startswith("suite-")
    p = MCTLAgent().act(Observation.from_history([IterationState.zeros()]))
    assert ACTION_LOW[0] <= p.look_ahead <= ACTION_HIGH[0] and ACTION_LOW[1] <= p.time_budget <= ACTION_HIGH[1]


def test_cli_train_mc_needs_a_fixed_value(monkeypatch, tmp_path):
    from click.testing import CliRunner

    import dgbench.api.tuned as tuned
    from dgbench.cli import main

    monkeypatch.setattr(tuned, "default_path", lambda method: tmp_path / "grid_search.json")
    r = CliRunner().invoke(main, ["train", "mc", "--variant", "t", "--episodes", "5", "--out", str(tmp_path / "run")])
    assert r.exit_code == 2
    assert "--fixed-look-ahead" in r.output and "dgbench tune grid" in r.output
    assert not (tmp_path / "run").exists()


def test_core_seconds_count_the_workers_and_a_record_without_them_counts_from_its_resume(tmp_path):
    import json
    import time
    import zipfile

    from stable_baselines3.common.vec_env import SubprocVecEnv

    from dgbench.learning.mc_train import cpu_seconds

    vec = SubprocVecEnv([_Busy] * 2, start_method="fork")
    try:
        before, mine = cpu_seconds(vec), time.process_time()
        vec.reset()  # each worker spins 0.3 s of CPU: read from /proc, they count
        assert cpu_seconds(vec) - before >= 0.5 > time.process_time() - mine
    finally:
        vec.close()
    out = tmp_path / "mc_tl" / "seed_0"
    train(TrainConfig("tl", episodes=10**6, out=out, n_steps=8, batch_size=8, max_steps=8))
    ckpt = out / "checkpoint.zip"
    meta = read_meta(ckpt)
    for key in ("cpu_seconds", "cpu_seconds_from_episode"):  # as a record made before the fields existed
        meta.pop(key)
    with zipfile.ZipFile(ckpt) as z:
        members = {n: z.read(n) for n in z.namelist()}
    members["dgbench_mc.json"] = json.dumps(meta).encode()
    with zipfile.ZipFile(ckpt, "w") as z:
        for n, data in members.items():
            z.writestr(n, data)
    train(TrainConfig("tl", episodes=10**6, out=out, n_steps=8, batch_size=8, max_steps=16))
    resumed = read_meta(ckpt)
    assert resumed["cpu_seconds_from_episode"] == meta["episodes"] and resumed["cpu_seconds"] > 0


def test_resume_keeps_the_checkpoints_fixed_value(monkeypatch, tmp_path):
    import dgbench.api.tuned as tuned

    monkeypatch.setattr(tuned, "default_path", lambda method: tmp_path / "grid_search.json")  # no tuned file
    out = tmp_path / "mc_l" / "seed_0"
    train(TrainConfig("l", episodes=10**6, out=out, fixed={"time_budget": 1.0}, n_steps=8, batch_size=8, max_steps=8,
                      init_mean="centre"))
    r = train(TrainConfig("l", episodes=10**6, out=out, n_steps=8, batch_size=8, max_steps=16))  # no option needed now
    assert r.resumed_from == 8 and read_meta(out / "checkpoint.zip")["fixed"] == {"time_budget": 1.0}
    with pytest.raises(TrainingError, match="trained with fixed"):
        train(TrainConfig("l", episodes=10**6, out=out, fixed={"time_budget": 2.0}, max_steps=24))
