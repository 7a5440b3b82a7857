"""The Robotiq 2F-85 linkage in PyBullet, driven like the real gripper by one actuator.

The real 2F-85 is one motor and two four-bar linkages per finger. A URDF cannot express the
closed loops, so the airo URDF declares five ``mimic`` joints; PyBullet ignores ``mimic``.
Here each mimic joint is tied to ``finger_joint`` by a JOINT_GEAR constraint (as in
PyBullet's own Robotiq examples) and its motor is disabled, so that driving
``finger_joint`` alone moves the whole linkage, and the inner finger joints (multiplier -1)
keep the pads parallel. ``finger_joint`` = 0 is fully open (86 mm between the pads),
0.8 is closed.

The linkage links weigh grams, so the gears are soft under large pad forces: measured with
a 50 mm box squeezed at 60 N, PyBullet's defaults (240 Hz, 50 solver iterations) let the
linkage deviate by up to 0.11 rad from the mimic relation and the pads tilt; at 1 kHz, or
240 Hz with 200 solver iterations, the deviation is below 0.01 rad and the pads hold 60 N
each. Worlds that grasp should use one of those settings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

MAX_OPENING = 0.085  # m, stroke of the 2F-85 (datasheet); the model opens to 86 mm
CLOSED_ANGLE = 0.8  # rad of finger_joint at the closed stop (URDF upper limit)
PAD_THICKNESS = 0.00635  # m, thickness of the pad boxes along the closing axis

# Datasheet: grip force 20..235 N, closing speed 20..150 mm/s per finger.
MIN_FORCE = 20.0
MAX_FORCE = 235.0
DEFAULT_FORCE = 60.0
# finger_joint speed: at 1.5 rad/s the full stroke takes 0.53 s, the pads approaching each
# other at ~160 mm/s (~80 mm/s each, inside the datasheet range).
FINGER_SPEED = 1.5
# Effective lever of the finger linkage: pad force = finger_joint torque / (2 * LEVER),
# two pads sharing one actuator; LEVER is the outer knuckle's length from its pivot to the
# inner finger joint (|(0, 0.0315 + 0.0061, -0.0041 + 0.0471)| = 0.057 m in the URDF).
LEVER = 0.057
# Open command: the same motor driven back to 0 with its full torque.
_OPEN_TORQUE = 2 * LEVER * MAX_FORCE
# Gear constraints must dominate the motor; erp = 1 removes drift in one step.
_GEAR_MAX_FORCE = 10_000.0

# mimic joint -> multiplier, from the airo URDF (mimic of finger_joint, offset 0).
MIMIC = (
    ("left_inner_knuckle_joint", 1.0),
    ("left_inner_finger_joint", -1.0),
    ("right_outer_knuckle_joint", 1.0),
    ("right_inner_knuckle_joint", 1.0),
    ("right_inner_finger_joint", -1.0),
)
_PAD_LINKS = ("robotiq_left_inner_finger_pad", "robotiq_right_inner_finger_pad")
_GRIPPER_LINK_PREFIX = "robotiq_"


@dataclass(frozen=True)
class GripperJoints:
    """Joint and link indices of the gripper inside its body."""

    finger: int
    mimic: dict[int, float]  # joint index -> multiplier
    pads: tuple[int, int]  # left, right
    links: tuple[int, ...]  # every link of the gripper (coupling, base, fingers, pads, tcp)
    tcp: int
    left: tuple[int, ...] = ()  # links of the left finger (outer and inner knuckle, fingers, pad)
    right: tuple[int, ...] = ()


def find_gripper_joints(client: int, body: int) -> GripperJoints:
    """Look up the Robotiq joints and links by name (they may sit inside a robot)."""
    joints: dict[str, int] = {}
    links: dict[str, int] = {}
    for j in range(p.getNumJoints(body, physicsClientId=client)):
        info = p.getJointInfo(body, j, physicsClientId=client)
        joints[info[1].decode()] = j
        links[info[12].decode()] = j
    base_name = p.getBodyInfo(body, physicsClientId=client)[0].decode()
    if base_name.startswith(_GRIPPER_LINK_PREFIX):
        links[base_name] = -1  # standalone gripper: the coupling is PyBullet's base
    missing = [n for n in ("finger_joint", *(name for name, _ in MIMIC)) if n not in joints]
    if missing or "tcp" not in links:
        raise ValueError(f"body {body} is not a generated Robotiq 2F-85 (missing {missing or 'tcp'})")
    return GripperJoints(
        finger=joints["finger_joint"],
        mimic={joints[name]: m for name, m in MIMIC},
        pads=(links[_PAD_LINKS[0]], links[_PAD_LINKS[1]]),
        links=tuple(sorted(i for n, i in links.items() if n.startswith(_GRIPPER_LINK_PREFIX) or n == "tcp")),
        tcp=links["tcp"],
        left=tuple(sorted(i for n, i in links.items() if n.startswith(_GRIPPER_LINK_PREFIX + "left_"))),
        right=tuple(sorted(i for n, i in links.items() if n.startswith(_GRIPPER_LINK_PREFIX + "right_"))),
    )


class Gripper:
    """One Robotiq 2F-85 in a body: the standalone gripper or the robot that carries it."""

    def __init__(self, client: int, body: int) -> None:
        self.client = client
        self.body = body
        self.joints = find_gripper_joints(client, body)
        self._constraints: list[int] = []
        j = self.joints
        for joint in j.mimic:  # free the mimic joints of PyBullet's default velocity motors
            p.setJointMotorControl2(body, joint, p.VELOCITY_CONTROL, force=0.0, physicsClientId=client)
        for joint, multiplier in j.mimic.items():
            c = p.createConstraint(
                body, j.finger, body, joint, p.JOINT_GEAR, [1, 0, 0], [0, 0, 0], [0, 0, 0], physicsClientId=client
            )
            # The gear enforces q_finger + ratio * q_mimic = 0, i.e. q_mimic = multiplier * q_finger.
            p.changeConstraint(c, gearRatio=-multiplier, maxForce=_GEAR_MAX_FORCE, erp=1.0, physicsClientId=client)
            self._constraints.append(c)
        self.reset_open()

    @property
    def pad_links(self) -> tuple[int, int]:
        """Left and right pad link indices, for contact queries."""
        return self.joints.pads

    @property
    def finger_links(self) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """The links of the left and of the right finger (knuckles, finger, pad), for telling
        which side touches an object."""
        return self.joints.left, self.joints.right

    @property
    def link_ids(self) -> tuple[int, ...]:
        """All gripper links (-1 is the base of a standalone gripper)."""
        return self.joints.links

    @property
    def tcp_link(self) -> int:
        return self.joints.tcp

    def finger_angle(self) -> float:
        return p.getJointState(self.body, self.joints.finger, physicsClientId=self.client)[0]

    def reset_open(self) -> None:
        """Open instantly (no dynamics): for collision checks and episode starts."""
        self.reset_angle(0.0)
        self.open()

    def reset_angle(self, angle: float) -> None:
        """Put the whole linkage at finger_joint = angle instantly, velocities zero."""
        j = self.joints
        p.resetJointState(self.body, j.finger, angle, 0.0, physicsClientId=self.client)
        for joint, multiplier in j.mimic.items():
            p.resetJointState(self.body, joint, multiplier * angle, 0.0, physicsClientId=self.client)

    def open(self) -> None:
        """Command the fingers to open (takes effect as the simulation steps)."""
        self._drive(0.0, _OPEN_TORQUE)

    def close(self, force: float = DEFAULT_FORCE) -> None:
        """Command the fingers to close, squeezing with up to ``force`` N per pad.

        Position control towards the closed stop at the datasheet's speed; the motor torque
        is capped so that the pads press an object with ``force`` (20..235 N on the 2F-85).
        """
        if not MIN_FORCE <= force <= MAX_FORCE:
            raise ValueError(f"grip force {force} N outside the 2F-85's {MIN_FORCE}..{MAX_FORCE} N")
        self._drive(CLOSED_ANGLE, 2 * LEVER * force)

    def opening_width(self) -> float:
        """Approximate distance between the pads' contact faces, in metres."""
        left, right = p.getLinkStates(self.body, list(self.joints.pads), physicsClientId=self.client)
        return max(0.0, float(np.linalg.norm(np.subtract(left[4], right[4]))) - PAD_THICKNESS)

    def _drive(self, target: float, torque: float) -> None:
        p.setJointMotorControl2(
            self.body,
            self.joints.finger,
            p.POSITION_CONTROL,
            targetPosition=target,
            force=torque,
            maxVelocity=FINGER_SPEED,
            physicsClientId=self.client,
        )


# Face-to-face pad distance (m) of the PyBullet model at finger_joint = 0, 0.1, ..., 0.8,
# measured by resetting the linkage and reading the pad frames (see assets.TCP_OFFSET).
_WIDTH_TABLE = (0.08601, 0.07705, 0.06743, 0.05724, 0.04659, 0.03558, 0.02432, 0.01292, 0.00151)
_ANGLE_TABLE = tuple(CLOSED_ANGLE * i / (len(_WIDTH_TABLE) - 1) for i in range(len(_WIDTH_TABLE)))


def angle_for_width(width: float) -> float:
    """finger_joint angle that puts the pads ``width`` m apart (clipped to the stroke)."""
    return float(np.interp(width, _WIDTH_TABLE[::-1], _ANGLE_TABLE[::-1]))


def width_for_angle(angle: float) -> float:
    """Pad distance in m at a finger_joint angle."""
    return float(np.interp(angle, _ANGLE_TABLE, _WIDTH_TABLE))


__all__ = [
    "CLOSED_ANGLE",
    "DEFAULT_FORCE",
    "MAX_OPENING",
    "Gripper",
    "GripperJoints",
    "angle_for_width",
    "width_for_angle",
    "find_gripper_joints",
]
