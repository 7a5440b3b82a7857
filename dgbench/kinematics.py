"""UR5 forward and closed-form inverse kinematics in the frames of the generated URDF.

numpy and numba (the chain and the closed-form IK): planners and agents' tools use it without a
simulator. Poses are in the URDF's frames (example-robot-data ``ur5_joint_limited_robot.urdf``), which are not
the textbook DH frames: ``base_link`` (the world at the robot's base, z up; at q = 0 the
arm stretches horizontally along +x) is the UR controller's / DH base frame turned by pi
about z, and the joint zeros differ from the DH ones by the URDF's fixed rotations
(:data:`JOINT_ORIGINS`). ``tool0`` is the flange as on the UR controller, z out of the
flange. ``tcp`` is the grasp centre of the Robotiq 2F-85, ``TOOL0_TO_TCP`` further along
tool0's z with the same orientation (x = finger closing axis, y = along the pads,
z = approach). All poses are 4x4 homogeneous matrices in ``base_link``.

Joint angles are in [-pi, pi], the URDF limits of all six joints.

The arm's forward kinematics is :func:`chain` (all frames, in the base frame turned by q1),
the one the IK's check, the episode and the collision kernel use; :func:`fk_tool0` and
:func:`fk` read it. It takes pi/2 as pi / 2, where the URDF writes 1.57079632679 (PyBullet's
chain): 5e-12 rad, under 2e-11 m. The URDF's own chain (its joint origins composed as
matrices) is the tests' reference (tests/kinematics_reference.py).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Joint origins (xyz, rpy) and axes of the six revolute joints, copied from the URDF
# (tests check them against the file). Naming as the textbook: d1 = shoulder height,
# a2 = upper arm, a3 = forearm, d4 = net lateral offset, d5, d6 = wrist lengths.
D1 = 0.089159
SHOULDER_OFFSET = 0.13585
A2 = 0.425
ELBOW_OFFSET = 0.1197
A3 = 0.39225
WRIST_1_OFFSET = 0.093  # wrist_1 -> wrist_2 along y; d4 = 0.13585 - 0.1197 + 0.093
D4 = SHOULDER_OFFSET - ELBOW_OFFSET + WRIST_1_OFFSET  # 0.10915
D5 = 0.09465
D6 = 0.0823
_HALF_PI = 1.57079632679  # the URDF's spelling of pi/2 (differs from pi/2 by 5e-12)

JOINT_ORIGINS = (  # (xyz, rpy, axis) per joint, parent link frame
    ((0.0, 0.0, D1), (0.0, 0.0, 0.0), "z"),
    ((0.0, SHOULDER_OFFSET, 0.0), (0.0, _HALF_PI, 0.0), "y"),
    ((0.0, -ELBOW_OFFSET, A2), (0.0, 0.0, 0.0), "y"),
    ((0.0, 0.0, A3), (0.0, _HALF_PI, 0.0), "y"),
    ((0.0, WRIST_1_OFFSET, 0.0), (0.0, 0.0, 0.0), "z"),
    ((0.0, 0.0, D5), (0.0, 0.0, 0.0), "y"),
)
TOOL0_ORIGIN = ((0.0, D6, 0.0), (-_HALF_PI, 0.0, 0.0))  # wrist_3_link -> tool0

# tool0 -> tcp along z: Robotiq coupling (0.0139 m) + tcp offset from the gripper base
# (0.1374 m); equals dgbench.sim.assets.TOOL0_TO_TCP (checked by the tests).
TOOL0_TO_TCP = 0.1513

LINK_NAMES = ("shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link", "tool0", "tcp")
JOINT_LOWER = np.full(6, -math.pi)
JOINT_UPPER = np.full(6, math.pi)
JOINT_LOWER.setflags(write=False)
JOINT_UPPER.setflags(write=False)

# Residual above which an IK candidate is rejected (numerical trouble at singularities).
_IK_POS_TOL = 1e-7
_IK_ROT_TOL = 1e-6


def _rpy_matrix(xyz, rpy) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    T = np.eye(4)
    T[:3, :3] = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    T[:3, 3] = xyz
    return T


_TCP = np.eye(4)  # tool0 -> tcp
_TCP[2, 3] = TOOL0_TO_TCP
_TCP.setflags(write=False)


HALF_PI = math.pi / 2  # the chain's; the URDF writes 1.57079632679 (_HALF_PI), 5e-12 less
#: The frames :func:`chain` computes, in its order.
FRAMES = ("base_link", *LINK_NAMES[:6], "tool0")


@njit(cache=True, nogil=True)
def chain(q, F):
    """The arm's forward kinematics, the one every part uses: fills F (25, 4) with the 3x4
    poses of :data:`FRAMES` in S, the base frame turned by q1 about z (rows 3f..3f+2 for
    frame f), then the row (0, 0, 0, 1).

    Closed form: in S joints 2-4 turn about y in one plane, so the upper arm, forearm and
    wrist_1 are turned by Ry(pi/2 + q2), Ry(pi/2 + q2 + q3) and Ry(beta), beta = pi + q2 + q3
    + q4; wrist_2 by Ry(beta) Rz(q5), wrist_3 by that Ry(q6), and tool0 by that Rx(-pi/2).
    """
    q2, q5, q6 = q[1], q[4], q[5]
    q23 = q2 + q[2]
    beta = q23 + q[3] + math.pi
    c1, s1 = math.cos(q[0]), math.sin(q[0])
    c2, s2 = math.cos(q2), math.sin(q2)
    c23, s23 = math.cos(q23), math.sin(q23)
    cb, sb = math.cos(beta), math.sin(beta)
    c5, s5, c6, s6 = math.cos(q5), math.sin(q5), math.cos(q6), math.sin(q6)
    c5c6, c5s6 = c5 * c6, c5 * s6
    y3 = SHOULDER_OFFSET - ELBOW_OFFSET  # the forearm's and wrist_1's y in S
    x3, z3 = A2 * c2, D1 - A2 * s2  # the forearm's origin
    x4, z4 = x3 + A3 * c23, z3 - A3 * s23  # wrist_1's
    x6, z6 = x4 + D5 * sb, z4 + D5 * cb  # wrist_2's and wrist_3's
    # tool0's axes (x, y, z) and origin
    xs0, xs1, xs2 = cb * c5c6 - sb * s6, s5 * c6, -sb * c5c6 - cb * s6
    ys0, ys1, ys2 = -cb * c5s6 - sb * c6, -s5 * s6, sb * c5s6 - cb * c6
    zs0, zs1, zs2 = -cb * s5, c5, sb * s5
    px, py, pz = x6 + D6 * zs0, D4 + D6 * c5, z6 + D6 * zs2
    v = (
        c1, s1, 0.0, 0.0, -s1, c1, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0,  # base_link
        1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, D1,  # shoulder_link
        -s2, 0.0, c2, 0.0, 0.0, 1.0, 0.0, SHOULDER_OFFSET, -c2, 0.0, -s2, D1,  # upper_arm_link
        -s23, 0.0, c23, x3, 0.0, 1.0, 0.0, y3, -c23, 0.0, -s23, z3,  # forearm_link
        cb, 0.0, sb, x4, 0.0, 1.0, 0.0, y3, -sb, 0.0, cb, z4,  # wrist_1_link
        cb * c5, -cb * s5, sb, x4, s5, c5, 0.0, D4, -sb * c5, sb * s5, cb, z4,  # wrist_2_link
        xs0, zs0, -ys0, x6, xs1, zs1, -ys1, D4, xs2, zs2, -ys2, z6,  # wrist_3_link: tool0 = it Rx(-pi/2)
        xs0, ys0, zs0, px, xs1, ys1, zs1, py, xs2, ys2, zs2, pz,  # tool0
        0.0, 0.0, 0.0, 1.0,
    )  # fmt: skip
    for i in range(100):
        F[i // 4, i % 4] = v[i]


@njit(cache=True, nogil=True)
def _tool0_rows(q, out):
    """tool0's pose in the base frame for each row of q (n, 6), into out (n, 4, 4): :func:`chain`'s, turned by q1."""
    F = np.empty((25, 4))
    for r in range(q.shape[0]):
        chain(q[r], F)
        c1, s1 = math.cos(q[r, 0]), math.sin(q[r, 0])
        for j in range(4):
            a, b = F[21, j], F[22, j]
            out[r, 0, j] = c1 * a - s1 * b
            out[r, 1, j] = s1 * a + c1 * b
            out[r, 2, j] = F[23, j]
            out[r, 3, j] = 0.0
        out[r, 3, 3] = 1.0


def fk_tool0(q) -> np.ndarray:
    """Pose of ``tool0`` in the base frame: (4, 4), or (..., 4, 4) for batched q (:func:`chain`)."""
    q = np.asarray(q, dtype=float)
    rows = np.ascontiguousarray(q.reshape(-1, 6))
    out = np.empty((len(rows), 4, 4))
    _tool0_rows(rows, out)
    return out.reshape(q.shape[:-1] + (4, 4))


def fk(q) -> np.ndarray:
    """Pose of the ``tcp`` in the base frame: (4, 4), or (..., 4, 4) for batched q."""
    return fk_tool0(q) @ _TCP


def tcp_to_tool0(T_tcp: np.ndarray) -> np.ndarray:
    """tool0 pose that puts the tcp at ``T_tcp``."""
    T = np.array(T_tcp, dtype=float)
    T[..., :3, 3] -= TOOL0_TO_TCP * T[..., :3, 2]
    return T


def wrap(q) -> np.ndarray:
    """Angles wrapped into [-pi, pi)."""
    return (np.asarray(q) + math.pi) % (2 * math.pi) - math.pi


def ik(T, q_ref=None) -> np.ndarray:
    """All joint solutions (k, 6), k <= 8, that put the ``tcp`` at pose ``T`` (4x4).

    Closed form: shoulder left/right, wrist up/down, elbow up/down. Solutions lie in the
    joint limits [-pi, pi]; if ``q_ref`` is given they are sorted by joint-space distance to
    it (the wrap-aware distance is not used: the joints cannot turn past +-pi). Unreachable
    poses give an empty (0, 6) array. At a wrist singularity (q5 = 0 or pi) q6 is taken
    from ``q_ref`` (or 0) and the remaining redundancy goes to q4.
    """
    return ik_tool0(tcp_to_tool0(T), q_ref)


# Branch patterns of the 8 solutions: shoulder (q1), wrist (sign of q5), elbow (sign of q3).
_SHOULDER = np.repeat([0.0, 1.0], 4)
_WRIST = np.tile(np.repeat([1.0, -1.0], 2), 2)
_ELBOW = np.tile([1.0, -1.0], 4)
for _a in (_SHOULDER, _WRIST, _ELBOW):
    _a.setflags(write=False)
del _a


def ik_tool0(T, q_ref=None) -> np.ndarray:
    """Like :func:`ik` for a ``tool0`` pose."""
    T = np.asarray(T, dtype=float)
    R, p = T[:3, :3], T[:3, 3]
    pw = p - D6 * R[:, 2]  # wrist_3 origin: on the axes of joints 5 and 6

    # q1: the wrist centre lies in the plane d4 off the shoulder axis: r sin(phi - q1) = d4.
    r = math.hypot(pw[0], pw[1])
    if r < D4 * (1 - 1e-12):
        return np.empty((0, 6))
    alpha = math.asin(min(1.0, D4 / r))
    # branch 0: phi - alpha, branch 1: phi - pi + alpha
    w, singular = _ik_wrist(R, math.atan2(pw[1], pw[0]) - alpha, 2 * alpha - math.pi, _SHOULDER, _WRIST)
    q1, c1, s1, ry2, q5, q6, beta, s5 = w[0], w[1], w[2], w[3], w[4], w[5], w[6], w[7]
    if singular:  # q5 = 0 or pi: only beta +- q6 is determined; fix q6
        q6_fixed = 0.0 if q_ref is None else float(np.asarray(q_ref)[5])
        rx0 = c1 * R[0, 0] + s1 * R[1, 0]
        # tool0 x in the shoulder frame: (cos(beta + q6), ., -sin(beta + q6)) at q5 = 0,
        # (-cos(beta - q6), ., sin(beta - q6)) at q5 = pi.
        b = np.where(ry2 > 0, np.arctan2(-R[2, 0], rx0) - q6_fixed, np.arctan2(R[2, 0], -rx0) + q6_fixed)
        at = np.abs(s5) < 1e-9
        q6 = np.where(at, q6_fixed, q6)
        beta = np.where(at, b, beta)

    q, ok, at_boundary = _ik_arm(c1, s1, pw, beta, q1, q5, q6, _ELBOW)
    if not ok.any():
        return np.empty((0, 6))
    q = q[ok]

    # At the branch boundaries clipping may hide a slightly unreachable pose and branches
    # coincide: check those solutions and drop duplicates.
    if singular or at_boundary or r < D4 * (1 + 1e-6):
        err = fk_tool0(q)
        good = (np.abs(err[:, :3, 3] - p).max(axis=-1) < _IK_POS_TOL) & (
            np.abs(err[:, :3, :3] - R).max(axis=(-2, -1)) < _IK_ROT_TOL
        )
        q = _unique(q[good])
    if q_ref is not None and len(q) > 1:
        d = q - np.asarray(q_ref, dtype=float)
        q = q[np.argsort(np.einsum("ij,ij->i", d, d), kind="stable")]
    return q


# The closed form's two stages for the 8 branches, compiled (the numpy version made some 40
# small array operations, about 90 us a solve): numpy's own operations in its order, with
# the same libm functions (numba's math.* and numpy's agree on every float64 tried), so the
# same bits; tests/test_kinematics.py compares them with the numpy version on random poses.


@njit(cache=True, nogil=True)
def _clip1(x):
    return -1.0 if x < -1.0 else (1.0 if x > 1.0 else x)  # NaN stays NaN, as np.minimum(np.maximum(x, -1), 1)


@njit(cache=True, nogil=True)
def _ik_wrist(R, q1_base, q1_step, shoulder, wrist):
    """(8, 8): rows q1, cos q1, sin q1, ry2, q5, q6, beta, sin q5 per branch, and whether
    a branch is at the wrist singularity (|sin q5| < 1e-9). Rows of
    Rz(-q1) @ R: the target seen from the shoulder frame. There tool0's z axis is
    (-s5 cos(beta), c5, s5 sin(beta)) and the shoulder y axis in tool0 coordinates (the
    middle row) is (c6 s5, -s6 s5, c5)."""
    out = np.empty((8, 8))
    singular = False
    for i in range(8):
        q1 = q1_base + shoulder[i] * q1_step
        c1, s1 = math.cos(q1), math.sin(q1)
        ry0 = c1 * R[1, 0] - s1 * R[0, 0]
        ry1 = c1 * R[1, 1] - s1 * R[0, 1]
        ry2 = c1 * R[1, 2] - s1 * R[0, 2]
        rx2 = c1 * R[0, 2] + s1 * R[1, 2]
        w = wrist[i]
        q5 = w * math.acos(_clip1(ry2))
        out[0, i], out[1, i], out[2, i], out[3, i] = q1, c1, s1, ry2
        out[4, i] = q5
        out[5, i] = math.atan2(-w * ry1, w * ry0)
        out[6, i] = math.atan2(w * R[2, 2], -w * rx2)
        out[7, i] = math.sin(q5)
        singular = singular or abs(out[7, i]) < 1e-9
    return out, singular


@njit(cache=True, nogil=True)
def _ik_arm(c1, s1, pw, beta, q1, q5, q6, elbow):
    """The planar 2-link (a2, a3) to wrist_1's origin, in the shoulder frame's x / -z plane:
    (8, 6) joint angles (wrapped), whether each branch reaches (|c3| <= 1 + 1e-10), and
    whether the closest |c3| is within 1e-6 of 1 (numpy's min: NaN if any is NaN)."""
    q = np.empty((8, 6))
    ok = np.empty(8, dtype=np.bool_)
    closest = math.inf
    for i in range(8):
        px = c1[i] * pw[0] + s1[i] * pw[1] - D5 * math.sin(beta[i])
        pz = (D1 - pw[2]) + D5 * math.cos(beta[i])
        c3 = (px * px + pz * pz - (A2 * A2 + A3 * A3)) / (2 * A2 * A3)
        q3 = elbow[i] * math.acos(_clip1(c3))
        q2 = math.atan2(pz, px) - math.atan2(A3 * math.sin(q3), A2 + A3 * math.cos(q3))
        q[i, 0], q[i, 1], q[i, 2] = _wrap1(q1[i]), _wrap1(q2), _wrap1(q3)
        q[i, 3], q[i, 4], q[i, 5] = _wrap1(beta[i] - math.pi - q2 - q3), _wrap1(q5[i]), _wrap1(q6[i])
        ok[i] = abs(c3) <= 1.0 + 1e-10
        gap = abs(abs(c3) - 1.0)
        closest = gap if (gap != gap or gap < closest) and closest == closest else closest
    return q, ok, closest < 1e-6


@njit(cache=True, nogil=True)
def _wrap1(x):
    """:func:`wrap` of one angle, as numpy's remainder computes it (fmod, then the sign of
    the divisor)."""
    m = np.fmod(x + math.pi, 2 * math.pi)  # exact, as C fmod
    if m != 0.0:
        if m < 0.0:
            m += 2 * math.pi
    else:
        m = 0.0
    return m - math.pi


def _unique(q: np.ndarray) -> np.ndarray:
    """Drop duplicate solutions (branches coincide at the workspace boundary)."""
    if len(q) < 2:
        return q
    d = np.abs(wrap(q[:, None, :] - q[None, :, :])).max(axis=-1)
    keep = ~np.any(np.triu(d < 1e-9, k=1), axis=0)
    return q[keep]
