"""UR5 kinematics against the generated URDF as PyBullet sees it."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pybullet as p
import pytest
from kinematics_reference import link_frames

from dgbench import kinematics as K
from dgbench.sim import assets


@pytest.fixture(scope="module")
def robot():
    client = p.connect(p.DIRECT)
    with assets.suppress_stdout():
        body = p.loadURDF(str(assets.robot_urdf()), useFixedBase=True, physicsClientId=client)
    links = {p.getJointInfo(body, j, physicsClientId=client)[12].decode(): j for j in range(p.getNumJoints(body, physicsClientId=client))}
    yield client, body, links
    p.disconnect(client)


def _angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return math.acos(max(-1.0, min(1.0, (np.trace(Ra.T @ Rb) - 1.0) / 2.0)))


def test_constants_match_the_urdf():
    robot = ET.parse(assets.ur5_source_urdf()).getroot()
    joints = {j.get("name"): j for j in robot.findall("joint")}
    names = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
    for name, (xyz, rpy, axis) in zip(names, K.JOINT_ORIGINS):
        origin = joints[name].find("origin")
        assert np.allclose([float(v) for v in origin.get("xyz").split()], xyz, atol=1e-12)
        assert np.allclose([float(v) for v in origin.get("rpy").split()], rpy, atol=1e-12)
        assert joints[name].find("axis").get("xyz") == {"y": "0 1 0", "z": "0 0 1"}[axis]
        limit = joints[name].find("limit")
        assert float(limit.get("lower")) <= -math.pi + 1e-9 and float(limit.get("upper")) >= math.pi - 1e-9
    tool0 = joints["wrist_3_link-tool0_fixed_joint"].find("origin")
    assert np.allclose([float(v) for v in tool0.get("xyz").split()], K.TOOL0_ORIGIN[0])
    assert np.allclose([float(v) for v in tool0.get("rpy").split()], K.TOOL0_ORIGIN[1])
    assert K.TOOL0_TO_TCP == pytest.approx(assets.TOOL0_TO_TCP, abs=1e-12)
    assert K.D4 == pytest.approx(0.10915)


def test_fk_matches_pybullet(robot):
    client, body, links = robot
    rng = np.random.default_rng(0)
    for q in rng.uniform(-math.pi, math.pi, (200, 6)):
        p.resetJointStatesMultiDof(body, list(range(6)), [[x] for x in q.tolist()], physicsClientId=client)
        frames = link_frames(q)
        for name, T in (("tcp", K.fk(q)), ("tool0", K.fk_tool0(q))) + tuple(zip(K.LINK_NAMES, frames)):
            state = p.getLinkState(body, links[name], computeForwardKinematics=True, physicsClientId=client)
            R = np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
            assert np.linalg.norm(np.array(state[4]) - T[:3, 3]) < 1e-6, name
            assert _angle(R, T[:3, :3]) < 1e-6, name


def test_fk_batches():
    q = np.random.default_rng(1).uniform(-math.pi, math.pi, (10, 6))
    batch = K.fk(q)
    assert batch.shape == (10, 4, 4)
    assert np.allclose(batch, np.stack([K.fk(x) for x in q]), atol=1e-14)
    assert np.allclose(link_frames(q)[:, -1], batch, atol=1e-12)  # generic chain = closed form


def test_ik_round_trip():
    rng = np.random.default_rng(2)
    for q in rng.uniform(-math.pi, math.pi, (300, 6)):
        T = K.fk(q)
        sols = K.ik(T, q_ref=q)
        assert 1 <= len(sols) <= 8
        assert np.all(sols >= -math.pi) and np.all(sols <= math.pi)
        assert np.abs(K.wrap(sols[0] - q)).max() < 1e-6  # sorted: q itself comes first
        back = K.fk(sols)
        assert np.abs(back[:, :3, 3] - T[:3, 3]).max() < 1e-9
        assert np.abs(back[:, :3, :3] - T[:3, :3]).max() < 1e-9
        dist = np.linalg.norm(sols - q, axis=1)
        assert np.all(np.diff(dist) >= 0)


def test_ik_generic_pose_has_eight_solutions():
    q = np.array([0.4, -1.1, 1.3, -1.6, -1.2, 0.5])
    sols = K.ik(K.fk(q))
    assert len(sols) == 8
    assert len({tuple(np.round(s, 6)) for s in sols}) == 8


def test_ik_singular_and_boundary_poses():
    for q in (
        np.array([0.3, -1.0, 1.2, 0.4, 0.0, 0.7]),  # wrist singularity, q5 = 0
        np.array([0.3, -1.0, 0.0, 0.4, 1.0, 0.7]),  # elbow stretched
    ):
        sols = K.ik(K.fk(q), q_ref=q)
        assert len(sols) >= 1
        assert np.abs(K.wrap(sols[0] - q)).max() < 1e-6
        assert np.abs(K.fk(sols) - K.fk(q)).max() < 1e-9


def test_ik_unreachable_is_empty():
    T = np.eye(4)
    T[:3, 3] = [1.5, 0.0, 0.3]  # beyond the 0.85 m reach + gripper
    assert K.ik(T).shape == (0, 6)
    T[:3, 3] = [0.0, 0.0, 2.0]
    assert K.ik(T).shape == (0, 6)
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.5]  # wrist centre on the shoulder axis, closer than d4
    assert K.ik_tool0(T).shape == (0, 6)


def test_tcp_to_tool0_inverts_the_offset():
    q = np.array([0.1, -0.7, 0.9, -1.0, 0.3, 2.0])
    assert np.allclose(K.tcp_to_tool0(K.fk(q)), K.fk_tool0(q), atol=1e-14)


def _numpy_ik_tool0(T, q_ref=None):
    """The closed form as numpy computed it before it was compiled (dgbench 0.2.0 up to
    158cc71), kept to hold the compiled one to the same bits."""
    T = np.asarray(T, dtype=float)
    R, p = T[:3, :3], T[:3, 3]
    pw = p - K.D6 * R[:, 2]  # wrist_3 origin: on the axes of joints 5 and 6

    # q1: the wrist centre lies in the plane d4 off the shoulder axis: r sin(phi - q1) = d4.
    r = math.hypot(pw[0], pw[1])
    if r < K.D4 * (1 - 1e-12):
        return np.empty((0, 6))
    alpha = math.asin(min(1.0, K.D4 / r))
    # branch 0: phi - alpha, branch 1: phi - pi + alpha
    q1 = math.atan2(pw[1], pw[0]) - alpha + K._SHOULDER * (2 * alpha - math.pi)
    c1, s1 = np.cos(q1), np.sin(q1)

    # Rows of Rz(-q1) @ R: the target seen from the shoulder frame. There tool0's z axis is
    # (-s5 cos(beta), c5, s5 sin(beta)) and the shoulder y axis in tool0 coordinates
    # (the middle row) is (c6 s5, -s6 s5, c5).
    ry0 = c1 * R[1, 0] - s1 * R[0, 0]
    ry1 = c1 * R[1, 1] - s1 * R[0, 1]
    ry2 = c1 * R[1, 2] - s1 * R[0, 2]
    rx2 = c1 * R[0, 2] + s1 * R[1, 2]
    q5 = K._WRIST * np.arccos(np.minimum(np.maximum(ry2, -1.0), 1.0))
    q6 = np.arctan2(-K._WRIST * ry1, K._WRIST * ry0)
    beta = np.arctan2(K._WRIST * R[2, 2], -K._WRIST * rx2)
    s5 = np.sin(q5)
    singular = bool((np.abs(s5) < 1e-9).any())
    if singular:  # q5 = 0 or pi: only beta +- q6 is determined; fix q6
        q6_fixed = 0.0 if q_ref is None else float(np.asarray(q_ref)[5])
        rx0 = c1 * R[0, 0] + s1 * R[1, 0]
        # tool0 x in the shoulder frame: (cos(beta + q6), ., -sin(beta + q6)) at q5 = 0,
        # (-cos(beta - q6), ., sin(beta - q6)) at q5 = pi.
        b = np.where(ry2 > 0, np.arctan2(-R[2, 0], rx0) - q6_fixed, np.arctan2(R[2, 0], -rx0) + q6_fixed)
        at = np.abs(s5) < 1e-9
        q6 = np.where(at, q6_fixed, q6)
        beta = np.where(at, b, beta)

    # Planar 2-link (a2, a3) to wrist_1's origin, in the shoulder frame's x / -z plane.
    px = c1 * pw[0] + s1 * pw[1] - K.D5 * np.sin(beta)
    pz = (K.D1 - pw[2]) + K.D5 * np.cos(beta)
    c3 = (px * px + pz * pz - (K.A2 * K.A2 + K.A3 * K.A3)) / (2 * K.A2 * K.A3)
    ok = np.abs(c3) <= 1.0 + 1e-10
    if not ok.any():
        return np.empty((0, 6))
    q3 = K._ELBOW * np.arccos(np.minimum(np.maximum(c3, -1.0), 1.0))
    q2 = np.arctan2(pz, px) - np.arctan2(K.A3 * np.sin(q3), K.A2 + K.A3 * np.cos(q3))
    q = np.empty((8, 6))
    q[:, 0], q[:, 1], q[:, 2], q[:, 3], q[:, 4], q[:, 5] = q1, q2, q3, beta - math.pi - q2 - q3, q5, q6
    q = K.wrap(q[ok])

    # At the branch boundaries clipping may hide a slightly unreachable pose and branches
    # coincide: check those solutions and drop duplicates.
    if singular or np.abs(np.abs(c3) - 1.0).min() < 1e-6 or r < K.D4 * (1 + 1e-6):
        err = K.fk_tool0(q)
        good = (np.abs(err[:, :3, 3] - p).max(axis=-1) < K._IK_POS_TOL) & (
            np.abs(err[:, :3, :3] - R).max(axis=(-2, -1)) < K._IK_ROT_TOL
        )
        q = K._unique(q[good])
    if q_ref is not None and len(q) > 1:
        d = q - np.asarray(q_ref, dtype=float)
        q = q[np.argsort(np.einsum("ij,ij->i", d, d), kind="stable")]
    return q



def test_compiled_ik_gives_numpys_bits():
    """The compiled IK is the numpy IK bit for bit (rows of episodes depend on it): generic,
    wrist-singular, stretched and unreachable poses, with and without q_ref."""
    rng = np.random.default_rng(11)
    poses = []
    for q in rng.uniform(-math.pi, math.pi, (1500, 6)):
        poses.append((K.fk_tool0(q), q))
        for j, v in ((4, 0.0), (4, math.pi), (2, 0.0)):  # q5 = 0 or pi, the elbow stretched
            s = q.copy()
            s[j] = v
            poses.append((K.fk_tool0(s), s))
    for _ in range(500):  # anywhere, mostly unreachable
        T = K.fk_tool0(rng.uniform(-math.pi, math.pi, 6))
        T[:3, 3] = rng.uniform(-1.2, 1.2, 3)
        poses.append((T, None))
    found = 0
    for T, q_ref in poses:
        for ref in (q_ref, None):
            want, got = _numpy_ik_tool0(T, ref), K.ik_tool0(T, ref)
            assert got.shape == want.shape and got.tobytes() == want.tobytes()
            found += len(got) > 0
    assert found > 6000  # the poses were mostly reachable: the comparison saw solutions
