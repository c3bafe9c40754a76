"""Benchmark the MuJoCo back end: prints one JSON document (stdout) and a table (stderr).

- Cell moves: wall time per real action (ArmEnv.step on random cells, median over several
  runs), simulated time per move, real-time factor, and misses / wrong cells seen.
- mj_step rate of the scene (steps per second of wall time, nstep batches).
- Frames: frames per second of the video frame maker with the path drawn and the caption,
  fast and high quality (4x MSAA + shadows) at 640 x 480 and 1280 x 720, and the split
  layout at 1280 x 720, the arm moving from frame to frame: as videos make them (only what
  changed is rendered again) and, as the baseline, with every pixel rendered every frame
  (the two alternate); the bare renderer (no marks, no caption) too.
- Encoding: libx264 (crf 23, veryfast, yuv420p) frames per second at 720p.
- The whole pipeline (simulate, render, marks, caption, encode) of a 10-move sequence at
  720p, against the video's own length, and its size in kB per second of video.
- The acceptance videos, made by `minarm render` on a run of `minarm train`'s defaults
  (1000 real actions, the run `minarm run` makes): its greedy sequence at 720p in fast and
  high quality and in the split layout (x real time = video seconds / wall seconds, kB per
  second of video, CPU seconds of this process and ffmpeg per second of video, and the
  ceiling that sets: this machine's cores over those CPU seconds, the speed it would reach
  were every core free and busy), and the default time-lapse of all its episodes (length
  in seconds).

Timings are wall-clock medians on whatever machine runs this; quote them with its load.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

# isort: off
import minarm_mj  # noqa: F401  (chooses MUJOCO_GL before mujoco is imported)

# isort: on
import mujoco
import numpy as np

from learning.board import CONFIG_A_SPEC, CONFIG_A_START, Board
from minarm_mj.arm_env import ArmEnv
from minarm_mj.cli import main as main_cli
from minarm_mj.frames import Curve, Frames
from minarm_mj.marks import PathMarks
from minarm_mj.render import make_renderer, render_rgb
from minarm_mj.scene import CAMERA
from minarm_mj.video import Clip, VideoSettings, open_writer, render_clips


def bench_moves(env: ArmEnv, runs: int, moves: int) -> dict[str, Any]:
    rng = np.random.default_rng(0)
    per_run, sim_per_move, misses, wrong = [], [], 0, 0
    for _ in range(runs):
        env.reset(env.board.reset(int(rng.integers(env.board.n_cells))))
        cells = rng.integers(env.board.n_cells, size=moves).tolist()
        t0 = time.perf_counter()
        for c in cells:
            env.step(int(c))
            move = env.last_move
            assert move is not None
            sim_per_move.append(move.move_time)
            misses += move.touched is None
            wrong += move.touched is not None and move.touched != c
        per_run.append((time.perf_counter() - t0) / moves)
    wall = statistics.median(per_run)
    sim = statistics.median(sim_per_move)
    return {
        "moves": runs * moves,
        "wall_ms_per_action_median": 1e3 * wall,
        "wall_ms_per_action_runs": [round(1e3 * w, 3) for w in per_run],
        "sim_s_per_move_median": sim,
        "real_time_factor": sim / wall,
        "misses": misses,
        "wrong_cells": wrong,
    }


def bench_mj_step(env: ArmEnv, repeats: int) -> dict[str, Any]:
    model, data = env.scene.model, env.scene.data
    env.sim.rest_above(0)
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        mujoco.mj_step(model, data, nstep=5000)
        rates.append(5000 / (time.perf_counter() - t0))
    return {"mj_steps_per_s_median": statistics.median(rates)}


def bench_frames(
    env: ArmEnv,
    width: int,
    height: int,
    frames: int,
    *,
    quality: str = "fast",
    whole: bool = False,
    **kw: Any,
) -> float:
    """Frames per second of `Frames.render` (the views, a drawn path and the caption);
    `whole`: every pixel rendered every frame, not only what changed."""
    view = Frames(env.scene, width, height, quality=quality, **kw)
    marks = PathMarks(env.scene)
    marks.reset(6)
    for a, b in ((6, 7), (7, 4), (4, 3)):
        marks.add_step(a, b, wasted=False)
    caption = ["GREEDY POLICY AFTER 1000 REAL ACTIONS", "STEP 4: (1, 1) -> (0, 0)   BLACK LEFT 1"]
    data = env.scene.data
    try:
        view.render(marks, caption, 500.0)  # the first frame builds the context's buffers
        t0 = time.perf_counter()
        for i in range(frames):
            data.qpos[0] = 0.01 * i  # a changing pose, as in a video
            mujoco.mj_kinematics(env.scene.model, data)
            marks.add_tip(data.site_xpos[env.scene.tip_site_id])
            view.render(marks, caption, 500.0, whole=whole)
        return frames / (time.perf_counter() - t0)
    finally:
        view.close()


def bench_bare_render(env: ArmEnv, width: int, height: int, frames: int) -> float:
    """The baseline: the renderer alone, no marks, no caption."""
    renderer = make_renderer(env.scene, width, height)
    try:
        data = env.scene.data
        render_rgb(env.scene, renderer, CAMERA)
        t0 = time.perf_counter()
        for i in range(frames):
            data.qpos[0] = 0.01 * i
            mujoco.mj_kinematics(env.scene.model, data)
            render_rgb(env.scene, renderer, CAMERA)
        return frames / (time.perf_counter() - t0)
    finally:
        renderer.close()


def bench_encode(env: ArmEnv, frames: int) -> float:
    settings = VideoSettings(1280, 720)
    renderer = make_renderer(env.scene, 1280, 720)
    images = []
    for i in range(30):
        env.scene.data.qpos[0] = 0.02 * i
        mujoco.mj_kinematics(env.scene.model, env.scene.data)
        images.append(render_rgb(env.scene, renderer, CAMERA).copy())
    renderer.close()
    with tempfile.TemporaryDirectory() as tmp:
        writer = open_writer(Path(tmp) / "e.mp4", settings)
        t0 = time.perf_counter()
        for i in range(frames):
            writer.send(images[i % len(images)])
        writer.close()
        return frames / (time.perf_counter() - t0)


def bench_pipeline(repeats: int) -> dict[str, Any]:
    """10 moves that never finish the episode: every cell black, some pressed twice."""
    board = Board.from_spec("BB/BB/BB/BB")
    env = ArmEnv(board)
    start = board.reset(board.index(*CONFIG_A_START))
    cells = [7, 7, 4, 4, 3, 3, 0, 0, 1, 2]
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeats):
            clip = Clip("BENCH", start, actions=cells)
            results.append(render_clips(env, [clip], Path(tmp) / "p.mp4", VideoSettings()))
    walls = [r.wall_s for r in results]
    r = results[0]
    assert sum(len(m) for m in r.moves) == len(cells)
    return {
        "moves": len(cells),
        "video_s": r.seconds,
        "frames": r.frames,
        "wall_s_median": statistics.median(walls),
        "x_real_time": r.seconds / statistics.median(walls),
        "kB_per_video_s": r.kb_per_s,
    }


def cli_json(argv: list[str]) -> dict[str, Any]:
    """Run a `minarm` command with --json in this process; its document."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main_cli([*argv, "--json"])
    if code != 0:
        raise RuntimeError(f"minarm {' '.join(argv)} exited {code}")
    return json.loads(buf.getvalue())


def cpu_seconds() -> float:
    """CPU seconds of this process (all threads) and of its finished children (ffmpeg)."""
    own, kids = (
        resource.getrusage(resource.RUSAGE_SELF),
        resource.getrusage(resource.RUSAGE_CHILDREN),
    )
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def bench_videos(run_dir: Path, out: Path, repeats: int) -> dict[str, Any]:
    """`minarm render` of the run's greedy sequence at 720p: fast, high, split."""
    results: dict[str, Any] = {}
    for name, extra in (
        ("fast", []),
        ("high", ["--quality", "high"]),
        ("split", ["--layout", "split"]),
    ):
        docs, cpu = [], []
        for i in range(repeats):
            c0 = cpu_seconds()
            docs.append(
                cli_json(["render", str(run_dir), "--out", str(out / f"{name}{i}.mp4"), *extra])
            )
            cpu.append(cpu_seconds() - c0)
        walls = [d["wall_s"] for d in docs]
        video_s = docs[0]["video_s"]
        cpu_per_s = statistics.median(cpu) / video_s
        results[name] = {
            "video_s": video_s,
            "frames": docs[0]["frames"],
            "wall_s_runs": [round(w, 3) for w in walls],
            "wall_s_median": statistics.median(walls),
            "x_real_time": video_s / statistics.median(walls),
            "kB_per_video_s": docs[0]["kB_per_video_s"],
            "cpu_s_median": statistics.median(cpu),
            "cpu_s_per_video_s": cpu_per_s,
            "x_real_time_ceiling": (os.cpu_count() or 1) / cpu_per_s,
        }
    return results


def bench_timelapse(run_dir: Path, out: Path) -> dict[str, Any]:
    """The default time-lapse of every episode of the run (`--episodes all`)."""
    c0 = cpu_seconds()
    doc = cli_json(["render", str(run_dir), "--episodes", "all", "--out", str(out / "all.mp4")])
    return {
        "episodes_in_run": int(doc["episodes"][0]["title"].split(" OF ")[1]),
        "episodes_shown": len(doc["episodes"]),
        "speed": doc["speed"],
        "banner": doc["banner"],
        "video_s": doc["video_s"],
        "arm_s": doc["arm_s"],
        "wall_s": doc["wall_s"],
        "cpu_s": cpu_seconds() - c0,
        "kB_per_video_s": doc["kB_per_video_s"],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats (a smoke run)")
    args = parser.parse_args()
    runs, repeats = (3, 1) if args.quick else (7, 3)
    env = ArmEnv(Board.from_spec(CONFIG_A_SPEC))
    doc: dict[str, Any] = {"machine": {"cpus": os.cpu_count(), "load_start": os.getloadavg()}}
    doc["moves"] = bench_moves(env, runs, 50 if args.quick else 200)
    doc["mj_step"] = bench_mj_step(env, 5 if args.quick else 15)
    n = 40 if args.quick else 120

    def median_fps(fn: Any, *a: Any, **kw: Any) -> float:
        return statistics.median(fn(env, *a, **kw) for _ in range(repeats))

    def changed_and_whole(*a: Any, **kw: Any) -> tuple[float, float]:
        """Medians of frames made as videos make them and of whole renders, alternated."""
        runs = [
            (bench_frames(env, *a, **kw), bench_frames(env, *a, whole=True, **kw))
            for _ in range(repeats)
        ]
        return statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs)

    doc["frames_fps"] = {"bare_1280x720": median_fps(bench_bare_render, 1280, 720, n)}
    for name, size, kw in (
        ("fast_640x480", (640, 480), {}),
        ("fast_1280x720", (1280, 720), {}),
        ("high_640x480", (640, 480), {"quality": "high"}),
        ("high_1280x720", (1280, 720), {"quality": "high"}),
        ("split_1280x720", (1280, 720), {"layout": "split", "curve": _demo_curve()}),
    ):
        changed, whole = changed_and_whole(*size, n, **kw)
        doc["frames_fps"][name] = changed
        doc["frames_fps"][f"{name}_whole"] = whole
    doc["encode_fps_720p"] = statistics.median(bench_encode(env, 300) for _ in range(repeats))
    doc["pipeline_720p"] = bench_pipeline(repeats)
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        t0 = time.perf_counter()
        train = cli_json(["train", "--out", str(run_dir), "--no-plots"])
        doc["trained_run"] = {
            "real_actions": train["real_actions"],
            "episodes": train["episodes"],
            "greedy_optimal": train["greedy_optimal"],
            "wall_s": time.perf_counter() - t0,
        }
        doc["greedy_video_720p"] = bench_videos(run_dir, Path(tmp), repeats)
        doc["timelapse_720p"] = bench_timelapse(run_dir, Path(tmp))
    doc["machine"]["load_end"] = os.getloadavg()
    g, t, f = doc["greedy_video_720p"], doc["timelapse_720p"], doc["frames_fps"]
    doc["acceptance"] = {
        "greedy_fast_x_real_time >= 2": g["fast"]["x_real_time"] >= 2,
        "greedy_fast_kB_per_s <= 50": g["fast"]["kB_per_video_s"] <= 50,
        "greedy_high_x_real_time >= 1": g["high"]["x_real_time"] >= 1,
        "timelapse_1000_actions_s <= 60": t["video_s"] <= 60,
    }
    print(json.dumps(doc, indent=2))
    m, p = doc["moves"], doc["pipeline_720p"]
    rows = [
        ("wall per real action", f"{m['wall_ms_per_action_median']:.2f} ms"),
        ("real-time factor", f"{m['real_time_factor']:.0f}x"),
        ("misses / wrong cells", f"{m['misses']} / {m['wrong_cells']} of {m['moves']}"),
        ("mj_step rate", f"{doc['mj_step']['mj_steps_per_s_median'] / 1e3:.0f} k/s"),
        *((f"frames {k}", f"{v:.0f} fps") for k, v in f.items()),
        ("encode 720p", f"{doc['encode_fps_720p']:.0f} fps"),
        ("10-move video 720p", f"{p['wall_s_median']:.2f} s for {p['video_s']:.1f} s video"),
        ("  vs real time", f"{p['x_real_time']:.2f}x, {p['kB_per_video_s']:.1f} kB/s"),
        *(
            (
                f"greedy video {k}",
                f"{v['x_real_time']:.2f}x real time, {v['kB_per_video_s']:.1f} kB/s, "
                f"{v['cpu_s_per_video_s']:.2f} CPU s per s (ceiling "
                f"{v['x_real_time_ceiling']:.2f}x)",
            )
            for k, v in g.items()
        ),
        (
            "time-lapse (all)",
            f"{t['video_s']:.1f} s of video, {t['episodes_shown']} of "
            f"{t['episodes_in_run']} episodes at {t['speed']:g}x",
        ),
        (
            "load (1 min) start/end",
            f"{doc['machine']['load_start'][0]:.2f} / {doc['machine']['load_end'][0]:.2f}",
        ),
    ]
    for name, value in rows:
        print(f"{name:24s} {value}", file=sys.stderr)
    return 0


def _demo_curve() -> Curve:
    x = np.arange(10, 1010, 10, dtype=float)
    return Curve(x, 1 + 3 * np.exp(-x / 300), 4 * np.exp(-x / 300))


if __name__ == "__main__":
    sys.exit(main())
