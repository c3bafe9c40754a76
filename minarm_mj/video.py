"""MP4 videos of the arm working through episodes, with the path drawn on the board.

Episodes are played on an `ArmEnv`: each real action is a physical move, frames are grabbed
from the control loop whenever the simulated clock passes the next frame time, cells turn
white when the contact sensors say they were touched, and every touch adds a numbered arrow
to the board (`minarm_mj.marks`). With `speed` K > 1 the video is a time-lapse: the arm's
clock runs K times faster than the video's, frames in between are dropped (the physics is
the same), and the still frames at each episode's start and end shrink by K too.

The caption names cells (row, col) as the CLI does, gives the real-action count, and the
paper's n_s and l_t once an episode is over (the previous episode's stay on screen while
the next one plays). Frames go to ffmpeg from a writer thread, so rendering the next frame
overlaps encoding this one (libx264 from imageio-ffmpeg, yuv420p, crf 23, preset
veryfast); the file is written under a temporary name and moved into place, and a PNG of
the last frame is written beside it (or where asked).

Default (fast) settings suit llvmpipe on a CPU: no MSAA, no shadows; `quality="high"` turns
on 4x MSAA and the key light's shadows. A process must not mix mujoco.Renderer with
dm_control rendering; this uses the former.
"""

from __future__ import annotations

import contextlib
import math
import os
import queue
import tempfile
import threading
import time
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import imageio_ffmpeg
import numpy as np

from learning.board import Board, State
from learning.metrics import episode_metrics
from minarm_mj.arm_env import ArmEnv
from minarm_mj.frames import LAYOUTS, Curve, Frames
from minarm_mj.marks import PathMarks
from minarm_mj.render import QUALITIES, save_png
from minarm_mj.scene import CAMERA
from minarm_mj.simulator import CellMove

HOLD_START = 0.5  # s of still frames showing the start state of each episode (at speed 1)
HOLD_END = 1.0  # s of still frames showing how it ended
MAX_SPEED = 1000.0
QUEUE_FRAMES = 3  # frames waiting for ffmpeg at most (each 2.7 MB at 720p)
ENCODER_THREADS = 1  # x264's (its own choice, 0, is about 1.5 per core)


@dataclass(frozen=True)
class VideoSettings:
    width: int = 1280
    height: int = 720
    fps: int = 30
    crf: int = 23
    preset: str = "veryfast"
    quality: str = "fast"
    camera: str = CAMERA
    layout: str = "single"
    speed: float = 1.0  # arm seconds per video second (> 1: a time-lapse)

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 16 or self.width % 2 or self.height % 2:
            raise ValueError(f"video size must be even and >= 16, got {self.width}x{self.height}")
        if not 1 <= self.fps <= 240:
            raise ValueError(f"fps must lie in 1..240, got {self.fps}")
        if not 0 <= self.crf <= 51:
            raise ValueError(f"crf must lie in 0..51, got {self.crf}")
        if self.quality not in QUALITIES:
            raise ValueError(f"quality must be one of {', '.join(QUALITIES)}, got {self.quality}")
        if self.layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {', '.join(LAYOUTS)}, got {self.layout}")
        if not (math.isfinite(self.speed) and 1.0 <= self.speed <= MAX_SPEED):
            raise ValueError(
                f"speed must lie in 1..{MAX_SPEED:g} (frames are dropped, never made up), "
                f"got {self.speed}"
            )


@dataclass(frozen=True)
class Clip:
    """One episode to play: from `start`, either replaying `actions` or asking `policy`."""

    title: str  # e.g. "GREEDY POLICY" or "EPISODE 12 OF 165"
    start: State
    actions: Sequence[int] | None = None
    policy: Callable[[State], int] | None = None
    real_actions: int | None = None  # the training counter at the clip's start, if known
    max_steps: int = 64
    counting: bool = False  # True: each move is a training action (the counter grows)
    recorded: Sequence[int] | None = None  # touched cells as recorded in training (-1 miss)

    def __post_init__(self) -> None:
        if (self.actions is None) == (self.policy is None):
            raise ValueError("a clip needs either actions to replay or a policy, not both")


@dataclass
class VideoResult:
    path: Path
    png: Path
    frames: int
    seconds: float  # of video
    wall_s: float
    bytes: int
    moves: list[list[CellMove]] = field(default_factory=list)  # per clip

    @property
    def kb_per_s(self) -> float:
        return self.bytes / 1000 / self.seconds if self.seconds else 0.0


def clip_seconds(move_times: Sequence[float], speed: float, fps: int) -> float:
    """Seconds of video a clip of these arm move times makes at most: its stills, its
    moves, and a frame each where a still or the clip's end rounds up to whole frames."""
    frames = math.ceil(HOLD_START / speed * fps) + math.ceil(HOLD_END / speed * fps) + 3
    return frames / fps + sum(move_times) / speed


def cell_name(board: Board, cell: int) -> str:
    r, c = divmod(cell, board.cols)
    return f"({r}, {c})"


def open_writer(path: Path, settings: VideoSettings) -> Generator[None, np.ndarray, None]:
    """A started ffmpeg pipe taking RGB frames: libx264, yuv420p (what every player decodes),
    crf and preset from `settings`, ENCODER_THREADS; `send` frames, then `close`."""
    writer = imageio_ffmpeg.write_frames(
        str(path),
        (settings.width, settings.height),
        fps=settings.fps,
        codec="libx264",
        pix_fmt_in="rgb24",
        pix_fmt_out="yuv420p",
        quality=None,
        macro_block_size=2,
        output_params=[
            *("-crf", str(settings.crf), "-preset", settings.preset),
            *("-threads", str(ENCODER_THREADS)),
        ],
        ffmpeg_log_level="error",
    )
    writer.send(None)
    return writer


class _Writer:
    """Feeds frames to ffmpeg from a thread (pipe writes release the GIL), so the next frame
    renders while ffmpeg takes this one; an ffmpeg failure surfaces at the next `send`."""

    def __init__(self, path: Path, settings: VideoSettings) -> None:
        self._pipe = open_writer(path, settings)
        self._queue: queue.Queue[np.ndarray | None] = queue.Queue(maxsize=QUEUE_FRAMES)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="ffmpeg-writer", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while (frame := self._queue.get()) is not None:
            if self._error is None:
                try:
                    self._pipe.send(frame)
                except BaseException as exc:  # reported to the caller, not lost in a thread
                    self._error = exc

    def send(self, frame: np.ndarray) -> None:
        if self._error is not None:
            raise self._error
        self._queue.put(frame)

    def close(self) -> None:
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()
        self._pipe.close()
        if self._error is not None:
            raise self._error


class _Recorder:
    """Grabs frames at the video rate from the control loop and hands them to the writer."""

    def __init__(
        self, env: ArmEnv, settings: VideoSettings, path: Path, curve: Curve | None
    ) -> None:
        self.env, self.settings = env, settings
        self.period = env.sim.control_period / settings.speed  # video s per control tick
        self.frame_dt = 1.0 / settings.fps
        self.clock = 0.0  # seconds of video so far
        self.frames = 0
        self.caption: list[str] = []
        self.progress: float | None = None  # real actions, for the learning-curve marker
        self.last: np.ndarray | None = None
        self.marks = PathMarks(env.scene)
        self.tip = env.scene.data.site_xpos[env.scene.tip_site_id]
        self.view = Frames(
            env.scene,
            settings.width,
            settings.height,
            layout=settings.layout,
            quality=settings.quality,
            camera=settings.camera,
            curve=curve,
        )
        try:
            self.writer = _Writer(path, settings)
        except BaseException:
            self.view.close()
            raise

    def frame(self, whole: bool = False) -> np.ndarray:
        self.last = self.view.render(self.marks, self.caption, self.progress, whole=whole)
        return self.last

    def tick(self) -> None:
        """Called once per control period by the simulator."""
        self.marks.add_tip(self.tip)
        self.clock += self.period
        due = math.floor((self.clock + 1e-9) / self.frame_dt) + 1 - self.frames
        if due > 0:
            self._write(self.frame(), due)

    def hold(self, seconds: float) -> None:
        """Still frames of the current state (rendered once, whole), shortened by the
        speed-up."""
        self._write(
            self.frame(whole=True), max(1, math.ceil(seconds / self.settings.speed * self.fps))
        )
        self.clock = self.frames * self.frame_dt

    @property
    def fps(self) -> int:
        return self.settings.fps

    def _write(self, image: np.ndarray, count: int) -> None:
        for _ in range(count):
            self.writer.send(image)
        self.frames += count

    def close(self) -> None:
        try:
            self.writer.close()
        finally:
            self.view.close()


@dataclass
class _Episode:
    """What the caption knows about the episode being played."""

    clip: Clip
    board: Board
    cells: list[int] = field(default_factory=list)  # where the pointer is after each move
    sent: int | None = None  # the move in flight
    last: CellMove | None = None
    black_left: int = 0

    def real_actions(self) -> int | None:
        if self.clip.real_actions is None:
            return None
        if not self.clip.counting:
            return self.clip.real_actions
        return self.clip.real_actions + len(self.cells) + (self.sent is not None)

    def status(self) -> str:
        """The move in flight, the black cells left, and what went wrong with the last one
        (moves run back to back, so a line shown only between moves would never be seen)."""
        board, step = self.board, len(self.cells) + (self.sent is not None)
        if self.sent is None:
            start = cell_name(board, self.clip.start.position)
            return f"START {start}   BLACK CELLS {self.black_left}"
        source = self.cells[-1] if self.cells else self.clip.start.position
        line = f"STEP {step}: {cell_name(board, source)} -> {cell_name(board, self.sent)}"
        line += f"   BLACK LEFT {self.black_left}"
        last = self.last
        if last is not None and last.touched is None:
            line += "   (LAST MOVE MISSED)"
        elif last is not None and last.touched != last.commanded:
            line += f"   (LAST MOVE TOUCHED {cell_name(board, last.touched)})"
        return line

    def result(self) -> str:
        steps = len(self.cells)
        if self.black_left:
            return f"STOPPED AFTER {steps} STEPS, {self.black_left} BLACK LEFT"
        n_s, l_t = episode_metrics(self.board, self.clip.start, self.cells)
        return f"DONE IN {steps} STEPS   N_S {n_s:.2f}   L_T {l_t:.2f}"


def _caption(episode: _Episode, banner: str | None, previous: str | None, over: bool) -> list[str]:
    real = episode.real_actions()
    title = episode.clip.title
    if real is not None:
        title += (
            f"   REAL ACTIONS {real}" if episode.clip.counting else f" AFTER {real} REAL ACTIONS"
        )
    lines = [title]
    if banner:
        lines.append(banner)
    lines.append(episode.result() if over else episode.status())
    if previous and not over:
        lines.append(previous)
    return lines


def render_clips(
    env: ArmEnv,
    clips: Sequence[Clip],
    out: str | Path,
    settings: VideoSettings | None = None,
    *,
    curve: Curve | None = None,
    banner: str | None = None,
    png: str | Path | None = None,
) -> VideoResult:
    """Play `clips` on `env` into an MP4 at `out`, and its last frame into `png` (default:
    `out` with .png). `curve` feeds the split layout's learning curve; `banner` is a line
    shown on every frame (e.g. what a time-lapse left out)."""
    settings = settings or VideoSettings()
    if not clips:
        raise ValueError("nothing to render: no episodes selected")
    out = Path(out)
    png = out.with_suffix(".png") if png is None else Path(png)
    out.parent.mkdir(parents=True, exist_ok=True)
    png.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=out.parent, prefix=f".{out.stem}.", suffix=".mp4")
    os.fchmod(fd, 0o644)  # mkstemp's 0600 would hide the video from others
    os.close(fd)
    tmp = Path(tmp_name)
    wall0 = time.perf_counter()
    all_moves: list[list[CellMove]] = []
    recorder: _Recorder | None = None
    try:
        recorder = _Recorder(env, settings, tmp, curve)
        env.on_tick = recorder.tick
        all_moves = play_clips(env, clips, recorder, banner)
        recorder.close()
        assert recorder.last is not None
        png = save_png(recorder.last, png)
        os.replace(tmp, out)
    except BaseException:
        if recorder is not None:
            with contextlib.suppress(Exception):  # the first error is the one to report
                recorder.close()
        tmp.unlink(missing_ok=True)
        raise
    finally:
        env.on_tick = None
    return VideoResult(
        path=out,
        png=png,
        frames=recorder.frames,
        seconds=recorder.frames / settings.fps,
        wall_s=time.perf_counter() - wall0,
        bytes=out.stat().st_size,
        moves=all_moves,
    )


class Sink(Protocol):
    """Where played clips go: a video recorder or a viewer window. The caller attaches the
    sink's per-control-period callback to `env.on_tick`."""

    marks: PathMarks
    caption: list[str]
    progress: float | None  # real actions, for the learning-curve marker

    def hold(self, seconds: float) -> None:
        """Show the current state for `seconds` (at speed 1)."""


def play_clips(
    env: ArmEnv, clips: Sequence[Clip], sink: Sink, banner: str | None = None
) -> list[list[CellMove]]:
    """Play every clip into `sink`; each clip's caption recalls the one before."""
    all_moves = []
    previous: str | None = None
    for clip in clips:
        moves, result = play_clip(env, clip, sink, banner, previous)
        all_moves.append(moves)
        previous = f"BEFORE: {clip.title}: {result}"
    return all_moves


def play_clip(
    env: ArmEnv, clip: Clip, sink: Sink, banner: str | None = None, previous: str | None = None
) -> tuple[list[CellMove], str]:
    """Play one episode on the arm, marking its path; returns its moves and its result."""
    state = env.reset(clip.start)
    episode = _Episode(clip, env.board, black_left=len(env.board.black_cells(state.black)))
    sink.marks.reset(state.position)
    moves: list[CellMove] = []

    def show(over: bool = False) -> None:
        sink.caption = _caption(episode, banner, previous, over)
        sink.progress = episode.real_actions()

    show()
    sink.hold(HOLD_START)
    planned = list(clip.actions) if clip.actions is not None else None
    limit = len(planned) if planned is not None else clip.max_steps
    done = False
    while not done and len(episode.cells) < limit:
        if planned is not None:
            action = planned[len(episode.cells)]
        else:
            assert clip.policy is not None
            action = clip.policy(state)
        episode.sent = action
        show()
        before = state
        state, _, done = env.step(action)
        move = env.last_move
        assert move is not None
        moves.append(move)
        if move.touched is not None:
            wasted = not before.black >> move.touched & 1
            sink.marks.add_step(before.position, move.touched, wasted)
        episode.cells.append(state.position)
        episode.sent, episode.last = None, move
        episode.black_left = len(env.board.black_cells(state.black))
        show()
    show(over=True)
    sink.hold(HOLD_END)
    return moves, episode.result()
