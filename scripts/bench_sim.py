"""Benchmark the MuJoCo back end: prints one JSON document (stdout) and a table (stderr).

- Cell moves: wall time per real action (ArmEnv.step on random cells, median over several
  runs), simulated time per move, real-time factor, and misses / wrong cells seen.
- mj_step rate of the scene (steps per second of wall time, nstep batches).
- Rendering with the default video settings (no MSAA, no shadows): frames per second at
  640 x 480 and 1280 x 720.
- Encoding: libx264 (crf 23, veryfast, yuv420p) frames per second at 720p.
- The whole pipeline (simulate, render, overlay, encode) of a 10-move sequence at 720p,
  against the video's own length (real time, including the 0.5 s and 1 s still frames at
  its start and end), and its size in kB per second of video.
- A 720p video of config A's optimal (greedy) sequence: kB per second of video.

Timings are wall-clock medians on whatever machine runs this; quote them with its load.
"""

from __future__ import annotations

import argparse
import json
import os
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
from minarm_mj.video import Clip, VideoSettings, make_video_renderer, open_writer, render_clips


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


def bench_render(env: ArmEnv, width: int, height: int, frames: int) -> float:
    renderer = make_video_renderer(env, VideoSettings(width, height))
    try:
        data = env.scene.data
        renderer.update_scene(data, camera="overview")
        renderer.render()  # first frame builds the context's buffers
        t0 = time.perf_counter()
        for i in range(frames):
            data.qpos[0] = 0.01 * i  # a changing pose, as in a video
            mujoco.mj_kinematics(env.scene.model, data)
            renderer.update_scene(data, camera="overview")
            renderer.render()
        return frames / (time.perf_counter() - t0)
    finally:
        renderer.close()


def bench_encode(env: ArmEnv, frames: int) -> float:
    settings = VideoSettings(1280, 720)
    renderer = make_video_renderer(env, settings)
    images = []
    for i in range(30):
        env.scene.data.qpos[0] = 0.02 * i
        mujoco.mj_kinematics(env.scene.model, env.scene.data)
        renderer.update_scene(env.scene.data, camera="overview")
        images.append(renderer.render().copy())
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


def bench_greedy_video(env: ArmEnv) -> dict[str, Any]:
    """Config A's optimal path (what a trained run's greedy video shows) at 720p."""
    start = env.board.reset(env.board.index(*CONFIG_A_START))
    with tempfile.TemporaryDirectory() as tmp:
        r = render_clips(env, [Clip("GREEDY", start, actions=[7, 4, 3, 0])], Path(tmp) / "g.mp4")
    return {"video_s": r.seconds, "bytes": r.bytes, "kB_per_video_s": r.kb_per_s}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats (a smoke run)")
    args = parser.parse_args()
    runs, repeats = (3, 1) if args.quick else (7, 3)
    env = ArmEnv(Board.from_spec(CONFIG_A_SPEC))
    doc: dict[str, Any] = {"machine": {"cpus": os.cpu_count(), "load": os.getloadavg()}}
    doc["moves"] = bench_moves(env, runs, 50 if args.quick else 200)
    doc["mj_step"] = bench_mj_step(env, 5 if args.quick else 15)
    n = 60 if args.quick else 200
    doc["render_fps"] = {
        "640x480": statistics.median(bench_render(env, 640, 480, n) for _ in range(repeats)),
        "1280x720": statistics.median(bench_render(env, 1280, 720, n) for _ in range(repeats)),
    }
    doc["encode_fps_720p"] = statistics.median(bench_encode(env, 300) for _ in range(repeats))
    doc["pipeline_720p"] = bench_pipeline(repeats)
    doc["greedy_video_720p"] = bench_greedy_video(env)
    print(json.dumps(doc, indent=2))
    m, p = doc["moves"], doc["pipeline_720p"]
    rows = [
        ("wall per real action", f"{m['wall_ms_per_action_median']:.2f} ms"),
        ("real-time factor", f"{m['real_time_factor']:.0f}x"),
        ("misses / wrong cells", f"{m['misses']} / {m['wrong_cells']} of {m['moves']}"),
        ("mj_step rate", f"{doc['mj_step']['mj_steps_per_s_median'] / 1e3:.0f} k/s"),
        ("render 640x480", f"{doc['render_fps']['640x480']:.0f} fps"),
        ("render 1280x720", f"{doc['render_fps']['1280x720']:.0f} fps"),
        ("encode 720p", f"{doc['encode_fps_720p']:.0f} fps"),
        ("10-move video 720p", f"{p['wall_s_median']:.2f} s for {p['video_s']:.1f} s video"),
        ("  vs real time", f"{p['x_real_time']:.2f}x, {p['kB_per_video_s']:.1f} kB/s"),
        ("greedy video 720p", f"{doc['greedy_video_720p']['kB_per_video_s']:.1f} kB/s"),
    ]
    for name, value in rows:
        print(f"{name:24s} {value}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
