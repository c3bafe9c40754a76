"""MP4 videos of the arm working through episodes, at real speed, with a text overlay.

Episodes are played on an `ArmEnv`: each real action is a physical move, frames are grabbed
from the control loop whenever the simulated clock passes the next frame time, cells turn
white when the contact sensors say they were touched. Frames go straight to ffmpeg
(libx264 from imageio-ffmpeg, yuv420p, crf 23, preset veryfast); the file is written under
a temporary name and moved into place, and a PNG of the last frame is written beside it.

Default (fast) settings suit llvmpipe on a CPU: no MSAA, no shadows, a brighter headlight
(SIM.md: ~130 fps at 480p, ~66 fps at 720p); `quality="high"` turns on 4x MSAA and shadows.
A process must not mix mujoco.Renderer with dm_control rendering; this uses the former.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import imageio_ffmpeg
import mujoco
import numpy as np

from learning.board import State
from learning.metrics import episode_metrics
from minarm_mj.arm_env import ArmEnv
from minarm_mj.overlay import draw_text_block
from minarm_mj.render import make_renderer, save_png
from minarm_mj.scene import CAMERA
from minarm_mj.simulator import CellMove

QUALITIES = ("fast", "high")
HOLD_START = 0.5  # s of still frames showing the start state of each episode
HOLD_END = 1.0  # s of still frames showing how it ended


@dataclass(frozen=True)
class VideoSettings:
    width: int = 1280
    height: int = 720
    fps: int = 30
    crf: int = 23
    preset: str = "veryfast"
    quality: str = "fast"
    camera: str = CAMERA

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 16 or self.width % 2 or self.height % 2:
            raise ValueError(f"video size must be even and >= 16, got {self.width}x{self.height}")
        if not 1 <= self.fps <= 240:
            raise ValueError(f"fps must lie in 1..240, got {self.fps}")
        if not 0 <= self.crf <= 51:
            raise ValueError(f"crf must lie in 0..51, got {self.crf}")
        if self.quality not in QUALITIES:
            raise ValueError(f"quality must be one of {', '.join(QUALITIES)}, got {self.quality}")


@dataclass(frozen=True)
class Clip:
    """One episode to play: from `start`, either replaying `actions` or asking `policy`."""

    title: str  # e.g. "GREEDY" or "EPISODE 12"
    start: State
    actions: Sequence[int] | None = None
    policy: Callable[[State], int] | None = None
    real_actions: int | None = None  # the training counter to show, if any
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


def make_video_renderer(env: ArmEnv, settings: VideoSettings) -> mujoco.Renderer:
    model = env.scene.model
    high = settings.quality == "high"
    # offsamples / shadowsize are read when the GL context is created
    model.vis.quality.offsamples = 4 if high else 0
    model.vis.quality.shadowsize = 2048 if high else 0
    renderer = make_renderer(env.scene, settings.width, settings.height)
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = high
    return renderer


def open_writer(path: Path, settings: VideoSettings) -> Generator[None, np.ndarray, None]:
    """A started ffmpeg pipe taking RGB frames: libx264, yuv420p (what every player decodes),
    crf and preset from `settings`; `send` frames, then `close`."""
    writer = imageio_ffmpeg.write_frames(
        str(path),
        (settings.width, settings.height),
        fps=settings.fps,
        codec="libx264",
        pix_fmt_in="rgb24",
        pix_fmt_out="yuv420p",
        quality=None,
        macro_block_size=2,
        output_params=["-crf", str(settings.crf), "-preset", settings.preset],
        ffmpeg_log_level="error",
    )
    writer.send(None)
    return writer


class _Recorder:
    """Grabs frames at the video rate from the control loop and streams them to ffmpeg."""

    def __init__(self, env: ArmEnv, settings: VideoSettings, path: Path) -> None:
        self.env, self.settings = env, settings
        self.period = env.sim.control_period
        self.frame_dt = 1.0 / settings.fps
        self.clock = 0.0  # simulated seconds of video so far
        self.next_frame = 0.0
        self.frames = 0
        self.lines: list[str] = []
        self.last: np.ndarray | None = None
        self.scale = max(1, round(settings.height / 300))
        self.renderer = make_video_renderer(env, settings)
        self.writer = open_writer(path, settings)

    def frame(self) -> np.ndarray:
        self.renderer.update_scene(self.env.scene.data, camera=self.settings.camera)
        image = self.renderer.render()
        draw_text_block(image, self.lines, x=8 * self.scale, y=8 * self.scale, scale=self.scale)
        self.last = image
        return image

    def tick(self) -> None:
        """Called once per control period by the simulator."""
        self.clock += self.period
        while self.clock + 1e-9 >= self.next_frame:
            self._write(self.frame())

    def hold(self, seconds: float) -> None:
        """Still frames of the current state (rendered once)."""
        image = self.frame()
        for _ in range(max(1, math.ceil(seconds * self.settings.fps))):
            self._write(image)
        self.clock = self.next_frame

    def _write(self, image: np.ndarray) -> None:
        self.writer.send(np.ascontiguousarray(image))
        self.frames += 1
        self.next_frame = self.frames * self.frame_dt

    def close(self) -> None:
        self.writer.close()
        self.renderer.close()


def _overlay(
    clip: Clip, env: ArmEnv, cells: list[int], sent: int | None, move: CellMove | None
) -> list[str]:
    start = clip.start
    if clip.real_actions is None:
        counter = ""
    else:
        done = len(cells) + (sent is not None and move is None) if clip.counting else 0
        counter = f"   REAL ACTIONS {clip.real_actions + done}"
    lines = [f"{clip.title}   STEP {len(cells) + (sent is not None and move is None)}{counter}"]
    left = len(env.board.black_cells(env.state.black))
    if cells:  # the indexes of the path so far (eqs. 12-13 on the steps taken)
        n_s, l_t = episode_metrics(env.board, start, cells)
        lines.append(f"N_S {n_s:.2f}   L_T {l_t:.2f}   BLACK LEFT {left}")
    else:
        lines.append(f"BLACK CELLS {left}")
    if sent is not None:
        if move is None:
            lines.append(f"SENT TO CELL {sent}")
        else:
            touched = "NOTHING (MISS)" if move.touched is None else f"CELL {move.touched}"
            lines.append(f"SENT TO CELL {sent}, TOUCHED {touched}")
    return lines


def render_clips(
    env: ArmEnv, clips: Sequence[Clip], out: str | Path, settings: VideoSettings | None = None
) -> VideoResult:
    """Play `clips` on `env` into an MP4 at `out` (and `out` with .png: the last frame)."""
    settings = settings or VideoSettings()
    if not clips:
        raise ValueError("nothing to render: no episodes selected")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=out.parent, prefix=f".{out.stem}.", suffix=".mp4")
    os.fchmod(fd, 0o644)  # mkstemp's 0600 would hide the video from others
    os.close(fd)
    tmp = Path(tmp_name)
    wall0 = time.perf_counter()
    all_moves: list[list[CellMove]] = []
    recorder: _Recorder | None = None
    try:
        recorder = _Recorder(env, settings, tmp)
        env.on_tick = recorder.tick
        for clip in clips:
            all_moves.append(_play(env, clip, recorder))
        recorder.close()
        assert recorder.last is not None
        png = save_png(recorder.last, out.with_suffix(".png"))
        os.replace(tmp, out)
    except BaseException:
        if recorder is not None:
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


def _play(env: ArmEnv, clip: Clip, recorder: _Recorder) -> list[CellMove]:
    state = env.reset(clip.start)
    cells: list[int] = []  # where the pointer is after each move (the path for n_s, l_t)
    moves: list[CellMove] = []
    recorder.lines = _overlay(clip, env, cells, None, None)
    recorder.hold(HOLD_START)
    planned = list(clip.actions) if clip.actions is not None else None
    limit = len(planned) if planned is not None else clip.max_steps
    done = False
    while not done and len(cells) < limit:
        if planned is not None:
            action = planned[len(cells)]
        else:
            assert clip.policy is not None
            action = clip.policy(state)
        recorder.lines = _overlay(clip, env, cells, action, None)
        state, _, done = env.step(action)
        move = env.last_move
        assert move is not None
        moves.append(move)
        cells.append(state.position)
        recorder.lines = _overlay(clip, env, cells, action, move)
    recorder.hold(HOLD_END)
    return moves
