"""What an agent sees: the paper's state for the last 5 iterations, named and as one array.

Units are metres, radians and seconds; poses are ``(x, y, z, qx, qy, qz, qw)`` in the world
frame; quaternions are xyzw. One iteration is an :class:`IterationState`; an
:class:`Observation` stacks the last ``HISTORY = 5`` of them, oldest first. At the start of
an episode the missing older iterations are padding: all-zero rows whose ``valid`` is 0.

Layout of one iteration's row (``IterationState.to_array()``, ``OBS_LAYOUT``), ``OBS_DIM = 113``
values; ``Observation.stacked()`` has shape ``(5, 113)`` (row 4 is the current iteration) and
``Observation.flat()`` is that, row-major, shape ``(565,)``, float32. The layout is part of the
benchmark version: fields are only ever appended, never moved.

| columns | field | size | meaning |
|---|---|---|---|
| 0:6 | joints | 6 | arm joint angles (rad) |
| 6:13 | ee_pose | 7 | end-effector (gripper TCP) pose |
| 13:16 | target_velocity | 3 | target velocity (m/s), from past estimated poses |
| 16:17 | target_distance | 1 | estimated target position to end-effector position (m) |
| 17:24 | target_pose | 7 | latest estimated (noisy) target pose |
| 24:27 | target_bbox | 3 | target bounding-box dimensions in its own frame (m) |
| 27:34 | predicted_pose | 7 | pose predicted in the previous iteration (at prev_look_ahead); target_pose at the first |
| 34:35 | predicted_distance | 1 | predicted position to end-effector position (m) |
| 35:85 | obstacles | 5 x 10 | 5 perceived obstacles nearest the end-effector, nearest first; per row position 3, quaternion 4, bbox 3; noisy; zero rows when fewer |
| 85:90 | obstacle_mask | 5 | 1 for a real obstacle row, 0 for an empty one |
| 90:91 | prev_look_ahead | 1 | look-ahead used in the previous iteration (s) |
| 91:92 | prev_time_budget | 1 | time budget used in the previous iteration (s) |
| 92:93 | prev_plan_success | 1 | 1 if its motion plan succeeded |
| 93:94 | prev_plan_time | 1 | time its motion planning took (s) |
| 94:95 | prev_grasp_success | 1 | 1 if its grasp planning found a grasp with an IK |
| 95:102 | prev_grasp_pose | 7 | the planned grasp (TCP pose); zeros if none |
| 102:103 | prev_grasp_time | 1 | time its grasp planning took (s) |
| 103:109 | prev_grasp_ik | 6 | IK configuration of the planned grasp (rad); zeros if none |
| 109:110 | prev_ik_distance | 1 | joint-space distance from the arm configuration to that IK (rad) |
| 110:111 | time | 1 | simulated seconds since the episode start |
| 111:112 | iteration | 1 | iteration index, 0 at the first |
| 112:113 | valid | 1 | 1 for a real iteration, 0 for padding |

All ``prev_*`` fields are zeros in the first iteration. Booleans are 0/1.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from .tools import NullTools, Tools

HISTORY = 5
MAX_OBSTACLES = 5
OBSTACLE_DIM = 10  # position 3 + quaternion 4 + bounding box 3

# (field, shape, kind) in layout order; kind: "vec" float array, "mask" bool array, or a scalar type.
_FIELDS: tuple[tuple[str, tuple[int, ...], str], ...] = (
    ("joints", (6,), "vec"),
    ("ee_pose", (7,), "vec"),
    ("target_velocity", (3,), "vec"),
    ("target_distance", (), "float"),
    ("target_pose", (7,), "vec"),
    ("target_bbox", (3,), "vec"),
    ("predicted_pose", (7,), "vec"),
    ("predicted_distance", (), "float"),
    ("obstacles", (MAX_OBSTACLES, OBSTACLE_DIM), "vec"),
    ("obstacle_mask", (MAX_OBSTACLES,), "mask"),
    ("prev_look_ahead", (), "float"),
    ("prev_time_budget", (), "float"),
    ("prev_plan_success", (), "bool"),
    ("prev_plan_time", (), "float"),
    ("prev_grasp_success", (), "bool"),
    ("prev_grasp_pose", (7,), "vec"),
    ("prev_grasp_time", (), "float"),
    ("prev_grasp_ik", (6,), "vec"),
    ("prev_ik_distance", (), "float"),
    ("time", (), "float"),
    ("iteration", (), "int"),
)


def _layout() -> tuple[tuple[str, slice], ...]:
    out, start = [], 0
    for name, shape, _ in _FIELDS + (("valid", (), "bool"),):
        size = int(np.prod(shape, dtype=int))
        out.append((name, slice(start, start + size)))
        start += size
    return tuple(out)


OBS_LAYOUT: tuple[tuple[str, slice], ...] = _layout()  # one iteration's row: (field, columns)
OBS_DIM: int = OBS_LAYOUT[-1][1].stop  # 113
OBS_SHAPE: tuple[int, int] = (HISTORY, OBS_DIM)
FLAT_DIM: int = HISTORY * OBS_DIM  # 565
_SLICES = MappingProxyType(dict(OBS_LAYOUT))


def pad_obstacles(rows) -> tuple[np.ndarray, np.ndarray]:
    """``(k, 10)`` obstacle rows, nearest first, k <= 5 -> the ``(5, 10)`` block and its ``(5,)`` mask."""
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, OBSTACLE_DIM)
    if len(rows) > MAX_OBSTACLES:
        raise ValueError(f"pad_obstacles: at most {MAX_OBSTACLES} rows, got {len(rows)}")
    block = np.zeros((MAX_OBSTACLES, OBSTACLE_DIM))
    block[: len(rows)] = rows
    return block, np.arange(MAX_OBSTACLES) < len(rows)


@dataclass(frozen=True, eq=False)
class IterationState:
    """One iteration's state (see the module's table); arrays are stored read-only."""

    joints: np.ndarray
    ee_pose: np.ndarray
    target_velocity: np.ndarray
    target_distance: float
    target_pose: np.ndarray
    target_bbox: np.ndarray
    predicted_pose: np.ndarray
    predicted_distance: float
    obstacles: np.ndarray
    obstacle_mask: np.ndarray
    prev_look_ahead: float
    prev_time_budget: float
    prev_plan_success: bool
    prev_plan_time: float
    prev_grasp_success: bool
    prev_grasp_pose: np.ndarray
    prev_grasp_time: float
    prev_grasp_ik: np.ndarray
    prev_ik_distance: float
    time: float
    iteration: int

    def __post_init__(self) -> None:
        for name, shape, kind in _FIELDS:
            value = getattr(self, name)
            if kind in ("vec", "mask"):
                a = np.array(value, dtype=bool if kind == "mask" else np.float64)
                if a.shape != shape:
                    raise ValueError(f"IterationState.{name}: expected shape {shape}, got {a.shape}")
                a.setflags(write=False)
                value = a
            else:
                if np.ndim(value) != 0:
                    raise ValueError(f"IterationState.{name}: expected a scalar, got shape {np.shape(value)}")
                value = {"float": float, "bool": bool, "int": int}[kind](value)
            object.__setattr__(self, name, value)

    def to_array(self) -> np.ndarray:
        """This iteration's ``(OBS_DIM,)`` float32 row, ``valid`` = 1."""
        row = np.zeros(OBS_DIM, dtype=np.float32)
        for name, _, _ in _FIELDS:
            row[_SLICES[name]] = np.ravel(getattr(self, name))
        row[_SLICES["valid"]] = 1.0
        return row

    @classmethod
    def from_array(cls, row) -> IterationState:
        """The inverse of `to_array` (``valid`` is ignored; `Observation.from_array` reads it)."""
        row = np.asarray(row, dtype=np.float64)
        if row.shape != (OBS_DIM,):
            raise ValueError(f"IterationState.from_array: expected shape ({OBS_DIM},), got {row.shape}")
        values = {}
        for name, shape, kind in _FIELDS:
            part = row[_SLICES[name]]
            if kind == "vec":
                values[name] = part.reshape(shape)
            elif kind == "mask":
                values[name] = part > 0.5
            elif kind == "int":
                values[name] = int(round(part[0]))
            else:
                values[name] = part[0] > 0.5 if kind == "bool" else part[0]
        return cls(**values)

    def to_row64(self) -> bytes:
        """This iteration's fields in layout order as float64 bytes, exact (``to_array`` is float32):
        how a state travels to an agent in its own process (`from_row64`)."""
        return np.concatenate([np.ravel(getattr(self, name)) for name, _, _ in _FIELDS], dtype=np.float64).tobytes()

    @classmethod
    def from_row64(cls, data: bytes) -> IterationState:
        """The inverse of `to_row64`: the same values and types, arrays read-only."""
        row = np.frombuffer(data, dtype=np.float64)  # read-only, so are its views
        if row.shape != (OBS_DIM - 1,):
            raise ValueError(f"IterationState.from_row64: expected {OBS_DIM - 1} values, got {row.shape}")
        state = object.__new__(cls)  # the values are already checked and typed: no __post_init__
        for name, shape, kind in _FIELDS:
            part = row[_SLICES[name]]
            if kind == "vec":
                value = part.reshape(shape)
            elif kind == "mask":
                value = part > 0.5
                value.setflags(write=False)
            elif kind == "int":
                value = int(part[0])
            elif kind == "bool":
                value = bool(part[0] > 0.5)
            else:
                value = float(part[0])
            object.__setattr__(state, name, value)
        return state

    @classmethod
    def zeros(cls) -> IterationState:
        """The padding state: every field zero."""
        return cls.from_array(np.zeros(OBS_DIM))


@dataclass(frozen=True, eq=False)
class Observation:
    """The last ``HISTORY`` iteration states, oldest first, and the tools for this decision.

    ``history[i]`` is `IterationState.zeros()` where ``valid[i]`` is False (padding, only
    before the episode's first iteration). ``tools`` are the metered tools of the current
    iteration, usable only during the ``act`` call that got this observation; they are not
    part of the arrays.
    """

    history: tuple[IterationState, ...]
    valid: tuple[bool, ...]
    tools: Tools = field(default_factory=NullTools)

    def __post_init__(self) -> None:
        history, valid = tuple(self.history), tuple(bool(v) for v in self.valid)
        if len(history) != HISTORY or len(valid) != HISTORY:
            raise ValueError(f"Observation: expected {HISTORY} states and flags, got {len(history)} and {len(valid)}")
        if not valid[-1] or any(a and not b for a, b in zip(valid, valid[1:])):
            raise ValueError(f"Observation: padding only before the first iteration, got valid={valid}")
        object.__setattr__(self, "history", history)
        object.__setattr__(self, "valid", valid)

    @classmethod
    def from_history(cls, states: Sequence[IterationState], tools: Tools | None = None) -> Observation:
        """From the episode's states so far (oldest first): the last ``HISTORY``, zero-padded in front."""
        states = tuple(states)[-HISTORY:]
        if not states:
            raise ValueError("Observation.from_history: needs at least the current iteration's state")
        pad = HISTORY - len(states)
        return cls(
            history=(IterationState.zeros(),) * pad + states,
            valid=(False,) * pad + (True,) * len(states),
            tools=NullTools() if tools is None else tools,
        )

    @classmethod
    def from_array(cls, array, tools: Tools | None = None) -> Observation:
        """The inverse of `stacked` / `flat` (either shape)."""
        a = np.asarray(array, dtype=np.float64)
        if a.size != FLAT_DIM:
            raise ValueError(f"Observation.from_array: expected shape {OBS_SHAPE} or ({FLAT_DIM},), got {a.shape}")
        a = a.reshape(OBS_SHAPE)
        valid = tuple(bool(v > 0.5) for v in a[:, _SLICES["valid"]].ravel())
        history = tuple(IterationState.from_array(r) if ok else IterationState.zeros() for r, ok in zip(a, valid))
        return cls(history=history, valid=valid, tools=NullTools() if tools is None else tools)

    @property
    def latest(self) -> IterationState:
        """The current iteration's state (the last row)."""
        return self.history[-1]

    @property
    def time(self) -> float:
        return self.latest.time

    @property
    def iteration(self) -> int:
        return self.latest.iteration

    def stacked(self) -> np.ndarray:
        """``(HISTORY, OBS_DIM)`` float32; padding rows are all zeros."""
        return np.stack([s.to_array() if ok else np.zeros(OBS_DIM, np.float32) for s, ok in zip(self.history, self.valid)])

    def flat(self) -> np.ndarray:
        """``(FLAT_DIM,)`` float32: `stacked`, row-major (iteration i at ``i*OBS_DIM``)."""
        return self.stacked().reshape(FLAT_DIM)

