"""The learned pose predictor: representation, data, training and resume, shipped weights."""

import hashlib
import json
from dataclasses import replace

import numpy as np
import pytest

from dgbench import seeding
from dgbench.geometry import yaw_quat
from dgbench.learning import predictor_data
from dgbench.learning.predictor_data import DataSpec, generate, make_batch, sample_histories
from dgbench.learning.predictor_eval import CURVED, case_errors, eval_cases
from dgbench.pipeline.kalman import KalmanPredictor
from dgbench.pipeline.learned_predictor import (
    HISTORY_LEN,
    N_INPUTS,
    MLPWeights,
    WeightsError,
    default_predictor,
    history_features,
    right_aligned,
    shipped_weights_path,
)
from dgbench.pipeline.perception import PERIOD, RATE_HZ, Perception, PoseHistory
from dgbench.pipeline.predictor import ConstantVelocity
from dgbench.scenario.trajectory import KINDS, Trajectory, TrajectoryParams

TINY = DataSpec(trajectories_per_kind=3, histories_per_trajectory=4, horizons_per_history=3)


@pytest.fixture(scope="module")
def mlp():
    return default_predictor()


def history_of(kind="circular", frames=192, theta=30.0, yaw=0.4, seed=0, noise=True):
    traj = Trajectory(TrajectoryParams(kind, theta, 0.8 if kind == "circular" else 0.5, 1.5 if kind == "circular" else 1.0, 1, 0.06), 0.01)
    perception = Perception(np.random.default_rng(seed))
    if not noise:
        perception.rng = type("Quiet", (), {"normal": staticmethod(lambda m, s, n: np.zeros(n))})()
    for f in range(frames):
        t = f / RATE_HZ
        perception.observe(t, traj.position(t), yaw_quat(float(traj.heading(t)) + yaw))
    return traj, perception.history()


# ---------------------------------------------------------------- representation and predictor


def test_shapes_and_unit_quaternions(mlp):
    _, h = history_of()
    out = mlp.predict(h, h.times[-1] + 0.01, np.linspace(0, 8, 17))
    assert out.shape == (17, 7) and np.all(np.isfinite(out))
    np.testing.assert_allclose(np.linalg.norm(out[:, 3:], axis=1), 1.0, atol=1e-9)
    assert mlp.predict(h, h.times[-1], 2.0).shape == (1, 7)
    with pytest.raises(ValueError):
        mlp.predict(PoseHistory(np.zeros(0), np.zeros((0, 7))), 0.0, [1.0])


def test_batched_equals_per_call(mlp):
    _, h = history_of("rectangular")
    la = np.linspace(0, 8, 9)
    batched = mlp.predict(h, h.times[-1] + 0.03, la)
    single = np.array([mlp.predict(h, h.times[-1] + 0.03, [t])[0] for t in la])
    np.testing.assert_allclose(batched, single, atol=1e-6)  # float32 products summed in another order


@pytest.mark.parametrize("frames", [1, 2, 5, 40, 191, 192])
def test_short_histories_are_padded_and_the_padding_is_ignored(mlp, frames):
    _, h = history_of("sinusoidal", frames)
    xy, yaw, n = right_aligned(h)
    x, phi = history_features(xy, yaw, n)
    assert x.shape == (1, N_INPUTS) and n[0] == frames
    # whatever the absent (older) slots hold, the inputs are the same
    junk_xy, junk_yaw = xy.copy(), yaw.copy()
    junk_xy[0, : HISTORY_LEN - frames] = 123.0
    junk_yaw[0, : HISTORY_LEN - frames] = -7.0
    x2, phi2 = history_features(junk_xy, junk_yaw, n)
    np.testing.assert_array_equal(x, x2)
    assert phi == phi2
    # the deltas of absent frames are zero, the present fraction is the last input
    assert np.count_nonzero(x[0, : HISTORY_LEN - 1]) <= frames - 1
    assert x[0, -1] == pytest.approx(frames / HISTORY_LEN)
    out = mlp.predict(h, h.times[-1], [0.0, 4.0, 8.0])
    assert np.all(np.isfinite(out))
    if frames == 1:  # nothing is known of the motion: stay near the one estimate
        assert np.linalg.norm(out[0, :2] - h.latest[:2]) < 0.05


def test_a_long_history_uses_its_last_12_seconds(mlp):
    traj, h = history_of("linear", 192)
    longer = PoseHistory(np.concatenate([[-1.0], h.times]), np.vstack([h.poses[:1] + 5.0, h.poses]))
    np.testing.assert_allclose(mlp.predict(longer, h.times[-1], [3.0]), mlp.predict(h, h.times[-1], [3.0]), atol=1e-12)


def test_rotation_and_translation_equivariance(mlp):
    """The same motion elsewhere and turned by any angle gets the same prediction, moved alike."""
    _, h = history_of("circular", 120)
    a, shift = 1.1, np.array([0.3, -0.2, 0.0])
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    qz = np.array(yaw_quat(a))

    def turn(q):  # world rotation about z before q
        x, y, z, w = q
        return np.array([qz[3] * x - qz[2] * y, qz[3] * y + qz[2] * x, qz[3] * z + qz[2] * w, qz[3] * w - qz[2] * z])

    moved = PoseHistory(h.times, np.column_stack([h.poses[:, :3] @ R.T + shift, np.array([turn(q) for q in h.poses[:, 3:]])]))
    la = [0.0, 3.0, 8.0]
    p, pm = mlp.predict(h, h.times[-1], la), mlp.predict(moved, h.times[-1], la)
    np.testing.assert_allclose(pm[:, :3], p[:, :3] @ R.T + shift, atol=1e-4)
    np.testing.assert_allclose(np.abs(np.sum(pm[:, 3:] * np.array([turn(q) for q in p[:, 3:]]), axis=1)), 1.0, atol=1e-6)


def test_numpy_forward_equals_torch(mlp):
    pytest.importorskip("torch")
    from dgbench.learning.predictor_eval import TorchPredictor

    tp = TorchPredictor(mlp.weights)
    for kind, frames in [("circular", 192), ("rectangular", 30), ("linear", 1)]:
        _, h = history_of(kind, frames)
        la = np.linspace(0, 8, 81)
        np.testing.assert_allclose(mlp.predict(h, h.times[-1] + 0.02, la), tp.predict(h, h.times[-1] + 0.02, la), atol=1e-5)


def test_weights_errors_name_the_file(tmp_path):
    with pytest.raises(WeightsError, match="missing.npz"):
        MLPWeights.load(tmp_path / "missing.npz")
    bad = tmp_path / "corrupt.npz"
    bad.write_bytes(shipped_weights_path().read_bytes()[:1000])
    with pytest.raises(WeightsError, match="corrupt.npz"):
        MLPWeights.load(bad)


# ---------------------------------------------------------------- data


def test_data_generation_is_deterministic_and_splits_differ():
    a, b = generate(TINY), generate(TINY)
    for f in predictor_data.PredictorData.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    v = generate(replace(TINY, split="val"))
    assert not np.array_equal(a.xy, v.xy)
    assert len(a) == TINY.n_histories and a.horizon.shape == (len(a), 3)
    ba, bb = make_batch(a, np.arange(5), np.random.default_rng(1)), make_batch(a, np.arange(5), np.random.default_rng(1))
    np.testing.assert_array_equal(ba.x, bb.x)
    np.testing.assert_array_equal(ba.y, bb.y)
    assert not np.array_equal(ba.x, make_batch(a, np.arange(5), np.random.default_rng(2)).x)  # fresh noise


def test_data_matches_the_benchmark_history():
    """A stored history (relative, padded by repeating its first frame) gives the same inputs
    as the same frames in the episode's PoseHistory."""
    traj = Trajectory(TrajectoryParams("sinusoidal", 200.0, 0.5, 1.0, -1, 0.04), 0.01)
    d = sample_histories(traj, 0.3, np.random.default_rng(0), 8, 2)
    assert d.lengths.min() < HISTORY_LEN  # some short ones among them
    for s in range(8):
        n = int(d.lengths[s])
        xy = d.xy[s, HISTORY_LEN - n :].astype(float) + [0.4, -0.1]
        quats = np.array([yaw_quat(float(y)) for y in d.yaw[s, HISTORY_LEN - n :]])
        h = PoseHistory(np.arange(n) / RATE_HZ, np.column_stack([xy, np.full(n, 0.01), quats]))
        x_h, phi_h = history_features(*right_aligned(h))
        x_d, phi_d = history_features(d.xy[s : s + 1], d.yaw[s : s + 1], d.lengths[s : s + 1])
        np.testing.assert_allclose(x_h, x_d, atol=1e-3)
        np.testing.assert_allclose(phi_h, phi_d, atol=1e-6)


def test_data_draws_from_the_training_seed_space_only(monkeypatch):
    calls = []
    real = seeding.derive_seed

    def spy(*keys):
        seed = real(*keys)
        calls.append((keys, seed))
        return seed

    monkeypatch.setattr(seeding, "derive_seed", spy)
    generate(TINY)
    assert calls
    train_seeds = {seed for keys, seed in calls if keys[0] == "train"}
    for keys, _ in calls:  # either a training key, or a purpose derived from a training seed
        assert keys[0] == "train" or keys[0] in train_seeds, keys
    assert all(keys[1].startswith("predictor/train/") for keys, _ in calls if keys[0] == "train")


def test_horizons_stay_inside_the_trajectory():
    d = generate(TINY)
    assert d.horizon.min() >= 0 and d.horizon.max() <= 8.25 + 1e-6
    assert set(np.unique(d.kind)) == set(range(len(KINDS)))
    assert d.lengths.min() >= 1 and d.lengths.max() <= HISTORY_LEN


# ---------------------------------------------------------------- training


def test_training_resumes_exactly(tmp_path):
    pytest.importorskip("torch")
    from dgbench.learning.predictor_train import CheckpointError, TrainConfig, export, train

    cfg = TrainConfig(epochs=2, batch_size=16, warmup_steps=2, train=TINY, val=replace(TINY, split="val", trajectories_per_kind=1))
    straight = train(cfg, tmp_path / "a")
    first = train(replace(cfg, epochs=1), tmp_path / "b")
    assert len(first.reports) == 1
    with pytest.raises(CheckpointError, match="another configuration"):
        train(cfg, tmp_path / "b", resume=True)
    # the one-epoch run's checkpoint, relabelled for the two-epoch config, resumes into the straight run
    import torch

    state = torch.load(tmp_path / "b" / "last.pt", weights_only=False)
    state["config"] = cfg.to_json()
    torch.save(state, tmp_path / "b" / "last.pt")
    resumed = train(cfg, tmp_path / "b", resume=True)
    assert resumed.resumed_from == 1 and [r.epoch for r in resumed.reports] == [1, 2]
    for (w1, b1), (w2, b2) in zip(straight.weights.encoder + straight.weights.head, resumed.weights.encoder + resumed.weights.head):
        np.testing.assert_array_equal(w1, w2)
        np.testing.assert_array_equal(b1, b2)
    out, record = export(resumed, tmp_path / "w.npz", "test")
    assert MLPWeights.load(out).meta["command"] == "test"
    assert json.loads(record.read_text())["resumed_from_epoch"] == 1
    with pytest.raises(CheckpointError, match="nowhere"):
        train(cfg, tmp_path / "nowhere", resume=True)
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "last.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="last.pt"):
        train(cfg, tmp_path / "c", resume=True)


# ---------------------------------------------------------------- shipped weights


def test_shipped_weights_are_small_and_recorded():
    path = shipped_weights_path()
    assert path.stat().st_size < 1_000_000
    record = json.loads(path.with_suffix(".json").read_text())
    assert record["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert record["command"].startswith("dgbench train predictor")
    assert record["seed"] == MLPWeights.load(path).meta["config"]["seed"]


@pytest.fixture(scope="module")
def small_eval():
    return eval_cases(40, seed=123)


@pytest.mark.parametrize("kind", CURVED)
def test_shipped_weights_beat_constant_velocity_on_curved_paths(mlp, small_eval, kind):
    cases = [c for c in small_eval if c.kind == kind]
    la = np.array([2.0, 4.0, 6.0, 8.0])
    e_mlp = case_errors(mlp, cases, la)
    e_cv = case_errors(ConstantVelocity(), cases, la)
    assert np.all(np.nanmean(e_mlp, axis=0) < np.nanmean(e_cv, axis=0)), (np.nanmean(e_mlp, 0), np.nanmean(e_cv, 0))


def test_shipped_weights_hold_up_on_linear_paths(mlp, small_eval):
    cases = [c for c in small_eval if c.kind == "linear"]
    la = np.array([2.0, 4.0, 6.0, 8.0])
    e_mlp, e_cv = case_errors(mlp, cases, la), case_errors(ConstantVelocity(), cases, la)
    assert np.all(np.nanmean(e_mlp, axis=0) < 1.1 * np.nanmean(e_cv, axis=0))


def test_kalman_extrapolates_a_clean_line():
    traj, h = history_of("linear", 100, noise=False)
    now = h.times[-1] + PERIOD / 2
    for p in (KalmanPredictor(), ConstantVelocity()):
        out = p.predict(h, now, [0.0, 5.0])
        np.testing.assert_allclose(out[:, :3], traj.position(now + np.array([0.0, 5.0])), atol=2e-3)
