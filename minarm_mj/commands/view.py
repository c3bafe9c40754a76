"""`minarm view`: play a run's greedy sequence (or recorded episodes) in MuJoCo's viewer.

The passive viewer (`mujoco.viewer.launch_passive`) shows the simulation as it runs, paced
to the wall clock (`--speed` K plays K times faster), with the path drawn on the board as in
`minarm render` and the same caption in the window's corner. The camera starts where the
`arm` camera stands (the whole arm and the board) and is free: drag to turn, scroll to
zoom. The window stays open after the sequence until it is closed (or `--hold` seconds).

It needs a display; without one it says so in one line (exit 2): `minarm render` makes a
video on a headless machine.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import threading
import time
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from minarm_mj.cameras import ARM, free_camera
from minarm_mj.cli import UsageError
from minarm_mj.commands.render import add_clip_arguments, load_run, select_clips

if TYPE_CHECKING:  # mujoco and the simulator load only once a display is known to exist
    from mujoco.viewer import Handle

    from minarm_mj.arm_env import ArmEnv
    from minarm_mj.scene import Scene

NAME = "view"
HELP = "Play a run's greedy sequence in MuJoCo's interactive viewer (needs a display)."
REDRAW_HZ = 60.0  # window updates per second of wall clock
OPEN_TIMEOUT = 30.0  # s for the viewer's window to come up
FONT = mujoco.mjtFontScale.mjFONTSCALE_150


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_clip_arguments(parser)
    parser.add_argument(
        "--speed",
        type=float,
        metavar="K",
        help="play K times faster than real time (default 1; 8 with all)",
    )
    parser.add_argument(
        "--hold",
        type=float,
        metavar="S",
        help="close the window S seconds after the sequence (default: when you close it)",
    )
    parser.add_argument("--json", action="store_true", help="print a JSON summary at the end")


def display_error() -> str | None:
    """Why no window can open here, or None. Asked of GLFW on this thread: the viewer's own
    thread would die on a display it cannot reach and leave its caller waiting forever."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return (
            "needs a display (neither DISPLAY nor WAYLAND_DISPLAY is set); "
            "`minarm render RUN_DIR` writes a video instead"
        )
    import glfw

    reporting, glfw.ERROR_REPORTING = glfw.ERROR_REPORTING, "raise"
    try:
        started = glfw.init()
    except glfw.GLFWError as exc:
        return f"cannot open a window on this display ({exc})"
    finally:
        glfw.ERROR_REPORTING = reporting
    return None if started else "cannot open a window on this display (GLFW did not start)"


class WindowClosed(Exception):
    """The user closed the viewer window."""


class _Window:
    """A `video.Sink` drawing into the passive viewer, paced to the wall clock."""

    def __init__(self, handle: Handle, env: ArmEnv, speed: float) -> None:
        from minarm_mj.marks import PathMarks

        self.handle, self.env, self.speed = handle, env, speed
        self.marks = PathMarks(env.scene)
        self.caption: list[str] = []
        self.progress: float | None = None
        self.period = env.sim.control_period / speed  # wall seconds per control tick
        self.tip = env.scene.data.site_xpos[env.scene.tip_site_id]
        self.clock = 0.0  # wall seconds the played sequence should have taken so far
        self.shown = -math.inf
        self.text = ""
        self.t0 = time.perf_counter()

    def tick(self) -> None:
        self.marks.add_tip(self.tip)
        self.clock += self.period
        self._pace()

    def hold(self, seconds: float) -> None:
        end = self.clock + seconds / self.speed
        while self.clock < end:
            self.clock = min(end, self.clock + 1 / REDRAW_HZ)
            self._pace()

    def _pace(self) -> None:
        if self.clock - self.shown >= 1 / REDRAW_HZ:
            self.show()
        ahead = self.t0 + self.clock - time.perf_counter()
        if ahead > 0:
            time.sleep(ahead)

    def show(self) -> None:
        handle = self.handle
        if not handle.is_running():
            raise WindowClosed
        with handle.lock():
            az = math.radians(handle.cam.azimuth)
            scn = handle.user_scn
            scn.ngeom = 0
            self.marks.draw(scn, np.array([math.sin(az), -math.cos(az), 0.0]))
        text = "\n".join(self.caption)
        if text != self.text:  # set_texts takes the viewer's lock itself
            handle.set_texts((FONT, mujoco.mjtGridPos.mjGRID_TOPLEFT, text, ""))
            self.text = text
        handle.sync()
        self.shown = self.clock


def _open_window(scene: Scene) -> Handle:
    """The passive viewer's window, or a one-line error. launch_passive waits for a handle
    its window thread sends once the window is up, forever if that thread dies: wait for it
    here with a deadline instead."""
    import mujoco.viewer  # imports GLFW, which complains when there is no display

    handles: list[Handle] = []
    errors: list[Exception] = []

    def launch() -> None:
        try:
            handles.append(
                mujoco.viewer.launch_passive(
                    scene.model, scene.data, show_left_ui=False, show_right_ui=False
                )
            )
        except Exception as exc:  # GLFW cannot reach the display, no GLX, ...
            errors.append(exc)

    thread = threading.Thread(target=launch, name="open-viewer", daemon=True)
    thread.start()
    thread.join(OPEN_TIMEOUT)
    if not handles:
        reason = errors[0] if errors else f"no window within {OPEN_TIMEOUT:g} s"
        raise UsageError(f"cannot open a viewer window ({reason})")
    return handles[0]


def _start_camera(handle: Handle, scene: Scene) -> None:
    """Point the viewer's free camera where the `arm` camera looks, once the window exists
    (the viewer sets its own camera when it has loaded the model)."""
    deadline = time.perf_counter() + 10.0
    while handle.viewport is None and handle.is_running() and time.perf_counter() < deadline:
        handle.sync()
        time.sleep(0.02)
    viewport = handle.viewport
    aspect = viewport.width / max(1, viewport.height) if viewport is not None else 16 / 9
    scene.frame_camera(ARM, aspect)
    lookat, distance, azimuth, elevation = free_camera(scene.model, scene.data, ARM)
    with handle.lock():
        handle.cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        handle.cam.lookat[:] = lookat
        handle.cam.distance, handle.cam.azimuth, handle.cam.elevation = (
            distance,
            azimuth,
            elevation,
        )


def run(args: argparse.Namespace) -> int:
    problem = display_error()
    if problem:
        raise UsageError(problem)
    board, start, arm = load_run(args.run_dir)
    selection = select_clips(
        args.run_dir, args.episodes, board, start, speed=args.speed, max_seconds=math.inf
    )
    if args.hold is not None and not (math.isfinite(args.hold) and args.hold >= 0):
        raise UsageError(f"--hold must be >= 0 seconds, got {args.hold:g}")

    from minarm_mj.arm_env import ArmEnv
    from minarm_mj.video import play_clips

    env = ArmEnv(board, arm["v_b"], move_time=arm["move_time"], control_hz=arm["control_hz"])
    scene = env.scene
    before = set(threading.enumerate())
    handle = _open_window(scene)
    viewer_threads = set(threading.enumerate()) - before
    moves = []
    closed = False
    try:
        _start_camera(handle, scene)
        window = _Window(handle, env, selection.speed)
        env.on_tick = window.tick
        try:
            moves = play_clips(env, selection.clips, window, selection.banner)
            print(
                f"minarm view: played {len(selection.clips)} clip(s)", file=sys.stderr, flush=True
            )
            deadline = math.inf if args.hold is None else time.perf_counter() + args.hold
            while time.perf_counter() < deadline:
                window.show()
                time.sleep(1 / REDRAW_HZ)
        except WindowClosed:
            closed = True
    finally:
        env.on_tick = None
        handle.close()
        # The window's thread tears down its GL context after close(); exiting before it
        # is done races GLFW's exit handler (a segfault), so wait for it.
        for thread in viewer_threads:
            thread.join(timeout=10)
    if args.json:
        doc = {
            "window_closed_by_user": closed,
            "episodes": [
                {
                    "title": clip.title,
                    "commanded": [m.commanded for m in clip_moves],
                    "touched": [m.touched for m in clip_moves],
                }
                for clip, clip_moves in zip(selection.clips, moves, strict=False)
            ],
        }
        print(json.dumps(doc))
    return 0
