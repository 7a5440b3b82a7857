import numpy as np
import pytest

from dgbench.scenario.trajectory import KINDS, RANGES, Trajectory, TrajectoryParams, sample_params

CASES = [(k, d) for k in KINDS for d in (1, -1)]


def make(kind, direction, theta=37.0, seed=0):
    rng = np.random.default_rng(seed)
    p = sample_params(kind, rng)
    return Trajectory(TrajectoryParams(kind, theta, p.r, p.length, direction, p.speed), height=0.01)


def test_sampled_params_lie_in_the_papers_ranges():
    rng = np.random.default_rng(1)
    for kind in KINDS:
        for _ in range(500):
            p = sample_params(kind, rng)
            assert p.validate() == []
            for name, (lo, hi) in RANGES[kind].items():
                assert lo <= getattr(p, name) <= hi
            assert p.direction in (1, -1)


@pytest.mark.parametrize("kind,direction", CASES)
def test_continuous_and_constant_speed(kind, direction):
    tr = make(kind, direction)
    t = np.linspace(0.0, tr.duration, 40001)
    pos = tr.position(t)
    step = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    dt = t[1] - t[0]
    # no jumps: never further than the speed allows, and the speed is the same everywhere
    np.testing.assert_allclose(step / dt, tr.params.speed, rtol=2e-3)
    v = tr.velocity(t[:-1])
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), tr.params.speed, rtol=1e-9)
    # velocity agrees with the finite difference of the position
    fd = np.diff(pos, axis=0) / dt
    assert np.percentile(np.linalg.norm(fd - v, axis=1), 99) < 1e-3 * tr.params.speed * 10
    assert np.all(pos[:, 2] == 0.01)


@pytest.mark.parametrize("kind,direction", CASES)
def test_end_is_known_and_geometry_matches_parameters(kind, direction):
    tr = make(kind, direction)
    p = tr.params
    start, end = tr.position(0.0), tr.position(tr.duration)
    np.testing.assert_allclose(tr.position(tr.duration + 5.0), end)
    assert tr.finished(tr.duration) and not tr.finished(tr.duration - 1e-3)
    assert np.all(tr.velocity(tr.duration + 1.0) == 0)
    if kind == "circular":
        radii = np.linalg.norm(tr.points[:, :2], axis=1)
        np.testing.assert_allclose(radii, p.r, atol=1e-9)
        np.testing.assert_allclose(tr.path_length, p.length, rtol=1e-6)
    else:
        np.testing.assert_allclose(np.linalg.norm(end[:2] - start[:2]), p.length, atol=1e-9)
        # the baseline's middle is at distance r along the angle theta
        mid = (start[:2] + end[:2]) / 2
        np.testing.assert_allclose(mid, p.r * np.array([np.cos(np.deg2rad(p.theta)), np.sin(np.deg2rad(p.theta))]), atol=1e-9)


@pytest.mark.parametrize("kind,direction", CASES)
def test_direction_is_counter_clockwise_for_plus_one(kind, direction):
    tr = make(kind, direction)
    a0 = np.arctan2(*tr.position(0.0)[1::-1])
    a1 = np.arctan2(*tr.position(tr.duration)[1::-1])
    swept = (a1 - a0 + np.pi) % (2 * np.pi) - np.pi
    assert np.sign(swept) == direction


def test_sinusoidal_and_rectangular_stray_from_the_baseline():
    for kind in ("sinusoidal", "rectangular"):
        tr = make(kind, 1, theta=0.0)
        x = tr.points[:, 0]
        assert x.max() - tr.params.r == pytest.approx(0.08, abs=1e-6)
        assert tr.params.r - x.min() == pytest.approx(0.08, abs=1e-6)


def test_heading_is_constant_except_on_the_circle():
    assert np.ptp(make("rectangular", 1).heading(np.linspace(0, 20, 50))) == 0
    circ = make("circular", 1)
    h = circ.heading(np.linspace(0, circ.duration, 50))
    np.testing.assert_allclose(np.diff(h), np.diff(h)[0], rtol=1e-3)


def test_invalid_parameters_are_named():
    bad = TrajectoryParams("linear", 10.0, 0.2, 1.0, 2, 0.5)
    fields = {f for f, _ in bad.validate()}
    assert fields == {"r", "direction", "speed"}
    assert TrajectoryParams("spiral", 0, 0.5, 1, 1, 0.03).validate()[0][0] == "kind"


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("direction", [1, -1])
def test_one_time_gives_numpys_interpolation_to_the_bit(kind, direction):
    """position(t) and heading(t) for one float t take a path without numpy (the world asks
    at every physics step); they must answer what np.interp does, bit for bit: at random
    times, at every vertex, at physics steps, before the start and after the end."""
    traj = make(kind, direction, seed=3)
    rng = np.random.default_rng(1)
    times = np.concatenate([rng.uniform(-1.0, traj.duration + 1.0, 400), traj._s / traj.params.speed,
                            np.arange(0.0, traj.duration + 0.1, 1 / 240)[::5], [0.0, traj.duration, -0.0]])
    for t in times.tolist():
        fast, slow = traj.position(t), traj.position(np.array(t))
        assert fast.shape == (3,) and fast.tobytes() == np.asarray(slow, dtype=float).tobytes(), t
        assert np.float64(traj.heading(t)).tobytes() == np.float64(traj.heading(np.array(t))).tobytes(), t
    assert traj.position(np.array([0.5, 1.0])).shape == (2, 3)  # arrays keep numpy's path
