"""The planning scene's broad phase: its geometry encloses PyBullet's, and its checks give
exactly the answers of ``Robot.in_collision``, in the frozen suites' scenes."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest
from kinematics_reference import link_frames

from dgbench import kinematics as K
from dgbench.calibration.broad_phase_numpy import NumpyBroadPhase, obstacle_rows_numpy
from dgbench.calibration.near_contact import HOME, near_contacts, near_obstacles
from dgbench.collision import broad_phase as bp
from dgbench.collision.planning_scene import PlanningScene
from dgbench.pipeline.episode import PLANNING_MARGIN, inflated
from dgbench.scenario.suites import load_setup
from dgbench.sim.robot import _collision_vertices


def _frames(q) -> np.ndarray:
    """(N, 8, 4, 4) poses of kinematics.FRAMES in the base frame for q (N, 6), from the arm's
    closed-form chain (what the kernel computes), to compare with the URDF's chain (kinematics_reference)."""
    q = np.asarray(q, dtype=float).reshape(-1, 6)
    n = len(q)
    S = np.empty((n, 7, 3, 4))
    F = np.empty((25, 4))
    for i in range(n):
        K.chain(q[i], F)
        S[i] = F[3:24].reshape(7, 3, 4)
    c, s = np.cos(q[:, 0]), np.sin(q[:, 0])
    Rz = np.zeros((n, 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
    out = np.zeros((n, 8, 4, 4))
    out[:, 0] = np.eye(4)
    out[:, 1:, :3] = np.einsum("nij,nfjk->nfik", Rz, S)
    out[:, 1:, 3, 3] = 1.0
    return out


def _sphere_centres(b: bp.BroadPhase, q) -> np.ndarray:
    """World centres (N, S, 3) of the broad phase's spheres for configurations q (N, 6)."""
    out, ref = [], NumpyBroadPhase(b)
    for row in np.asarray(q, dtype=float).reshape(-1, 6).tolist():
        c, s = math.cos(row[0]), math.sin(row[0])
        out.append(ref._frames(row)[1][:3].T @ np.array(((c, s, 0.0), (-s, c, 0.0), (0.0, 0.0, 1.0))))
    return np.array(out)

SETUPS = ("blocks_3_6", "blocks_7_9", "household", "cluttered_household")


@pytest.fixture(scope="module")
def scene():
    with PlanningScene() as s:
        yield s


def _pose(pos, orn) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
    T[:3, 3] = pos
    return T


def _world_vertices(scene: PlanningScene) -> list[np.ndarray]:
    """PyBullet's collision vertices of every link of the collision model, in the world."""
    robot, client = scene.robot, scene.client
    out = []
    for link in robot.collision_model.link_list:
        if link == -1:
            T = _pose(*p.getBasePositionAndOrientation(robot.body, physicsClientId=client))
        else:
            T = _pose(*p.getLinkState(robot.body, link, computeForwardKinematics=True, physicsClientId=client)[:2])
        v = _collision_vertices(client, robot.body, link)
        out.append(v @ T[:3, :3].T + T[:3, 3])
    return out


def _agree(scene: PlanningScene, qs: np.ndarray) -> tuple[int, int]:
    """(configurations whose answers differ between the old path and the scene, valid ones)."""
    bodies = scene.obstacle_ids
    old = np.array([not scene.robot.in_collision(q, bodies) for q in qs])
    before = scene.checks
    new = np.array([scene.is_valid(q) for q in qs])
    assert scene.checks - before == len(qs)  # one check per call, as before
    return int((old != new).sum()), int(old.sum())


# --------------------------------------------------------------------------- geometry


def test_closed_form_frames_match_kinematics():
    q = np.random.default_rng(0).uniform(-math.pi, math.pi, (200, 6))
    F = _frames(q)
    L = link_frames(q)
    assert np.abs(F[:, 1:] - L[:, :7]).max() < 5e-11  # the URDF's pi/2 is 5e-12 short of the chain's
    assert np.allclose(F[:, 0], np.eye(4))


def test_frames_match_pybullet_including_the_gripper(scene):
    """numpy's frames are PyBullet's (float32 poses) for the arm and, through tool0, the gripper."""
    robot = scene.robot
    shapes = robot.collision_geometry()
    index = {n: i for i, n in enumerate(bp.FRAMES)}
    for q in np.random.default_rng(1).uniform(-math.pi, math.pi, (30, 6)):
        robot.set_joints(q)
        F = _frames(q)[0]
        for (frame, pose, _, _), link in zip(shapes, robot.collision_model.link_list):
            if link == -1:
                continue
            s = p.getLinkState(robot.body, link, computeForwardKinematics=True, physicsClientId=scene.client)
            assert np.abs(F[index[frame]] @ pose - _pose(*s[:2])).max() < 2e-6


def test_spheres_enclose_each_links_hull_with_margin(scene):
    """Every collision vertex, and points inside each hull, lie in a sphere of their link
    shrunk by the margin (PyBullet's vertices in PyBullet's poses, spheres from numpy)."""
    b = scene.broad_phase
    rng = np.random.default_rng(2)
    for q in rng.uniform(-math.pi, math.pi, (20, 6)):
        scene.robot.set_joints(q)
        centres = _sphere_centres(b, q)[0]
        for k, v in enumerate(_world_vertices(scene)):
            w = rng.dirichlet(np.full(len(v), 0.05), 300)  # convex combinations: inside the hull
            points = np.concatenate([v, w @ v])
            mine = b.link == k
            d = np.linalg.norm(points[:, None, :] - centres[mine][None], axis=2) - b.radius[mine] + b.margin
            assert d.min(axis=1).max() < 1e-5, f"link {k}"


def test_enclosing_spheres_cover_random_hulls():
    rng = np.random.default_rng(3)
    for _ in range(20):
        v = rng.normal(size=(rng.integers(8, 200), 3)) * rng.uniform(0.01, 0.3, 3)
        c, r = bp.enclosing_spheres(v, 0.002, 8)
        inside = rng.dirichlet(np.full(len(v), 0.1), 2000) @ v
        for points in (v, inside):
            d = np.linalg.norm(points[:, None] - c[None], axis=2) - r
            assert d.min(axis=1).max() < 1e-12


def test_support_tables_bound_the_hulls(scene):
    """The tables bound what they stand for: lowest vertex heights (ground, base plane) and
    the forearm's top / the wrist links' bottoms in wrist_1's frame. (The vertices are read
    from PyBullet's float32 poses again here: they move by about 1e-8 m.)"""
    b = scene.broad_phase
    shapes = [bp.LinkShape(*g) for g in scene.robot.collision_geometry()]
    hulls = {f: np.concatenate([s.carried_vertices() for s in shapes if bp.FRAMES.index(s.frame) == f]) for f in range(8)}
    assert set(b._tables) == {2, 3, 4} and set(b._wrist_bottoms) == {5, 6, 7}
    ref = NumpyBroadPhase(b)
    for q in np.random.default_rng(4).uniform(-math.pi, math.pi, (300, 6)):
        F = _frames(q)[0]
        lows = ref._lowest(q.tolist(), ref._frames(q.tolist())[0])
        for f, low in lows.items():
            assert low <= (hulls[f] @ F[f][:3, :3].T + F[f][:3, 3])[:, 2].min() + 1e-6
        W1 = np.linalg.inv(F[4])
        top = (hulls[3] @ (W1 @ F[3])[:3, :3].T + (W1 @ F[3])[:3, 3])[:, 2].max()
        assert top <= b._forearm_top[bp._cell(K.HALF_PI + q[3])] + 1e-6
        for f, (z, table) in b._wrist_bottoms.items():
            T = W1 @ F[f]
            bottom = (hulls[f] @ T[:3, :3].T + T[:3, 3])[:, 2].min()
            assert bottom >= (z if table is None else z - table[bp._cell(q[5])]) - 1e-6


def test_obstacle_boxes_contain_pybullet_shapes(scene):
    """Our box of each obstacle holds PyBullet's shape of it: the AABB of a box or a
    cylinder (their margins lie inside them), the hull vertices of a trapezoid (margin 0;
    its AABB keeps the default 1 mm margin it was created with)."""
    for setup in SETUPS:
        obstacles = inflated(load_setup(setup).trials[0].obstacles, PLANNING_MARGIN)
        scene.set_obstacles(obstacles)
        rows, half = bp._obstacle_rows(obstacles)
        for i, (o, body) in enumerate(zip(obstacles, scene.obstacle_ids)):
            if o.shape == "trapezoid":
                T = _pose(*p.getBasePositionAndOrientation(body, physicsClientId=scene.client))
                v = np.asarray(p.getMeshData(body, -1, physicsClientId=scene.client)[1])
                points = v @ T[:3, :3].T + T[:3, 3]
            else:
                lo, hi = (np.array(x) for x in p.getAABB(body, physicsClientId=scene.client))
                points = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
                if o.shape == "box":  # the box's own corners (its AABB is larger when turned)
                    points = None
            if points is None:
                continue
            local = rows[3 * i : 3 * i + 3] @ np.c_[points, np.ones(len(points))].T
            if o.shape == "trapezoid":
                assert (np.abs(local) <= half[3 * i : 3 * i + 3] + 1e-6).all(), (setup, i)
            else:  # cylinders stand upright in the suites: their AABB is their box
                world = -rows[3 * i : 3 * i + 3, :3].T @ rows[3 * i : 3 * i + 3, 3]
                extent = np.abs(rows[3 * i : 3 * i + 3, :3].T) @ half[3 * i : 3 * i + 3, 0]
                assert (world - extent <= lo + 1e-6).all() and (hi <= world + extent + 1e-6).all(), (setup, i)
        # boxes: PyBullet's box is built from the same size and pose (create_obstacle)
        for o, body in zip(obstacles, scene.obstacle_ids):
            if o.shape == "box":
                data = p.getCollisionShapeData(body, -1, physicsClientId=scene.client)[0]
                assert np.allclose(np.asarray(data[3]), o.size, atol=1e-9)


# --------------------------------------------------------------------------- answers


def test_obstacle_rows_equal_numpys_to_the_bit():
    """The obstacles' box rows, in Python floats, are numpy's of before bit for bit: on the
    suites' trials and on random obstacles of every shape with unnormalised quaternions."""
    from dgbench.scenario.format import Obstacle

    rng = np.random.default_rng(3)
    cases = [t.obstacles for s in SETUPS for t in load_setup(s).trials[:50]]
    for _ in range(3000):
        shape = ("box", "cylinder", "trapezoid")[rng.integers(3)]
        size = tuple(rng.uniform(0.01, 0.4, 3).tolist())
        if shape == "cylinder":
            size = (size[0], size[0], size[2])
        cases.append([Obstacle(shape, tuple(rng.uniform(-1, 1, 3).tolist()), tuple(rng.normal(0, 2, 4).tolist()), size,
                               size[0] / 2 if shape == "trapezoid" else 0.0) for _ in range(rng.integers(1, 8))])
    for obstacles in cases:
        mine, ref = bp._obstacle_rows(obstacles), obstacle_rows_numpy(obstacles)
        assert all(a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b) for a, b in zip(mine, ref))


@pytest.mark.parametrize("setup", SETUPS)
def test_checks_answer_as_pybullet_in_the_suites(scene, setup):
    """5,000 random and 5,000 near-obstacle configurations over the four setups (first
    trial, obstacles as perceived and inflated as the episode plans), and configurations at
    the boundary of a contact: the scene answers exactly as ``Robot.in_collision``."""
    rng = np.random.default_rng(SETUPS.index(setup))
    trial = load_setup(setup).trials[0]
    total = 0
    for obstacles, n in ((trial.obstacles, 450), (inflated(trial.obstacles, PLANNING_MARGIN), 800)):
        scene.set_obstacles(obstacles)
        random = rng.uniform(-math.pi, math.pi, (n, 6))
        near = near_obstacles(scene, obstacles, rng, n)
        boundary = near_contacts(scene, np.concatenate([random[:100], near]), rng, 40)
        for qs in (random, near, boundary):
            differ, valid = _agree(scene, qs)
            assert differ == 0
            total += len(qs)
        # first_invalid: the sphere tests of all rows at once, the same answers and counts
        qs = np.concatenate([near[:200], random[:50]])
        old = [not scene.robot.in_collision(q, scene.obstacle_ids) for q in qs]
        expected = next((i for i, ok in enumerate(old) if not ok), None)
        before = scene.checks
        assert scene.first_invalid(qs) == expected
        assert scene.checks - before == (len(qs) if expected is None else expected + 1)
    assert total >= 2500


def test_the_kernels_residual_is_within_the_numpy_references(scene):
    """Where the compiled certificates leave a configuration undecided, the numpy reference
    leaves it undecided too, and the kernel's record of what is left (obstacle pairs, self
    pairs, ground links) lies within the reference's: the kernel's further certificates only
    take tests away. Each of the two, tested by PyBullet, gives ``in_collision``'s answer."""
    from dgbench.collision.sphere_kernel import UNDECIDED

    rng = np.random.default_rng(11)
    undecided = smaller = 0
    for setup in ("blocks_7_9", "cluttered_household"):
        scene.set_obstacles(inflated(load_setup(setup).trials[0].obstacles, PLANNING_MARGIN))
        b, ref, bodies = scene.broad_phase, NumpyBroadPhase(scene.broad_phase), scene.obstacle_ids
        near = near_obstacles(scene, scene.obstacles, rng, 600)
        qs = np.concatenate([near, near_contacts(scene, near[:200], rng, 20)])
        for q in qs:
            if b.classify(q) != UNDECIDED:
                continue
            undecided += 1
            mine, theirs = b.residual(q), ref.check(q)
            assert not isinstance(theirs, bool), "the reference decided what the kernel could not"
            if isinstance(mine, bp.Residual):
                assert set(mine.obstacle_pairs) <= set(theirs.obstacle_pairs)
                assert set(mine.self_pairs) <= set(theirs.self_pairs)
                assert set(mine.ground) <= set(theirs.ground)
                smaller += mine != theirs
            else:  # the same call decided it: impossible, it is one verdict
                raise AssertionError(f"residual() decided {q} that classify() left undecided")
            want = not scene.robot.in_collision(q, bodies)
            assert scene._decided(q, mine) == want == scene._decided(q, theirs)
    assert undecided >= 50 and smaller > 0, (undecided, smaller)  # the test has cases, and the kernel takes tests away


def test_the_recording_checks_answer_as_residual_and_leave_the_record_clean(scene):
    """The planning scene's one-call checks (`within_residual`, `run_residual`) share one
    record between calls: each gives `residual`'s answer (a Residual equal to it), and leaves
    the record zeroed, also after a COLLIDING verdict that recorded pairs before it was
    certain, so that nothing of one answer leaks into the next."""
    from dgbench.collision.planning_scene import JOINT_UPPER

    rng = np.random.default_rng(5)
    scene.set_obstacles(inflated(load_setup("cluttered_household").trials[0].obstacles, PLANNING_MARGIN))
    b = scene.broad_phase
    near = near_obstacles(scene, scene.obstacles, rng, 300)
    qs = np.concatenate([near, near_contacts(scene, near[:100], rng, 20)])
    qs = qs[(np.abs(qs) <= JOINT_UPPER).all(axis=1)]
    kinds = set()
    for q in qs:
        got = b.within_residual(q, JOINT_UPPER)
        assert not b._rec.any()
        want = b.residual(q)
        assert not b._rec.any()
        assert got == want
        kinds.add(type(want).__name__ if not isinstance(want, bool) else str(want))
    assert kinds == {"True", "False", "Residual"}, kinds  # all three answers were met
    i = 0
    while i < len(qs):  # runs over the same rows stop where the single checks say
        j, verdict = b.run_residual(qs, i, len(qs), JOINT_UPPER)
        assert not b._rec.any()
        assert all(b.residual(q) is True for q in qs[i:j])
        if j == len(qs):
            assert verdict is True
            break
        assert verdict is not True and verdict == b.residual(qs[j])
        i = j + 1


def test_deferred_obstacles_get_bodies_only_when_tested_and_answer_alike(scene):
    """With ``defer``, an obstacle gets its PyBullet body only when a residual test names it:
    over perceived obstacle sets that change every iteration (as the episode's), the checks
    answer as ``Robot.in_collision`` with every body in place, and far fewer bodies are made."""
    rng = np.random.default_rng(8)
    base = inflated(load_setup("cluttered_household").trials[0].obstacles, PLANNING_MARGIN)
    scene.set_obstacles(base)
    near = near_obstacles(scene, base, rng, 120)
    created = 0
    for k in range(6):  # each "iteration": sizes perturbed, so no body can be reused
        perceived = [type(o)(o.shape, o.position, o.orientation, tuple(x * (1 + 0.01 * (k + 1)) for x in o.size),
                             o.narrow_width * (1 + 0.01 * (k + 1))) for o in base]
        before = scene.bodies_created
        scene.set_obstacles(perceived, defer=True)
        mine = [scene.is_valid(q) for q in near]
        created += scene.bodies_created - before
        want = [not scene.robot.in_collision(q, scene.obstacle_ids) for q in near]  # every body made now
        assert mine == want
    assert 0 < created < 6 * len(base) / 2, created  # tested obstacles only, and some were


def test_checks_answer_as_pybullet_with_the_gripper_closed(scene):
    scene.set_obstacles(inflated(load_setup("blocks_7_9").trials[0].obstacles, PLANNING_MARGIN))
    rng = np.random.default_rng(7)
    try:
        scene.set_gripper_angle(0.6)
        qs = np.concatenate([rng.uniform(-math.pi, math.pi, (300, 6)), near_obstacles(scene, scene.obstacles, rng, 300)])
        assert _agree(scene, qs)[0] == 0
    finally:
        scene.set_gripper_angle(0.0)


def test_checks_answer_as_pybullet_after_a_rebuild(scene):
    scene.set_obstacles(load_setup("household").trials[0].obstacles)
    scene._rebuild()  # what compaction does
    qs = np.random.default_rng(8).uniform(-math.pi, math.pi, (300, 6))
    assert _agree(scene, qs)[0] == 0


def test_compiled_certificates_decide_most_planning_configurations(scene):
    """The compiled certificates (``classify``) must decide most configurations an arm plans
    through near HOME in a cluttered scene, or checks silently fall back to PyBullet: this
    guards their coverage (answers are covered by the agreement tests above)."""
    from dgbench.collision.sphere_kernel import UNDECIDED

    scene.set_obstacles(inflated(load_setup("blocks_7_9").trials[0].obstacles, PLANNING_MARGIN))
    qs = np.clip(HOME + np.random.default_rng(9).normal(0.0, 0.6, (2000, 6)), -math.pi, math.pi)
    undecided = sum(scene.broad_phase.classify(q) == UNDECIDED for q in qs)
    assert undecided / len(qs) < 0.15


def test_mesh_links_are_pybullets_meshes(scene):
    """The kernel's exact hull test is for the links PyBullet collides as meshes: every link
    but the gripper's two box-shaped pads, read from PyBullet's geometry types."""
    robot = scene.robot
    geometry = robot.collision_geometry()
    names = {i: n for n, i in robot.link_ids.items()}
    boxes = [names[link] for link, (*_, mesh) in zip(robot.collision_model.link_list, geometry) if not mesh]
    assert len(boxes) == 2 and all(n.startswith("robotiq_") for n in boxes), boxes
    for link, (*_, vertices, mesh) in zip(robot.collision_model.link_list, geometry):
        if not mesh:  # a box: its 8 corners and nothing else
            assert len(np.unique(vertices, axis=0)) == 8
