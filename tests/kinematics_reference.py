"""The UR5's forward kinematics as the URDF writes it: the joint origins composed as matrices.

The reference that both closed forms are held to (`kinematics.fk_tool0`, paired with the IK, and
the collision kernel's `sphere_kernel.frame_stack`), and that is held to PyBullet's link poses
(test_kinematics). Production uses the closed forms only.
"""

from __future__ import annotations

import numpy as np

from dgbench.kinematics import JOINT_ORIGINS, TOOL0_ORIGIN, TOOL0_TO_TCP, _rpy_matrix


def _constants() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    origins = np.stack([_rpy_matrix(xyz, rpy) for xyz, rpy, _ in JOINT_ORIGINS])
    tool0 = _rpy_matrix(*TOOL0_ORIGIN)
    tcp = np.eye(4)
    tcp[2, 3] = TOOL0_TO_TCP
    for a in (origins, tool0, tcp):
        a.setflags(write=False)
    return origins, tool0, tcp


_ORIGINS, _TOOL0, _TCP = _constants()
_AXIS_IS_Z = np.array([axis == "z" for _, _, axis in JOINT_ORIGINS])


def _joint_rotations(q: np.ndarray) -> np.ndarray:
    """(..., 6, 4, 4) rotations about each joint's axis."""
    c, s = np.cos(q), np.sin(q)
    R = np.zeros(q.shape + (4, 4))
    R[..., 3, 3] = 1.0
    z = _AXIS_IS_Z
    # about z: [[c,-s,0],[s,c,0],[0,0,1]]; about y: [[c,0,s],[0,1,0],[-s,0,c]]
    R[..., 0, 0] = c
    R[..., z, 1, 1] = c[..., z]
    R[..., z, 0, 1] = -s[..., z]
    R[..., z, 1, 0] = s[..., z]
    R[..., z, 2, 2] = 1.0
    y = ~z
    R[..., y, 2, 2] = c[..., y]
    R[..., y, 0, 2] = s[..., y]
    R[..., y, 2, 0] = -s[..., y]
    R[..., y, 1, 1] = 1.0
    return R


def link_frames(q) -> np.ndarray:
    """World poses of the links in `kinematics.LINK_NAMES`: (..., 8, 4, 4) for q of shape (..., 6)."""
    q = np.asarray(q, dtype=float)
    local = _ORIGINS @ _joint_rotations(q)  # (..., 6, 4, 4) parent -> child per joint
    frames = np.empty(q.shape[:-1] + (8, 4, 4))
    T = local[..., 0, :, :]
    frames[..., 0, :, :] = T
    for i in range(1, 6):
        T = T @ local[..., i, :, :]
        frames[..., i, :, :] = T
    frames[..., 6, :, :] = T @ _TOOL0
    frames[..., 7, :, :] = frames[..., 6, :, :] @ _TCP
    return frames


