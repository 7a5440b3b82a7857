"""Scenario files: a setup's frozen list of trials, its JSON format, checksum and validation.

A file is one JSON object: ``format_version``, ``setup``, ``generator`` (seed and parameters),
``checksum`` and ``trials``, one trial per line so that diffs stay readable. The checksum is the
SHA-256 of the canonical serialisation of everything but itself; it names the suite in result
files, so that scores never mix trials that differ. A path ending in ``.gz`` holds the same text
gzip-compressed (the frozen suites are kept so, to stay small in git); the checksum is of the
content, so compressing a file does not change the suite it names.

Validation is strict and its errors name the file, the trial and the field: a benchmark that
silently runs on a damaged suite is worse than one that refuses.
"""

from __future__ import annotations

import gzip
import hashlib
import json
import math
import os
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from .obstacle import SHAPES, Obstacle
from .trajectory import TrajectoryParams

FORMAT_VERSION = 1
JOINT_LIMIT = math.pi
_DECIMALS = 5  # 10 µm / 10 µrad: far below every tolerance, keeps files small and stable


class ScenarioError(ValueError):
    """A scenario file that cannot be used, with where the problem is."""

    def __init__(self, path, message: str, trial: int | None = None, field: str | None = None):
        self.path, self.trial, self.field = str(path), trial, field
        where = [f"{self.path}"]
        if trial is not None:
            where.append(f"trial {trial}")
        if field is not None:
            where.append(f"field '{field}'")
        super().__init__(f"{', '.join(where)}: {message}")


@dataclass(frozen=True)
class Trial:
    """Everything that defines one episode, before the episode's own random draws."""

    trial_id: int
    seed: int  # root of every random draw inside the episode (noise, planner, agent)
    object: str
    object_yaw: float  # rad, the target's yaw on the conveyor relative to the platform
    trajectory: TrajectoryParams
    obstacles: tuple[Obstacle, ...]
    robot_start: tuple[float, ...]  # 6 joint angles (rad)


@dataclass(frozen=True)
class Scenario:
    """A setup's frozen suite of trials."""

    setup: str
    generator: dict
    trials: tuple[Trial, ...]
    checksum: str = field(default="")
    format_version: int = FORMAT_VERSION

    def with_checksum(self) -> "Scenario":
        return Scenario(self.setup, self.generator, self.trials, compute_checksum(self))


# ---------------------------------------------------------------- serialisation


def _r(x: float) -> float:
    v = round(float(x), _DECIMALS)
    return 0.0 if v == 0 else v  # no "-0.0" in files


def trial_to_dict(t: Trial) -> dict:
    p = t.trajectory
    return {
        "trial_id": t.trial_id,
        "seed": t.seed,
        "object": t.object,
        "object_yaw": _r(t.object_yaw),
        "trajectory": {
            "kind": p.kind,
            "theta": _r(p.theta),
            "r": _r(p.r),
            "length": _r(p.length),
            "direction": p.direction,
            "speed": _r(p.speed),
        },
        "obstacles": [_obstacle_to_dict(o) for o in t.obstacles],
        "robot_start": [_r(q) for q in t.robot_start],
    }


def _obstacle_to_dict(o: Obstacle) -> dict:
    d = {
        "shape": o.shape,
        "position": [_r(v) for v in o.position],
        "orientation": [_r(v) for v in o.orientation],
        "size": [_r(v) for v in o.size],
    }
    if o.shape == "trapezoid":
        d["narrow_width"] = _r(o.narrow_width)
    return d


def _dumps(obj) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def compute_checksum(s: Scenario) -> str:
    return raw_checksum(s.format_version, s.setup, s.generator, [trial_to_dict(t) for t in s.trials])


def raw_checksum(format_version, setup, generator, trials: list) -> str:
    """The checksum of a file's content as read, trial dicts unparsed."""
    h = hashlib.sha256()
    h.update(_dumps({"format_version": format_version, "setup": setup, "generator": generator}).encode())
    for t in trials:
        h.update(b"\n")
        h.update(_dumps(t).encode())
    return h.hexdigest()


def dumps(s: Scenario) -> str:
    """The file's text: a stable header, then one trial per line."""
    s = s.with_checksum()
    head = {
        "format_version": s.format_version,
        "setup": s.setup,
        "generator": s.generator,
        "checksum": s.checksum,
    }
    lines = [_dumps(trial_to_dict(t)) for t in s.trials]
    head_txt = _dumps(head)[:-1]  # reopen the object to append the trial list
    return head_txt + _TRIALS + "\n" + ",\n".join(lines) + "\n]}\n"


_TRIALS = ',"trials":['  # where `dumps` puts the trial list, after the header


def read_header(path: Path) -> dict:
    """A file's header (format version, setup, generator, checksum), its trials left unparsed."""
    text = read_text(path)
    return json.loads(text[: text.index(_TRIALS)] + "}")


def read_text(path: Path) -> str:
    """A scenario file's text, decompressed when its name ends in ``.gz``."""
    path = Path(path)
    if path.suffix == ".gz":
        return gzip.decompress(path.read_bytes()).decode()
    return path.read_text()


def write_text(path: Path, text: str, private: bool = False) -> Path:
    """Writes a scenario file atomically, gzip-compressed when its name ends in ``.gz``;
    `private` (a hidden suite): readable by its owner only, from its creation on.

    The gzip header carries no time or name (mtime 0), so equal text gives equal bytes."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    data = text.encode()
    tmp.unlink(missing_ok=True)  # a leftover keeps its mode: start afresh
    with os.fdopen(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600 if private else 0o666), "wb") as f:
        f.write(gzip.compress(data, compresslevel=9, mtime=0) if path.suffix == ".gz" else data)
    tmp.replace(path)
    return path


def save(s: Scenario, path: Path) -> Path:
    return write_text(path, dumps(s))


# ---------------------------------------------------------------- loading and validation


class _NotANumber(ValueError):
    pass


def _no_constant(name: str):
    raise _NotANumber(name)


def load(path: Path, *, ranges=None, known=None) -> Scenario:
    """Reads and validates a scenario file; raises ScenarioError naming file, trial and field.

    `ranges` (a `dgbench.scenario.setups.SetupSpec`-like object with a ``check_trial`` method) adds the
    setup's own limits; without it they are looked up by the file's setup name in `known`
    (a mapping, e.g. ``setups.SETUPS``: `dgbench.scenario.suites.load_file` passes it).
    """
    path = Path(path)
    try:
        raw = json.loads(read_text(path), parse_constant=_no_constant)
    except FileNotFoundError:
        raise ScenarioError(path, "no such file") from None
    except (gzip.BadGzipFile, EOFError, zlib.error) as e:
        raise ScenarioError(path, f"not a valid gzip file ({e or 'truncated'}); regenerate it with `dgbench make-scenarios`") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ScenarioError(path, f"not valid JSON ({e})") from None
    except _NotANumber as e:
        raise ScenarioError(path, f"not valid JSON: {e} is not a number (JSON has no NaN or Infinity)") from None
    if not isinstance(raw, dict):
        raise ScenarioError(path, "top level must be a JSON object")
    for key in ("format_version", "setup", "generator", "checksum", "trials"):
        if key not in raw:
            raise ScenarioError(path, "missing", field=key)
    if raw["format_version"] != FORMAT_VERSION:
        raise ScenarioError(path, f"format version {raw['format_version']!r}, this dgbench reads {FORMAT_VERSION}", field="format_version")
    if not isinstance(raw["trials"], list) or not raw["trials"]:
        raise ScenarioError(path, "must be a non-empty list", field="trials")
    trials = tuple(_parse_trial(path, i, t) for i, t in enumerate(raw["trials"]))
    for i, t in enumerate(trials):
        if t.trial_id != i:
            raise ScenarioError(path, f"trial ids must run 0..n-1 in order, found {t.trial_id} at position {i}", trial=i, field="trial_id")
    declared = raw["generator"].get("n_trials") if isinstance(raw["generator"], dict) else None
    if declared is not None and declared != len(trials):
        raise ScenarioError(path, f"{len(trials)} trials, the generator record says {declared}: the file is truncated", field="trials")
    s = Scenario(str(raw["setup"]), raw["generator"], trials, str(raw["checksum"]))
    expected = raw_checksum(raw["format_version"], raw["setup"], raw["generator"], raw["trials"])
    if expected != s.checksum:
        raise ScenarioError(
            path, f"checksum {s.checksum[:12]}… does not match the content ({expected[:12]}…): the file was edited or damaged; regenerate it with `dgbench make-scenarios`",
            field="checksum",
        )
    if ranges is None:
        ranges = (known or {}).get(s.setup)
        if ranges is None:
            raise ScenarioError(path, f"unknown setup {s.setup!r}", field="setup")
    for t in trials:
        for fld, msg in ranges.check_trial(t):
            raise ScenarioError(path, msg, trial=t.trial_id, field=fld)
    return s


def _need(path, i, d: dict, key: str, kind, where: str = ""):
    name = f"{where}{key}"
    if not isinstance(d, dict) or key not in d:
        raise ScenarioError(path, "missing", trial=i, field=name)
    v = d[key]
    ok = isinstance(v, kind) and not isinstance(v, bool) if kind is not bool else isinstance(v, bool)
    if not ok:
        raise ScenarioError(path, f"expected {getattr(kind, '__name__', kind)}, got {type(v).__name__} {v!r}", trial=i, field=name)
    if isinstance(v, float) and not math.isfinite(v):
        raise ScenarioError(path, f"{v} is not finite", trial=i, field=name)
    return v


def _vector(path, i, d, key, n, where=""):
    v = _need(path, i, d, key, list, where)
    if len(v) != n or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v):
        raise ScenarioError(path, f"expected {n} finite numbers, got {v!r}", trial=i, field=f"{where}{key}")
    return tuple(float(x) for x in v)


def _parse_trial(path, i: int, d) -> Trial:
    if not isinstance(d, dict):
        raise ScenarioError(path, "a trial must be a JSON object", trial=i)
    num = (int, float)
    tj = _need(path, i, d, "trajectory", dict)
    traj = TrajectoryParams(
        kind=_need(path, i, tj, "kind", str, "trajectory."),
        theta=float(_need(path, i, tj, "theta", num, "trajectory.")),
        r=float(_need(path, i, tj, "r", num, "trajectory.")),
        length=float(_need(path, i, tj, "length", num, "trajectory.")),
        direction=_need(path, i, tj, "direction", int, "trajectory."),
        speed=float(_need(path, i, tj, "speed", num, "trajectory.")),
    )
    for fld, msg in traj.validate():
        raise ScenarioError(path, msg, trial=i, field=f"trajectory.{fld}")
    obstacles = []
    for k, od in enumerate(_need(path, i, d, "obstacles", list)):
        w = f"obstacles[{k}]."
        shape = _need(path, i, od, "shape", str, w)
        if shape not in SHAPES:
            raise ScenarioError(path, f"unknown shape {shape!r}; expected one of {SHAPES}", trial=i, field=w + "shape")
        size = _vector(path, i, od, "size", 3, w)
        if min(size) <= 0:
            raise ScenarioError(path, f"sizes must be positive, got {size}", trial=i, field=w + "size")
        quat = _vector(path, i, od, "orientation", 4, w)
        if abs(math.sqrt(sum(q * q for q in quat)) - 1) > 1e-4:
            raise ScenarioError(path, f"not a unit quaternion: {quat}", trial=i, field=w + "orientation")
        narrow = float(_need(path, i, od, "narrow_width", num, w)) if shape == "trapezoid" else 0.0
        if shape == "trapezoid" and not 0 < narrow <= size[0]:
            raise ScenarioError(path, f"must be in (0, size[0]], got {narrow}", trial=i, field=w + "narrow_width")
        obstacles.append(Obstacle(shape, _vector(path, i, od, "position", 3, w), quat, size, narrow))
    start = _vector(path, i, d, "robot_start", 6)
    if any(abs(q) > JOINT_LIMIT + 1e-9 for q in start):
        raise ScenarioError(path, f"joint angles must lie in [-pi, pi], got {start}", trial=i, field="robot_start")
    seed = _need(path, i, d, "seed", int)
    if not 0 <= seed < 2**63:
        raise ScenarioError(path, f"must be in [0, 2^63), got {seed}", trial=i, field="seed")
    return Trial(
        trial_id=_need(path, i, d, "trial_id", int),
        seed=seed,
        object=_need(path, i, d, "object", str),
        object_yaw=float(_need(path, i, d, "object_yaw", num)),
        trajectory=traj,
        obstacles=tuple(obstacles),
        robot_start=start,
    )
