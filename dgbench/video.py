"""A stored trial, run again headless and rendered: what the agent did, frame by frame.

``dgbench replay RESULTS --trial K --out episode.gif`` reruns trial K of a run through the
runner's own worker and fork (so the rerun is the stored trial: its trial row is checked
against the stored one) with a renderer watching every camera frame. Each frame of the GIF
shows the scene from the picture camera of ``dgbench show``, and drawn over it:

- the conveyor's path (red) and the target's predicted pose for the iteration in progress
  (magenta ring, joined to the perceived target by a line): where the agent's look-ahead
  sent the grasp planner;
- the planned path the arm is following (cyan: the tool centre point along its remaining
  waypoints);
- the agent, the setup and trial, the simulated time, the iteration and its meta-parameters
  (T_L, T_T), whether the plan succeeded, and at the end the outcome.

Rendering reads the episode and never changes it; the virtual clock charges nothing for it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .rerun import check_same, spec_of
from .results.store import TRIAL_SCHEMA, ResultsError, one_run_file, read_table

PREDICTED = (220, 0, 200)
PLANNED = (0, 190, 230)


@dataclass(frozen=True)
class ReplayOptions:
    width: int = 480
    height: int = 360
    every: int = 2  # render every n-th camera frame (16 Hz / n)
    last_hold: float = 1.5  # s the last frame stays on screen
    distance: float = 1.7  # m from the camera to the scene's centre (dgbench show: 2.3)
    stills: int = 0  # also a PNG strip of this many frames, evenly spaced (the last is the outcome's)

    def __post_init__(self):
        if self.width < 64 or self.height < 48 or self.every < 1 or not 0 <= self.stills <= 12:
            raise ValueError(f"replay size {self.width}x{self.height} (at least 64x48), every={self.every} (at least 1) "
                             f"and stills={self.stills} (0 to 12)")


@dataclass(frozen=True)
class ReplayResult:
    path: Path
    frames: int
    trial: dict


class _Recorder:
    """The episode's observer: renders every ``every``-th camera frame with its overlays."""

    def __init__(self, title: str, options: ReplayOptions):
        self.title, self.o = title, options
        self.frames: list = []
        self.seen = 0
        self._camera = None

    def __call__(self, episode) -> None:
        self.seen += 1
        if (self.seen - 1) % self.o.every:
            return
        self.frames.append(self.render(episode))

    def render(self, episode):
        from PIL import ImageDraw

        from .kinematics import fk
        from .sim.render import camera, draw_conveyor_path, paint, project, snapshot

        w, o = episode.world, self.o
        if self._camera is None:
            paint(w)
            self._camera = camera(w, o.width, o.height, distance=o.distance)
        view, proj = self._camera
        img = snapshot(w, o.width, o.height, view, proj)
        draw = ImageDraw.Draw(img)
        draw_conveyor_path(draw, w, view, proj, o.width, o.height, line=2)
        points = [episode.motion.q] + list(episode.motion.points)
        if len(points) > 1:  # the plan being followed: the tcp along its waypoints
            xy = project(fk(np.array(points))[:, :3, 3], view, proj, o.width, o.height)
            draw.line([tuple(q) for q in xy], fill=PLANNED, width=2)
            e = xy[-1]
            draw.ellipse([e[0] - 3, e[1] - 3, e[0] + 3, e[1] + 3], fill=PLANNED)
        predicted = episode.prev.predicted
        if predicted is not None:
            target, _ = w.target_pose()
            a, b = project(np.array([target, predicted[:3]]), view, proj, o.width, o.height)
            draw.line([tuple(a), tuple(b)], fill=PREDICTED, width=1)
            draw.ellipse([b[0] - 6, b[1] - 6, b[0] + 6, b[1] + 6], outline=PREDICTED, width=2)
        self._caption(draw, episode)
        return img

    def _caption(self, draw, episode) -> None:
        rows = episode.rows
        lines = [self.title, f"t = {episode.world.time:5.2f} s   iteration {len(rows)}"]
        if rows:
            r = rows[-1]
            plan = "plan ok" if r.plan_success else ("no grasp" if not r.grasp_ok else "plan failed")
            lines.append(f"T_L = {r.look_ahead:.2f} s   T_T = {r.time_budget:.2f} s   {plan}")
        height = 6 + 13 * len(lines)
        draw.rectangle([0, 0, self.o.width, height], fill=(255, 255, 255))
        for i, text in enumerate(lines):
            draw.text((6, 4 + 13 * i), text, fill=(0, 0, 0))
        key = [("predicted pose", PREDICTED), ("planned path", PLANNED), ("conveyor", (220, 30, 30))]
        x = 6
        for name, colour in key:
            draw.rectangle([x, self.o.height - 14, x + 10, self.o.height - 4], fill=colour)
            draw.text((x + 14, self.o.height - 15), name, fill=(0, 0, 0))
            x += 24 + 7 * len(name)


def _replay_child(w, trial_id: int, agent, out: str, options: ReplayOptions):
    """In the forked child: the runner's episode with the recorder watching; writes the GIF."""
    from dataclasses import replace

    from .runner import _episode_in_child
    from .sim.world import WorldBase

    # The robot's visual meshes (the runner's worlds carry collision shapes only); visuals do
    # not enter the physics, and the trial row's check after the rerun proves it.
    w.prebuilt = replace(w.prebuilt, world=WorldBase.build(detailed_visuals=True))
    title = f"{w.spec.agent_label} on {w.spec.setup}, trial {trial_id}"
    recorder = _Recorder(title, options)
    result = _episode_in_child(w, trial_id, agent, recorder)
    row = result.row
    ending = row.outcome.replace("_", " ") + f"  at  {row.grasp_time if row.success else row.episode_time:.2f} s"
    if recorder.frames:  # the world is closed by now: the outcome goes onto the last picture
        recorder.frames.append(_stamp(recorder.frames[-1], ending))
    _write_gif(recorder.frames, Path(out), options)
    if options.stills:
        _write_stills(recorder.frames, stills_path(Path(out)), options.stills)
    return result


def stills_path(gif: Path) -> Path:
    """Where a replay's strip of stills goes: beside the GIF, ``<name>_stills.png``."""
    return gif.with_name(gif.stem + "_stills.png")


def _write_stills(frames: list, out: Path, k: int) -> None:
    """``k`` frames evenly spaced from the first to the last, side by side in one PNG."""
    from PIL import Image

    k = min(k, len(frames))
    picks = [frames[round(i * (len(frames) - 1) / max(k - 1, 1))] for i in range(k)]
    w, h = picks[0].size
    strip = Image.new("RGB", (w * k, h), (255, 255, 255))
    for i, img in enumerate(picks):
        strip.paste(img.convert("RGB"), (i * w, 0))
    tmp = out.with_name(out.name + ".tmp")
    strip.save(tmp, format="PNG", optimize=True)
    tmp.replace(out)


def _stamp(img, text: str):
    from PIL import ImageDraw

    img = img.copy()
    draw = ImageDraw.Draw(img)
    w, h = img.size
    draw.rectangle([0, h // 2 - 14, w, h // 2 + 14], fill=(255, 255, 255))
    draw.text((w // 2 - 3 * len(text), h // 2 - 6), text, fill=(160, 0, 0))
    return img


def _write_gif(frames: list, out: Path, options: ReplayOptions) -> None:
    if not frames:
        raise RuntimeError("the episode rendered no frame")
    out.parent.mkdir(parents=True, exist_ok=True)
    frame_ms = round(1000 * options.every / 16)  # camera frames are 16 Hz
    durations = [frame_ms] * (len(frames) - 1) + [int(options.last_hold * 1000)]
    # One shared palette keeps the file small and the colours steady from frame to frame.
    first = frames[0].quantize(colors=128, method=2)
    palette = [f.quantize(palette=first, dither=0) for f in frames]
    tmp = out.with_name(out.name + ".tmp")
    palette[0].save(tmp, format="GIF", save_all=True, append_images=palette[1:], duration=durations, loop=0,
                    optimize=True, disposal=1)
    tmp.replace(out)


def replay(run: str | Path, trial_id: int, out: str | Path, options: ReplayOptions = ReplayOptions()) -> ReplayResult:
    """Reruns trial `trial_id` of the run file `run`, rendered to the GIF `out`."""
    from .runner import run_in_worker

    path = one_run_file(run)
    out = Path(out)
    if out.suffix.lower() != ".gif":
        raise ResultsError(f"{out}: replay writes a GIF (.gif)")
    stored = [r for r in read_table(path, TRIAL_SCHEMA).to_pylist() if r["trial_id"] == trial_id]
    if not stored:
        raise ResultsError(f"{path}: has no trial {trial_id}")
    spec = spec_of(path)
    try:
        result = run_in_worker(spec, _replay_child, trial_id, str(out), options)
    except RuntimeError as e:
        raise ResultsError(f"{path}: cannot rerun trial {trial_id}: {e}") from e
    if result.row.error and result.row.error.startswith("pipeline error"):
        raise ResultsError(f"{path}: the replay of trial {trial_id} failed: {result.row.error.splitlines()[0]}")
    check_same(path, stored[0], result.row.to_dict())
    from PIL import Image

    with Image.open(out) as gif:
        frames = getattr(gif, "n_frames", 1)
    return ReplayResult(out, frames, stored[0])
