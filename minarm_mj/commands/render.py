"""`minarm render`: an MP4 (and a PNG of its last frame) of what a run learned.

`greedy` plays the trained agent's greedy policy on the simulated arm from the run's start
state (for a random-starts run: the start of its last episode). `first`, `last`, `all` or
episode numbers replay recorded training episodes from moves.csv (MuJoCo runs only): each
episode starts with a full physics reset, as in training, so a replay touches what the
training moves touched; any difference is counted in the summary, not hidden.

`all` makes a time-lapse of training: moves play `--speed` times faster (8x unless told;
frames are dropped, the physics is the same) and, when every episode would not fit in
`--max-seconds` (60 s), episodes are sampled evenly (first and last always in) and the
caption says how many were kept.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from learning.board import Board, State
from learning.runs import (
    CONFIG,
    EPISODES,
    SUMMARY,
    EpisodeRecord,
    RunFolderError,
    load_agent,
    read_config,
    read_episodes,
    read_json,
)
from minarm_mj.cameras import ARM, BOARD, OVERVIEW
from minarm_mj.cli import UsageError
from minarm_mj.frames import LAYOUTS
from minarm_mj.render import QUALITIES
from minarm_mj.video import MAX_SPEED, Clip, VideoSettings, clip_seconds

NAME = "render"
HELP = "Render a run folder's greedy sequence or training episodes to MP4 (+ PNG)."
TIMELAPSE_SPEED = 8.0  # default --speed when the list holds `all`
MAX_SECONDS = 60.0  # default --max-seconds


def add_clip_arguments(parser: argparse.ArgumentParser) -> None:
    """RUN_DIR and --episodes, as `render` and `view` take them."""
    parser.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="run folder of minarm train")
    parser.add_argument(
        "--episodes",
        default="greedy",
        metavar="LIST",
        help="comma list of greedy, first, last, all or episode numbers (default greedy)",
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_clip_arguments(parser)
    parser.add_argument(
        "--out", type=Path, metavar="FILE.mp4", help="video to write (default RUN_DIR/NAME.mp4)"
    )
    parser.add_argument("--size", default="1280x720", metavar="WxH", help="frame size (1280x720)")
    parser.add_argument("--fps", type=int, default=30, help="frames per second (default 30)")
    parser.add_argument(
        "--quality",
        choices=QUALITIES,
        default="fast",
        help="fast: no MSAA, no shadows (CPU-friendly, default); high: 4x MSAA and shadows",
    )
    parser.add_argument(
        "--layout",
        choices=LAYOUTS,
        default="single",
        help="single: one camera (default); split: whole arm, board from above, learning curve",
    )
    parser.add_argument(
        "--camera",
        choices=(OVERVIEW, ARM, BOARD),
        default=OVERVIEW,
        help="camera of the single layout (default overview: the board and the pointer)",
    )
    parser.add_argument(
        "--speed",
        type=float,
        metavar="K",
        help=f"moves K times faster, frames dropped (default 1; {TIMELAPSE_SPEED:g} with all)",
    )
    parser.add_argument(
        "--max-seconds",
        type=float,
        default=MAX_SECONDS,
        metavar="S",
        help=f"all: sample episodes evenly to keep the video under S seconds ({MAX_SECONDS:g})",
    )
    parser.add_argument(
        "--png", type=Path, metavar="FILE.png", help="last frame (default: the video's name)"
    )
    parser.add_argument("--crf", type=int, default=23, help="x264 quality, lower is better (23)")
    parser.add_argument("--json", action="store_true", help="print a JSON summary")


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--size must be WxH, e.g. 1280x720, got {text!r}") from None
    return w, h


@dataclass(frozen=True)
class Selection:
    """The clips to play, and what a time-lapse left out (a caption line), if anything."""

    clips: list[Clip]
    banner: str | None
    speed: float


def select_clips(
    run_dir: Path,
    spec: str,
    board: Board,
    start: State | None,
    *,
    speed: float | None = None,
    fps: int = 30,
    max_seconds: float = MAX_SECONDS,
) -> Selection:
    """Clips for a comma list of greedy, first, last, all or episode numbers."""
    tokens = [t.strip().lower() for t in spec.split(",") if t.strip()]
    if not tokens:
        raise UsageError("--episodes is empty")
    if speed is None:
        speed = TIMELAPSE_SPEED if "all" in tokens else 1.0
    if not (math.isfinite(speed) and 1.0 <= speed <= MAX_SPEED):
        raise UsageError(f"--speed must lie in 1..{MAX_SPEED:g}, got {speed:g}")
    if not max_seconds > 0:  # inf keeps every episode; NaN fails here too
        raise UsageError(f"--max-seconds must be positive, got {max_seconds:g}")
    records: list[EpisodeRecord] | None = None
    table = None
    clips: list[Clip] = []
    banner = f"TIME-LAPSE {speed:g}X" if speed > 1 else None
    for token in tokens:
        if token == "greedy":
            clips.append(_greedy(run_dir, board, start))
            continue
        if records is None:
            from minarm_mj.moves import MOVES, read_moves

            if not (run_dir / MOVES).exists():
                raise UsageError(f"{run_dir} has no moves record (not a MuJoCo run)")
            records = read_episodes(run_dir / EPISODES)
            table = read_moves(run_dir / MOVES)
        if not records:
            raise UsageError(f"{run_dir} has no recorded episodes")
        if token == "all":
            durations = [
                clip_seconds(table.move_time[table.episode == r.episode].tolist(), speed, fps)
                for r in records
            ]
            chosen = sample_evenly(durations, max_seconds)
            kept = "ALL" if len(chosen) == len(records) else f"{len(chosen)} OF"
            banner = f"TIME-LAPSE {speed:g}X: {kept} {len(records)} EPISODES"
            if len(chosen) < len(records):
                banner += ", EVENLY SAMPLED"
        elif token in ("first", "last"):
            chosen = [0 if token == "first" else len(records) - 1]
        elif token.isdigit():
            chosen = [int(token)]
        else:
            raise UsageError(f"--episodes: unknown item {token!r}")
        for e in chosen:
            if not 0 <= e < len(records):
                raise UsageError(f"--episodes: the run has episodes 0..{len(records) - 1}, not {e}")
            r = records[e]
            actions = table.episode_actions(r.episode)
            clips.append(
                Clip(
                    f"EPISODE {r.episode} OF {len(records)}",
                    State(r.start_position, r.start_black),
                    actions=actions,
                    real_actions=r.real_actions - len(actions),
                    counting=True,
                    recorded=table.touched[table.episode == r.episode].tolist(),
                )
            )
    return Selection(clips, banner, speed)


def sample_evenly(durations: list[float], budget: float) -> list[int]:
    """The most episodes, evenly spread over the run (first and last always in), whose
    durations add up to at most `budget` seconds; at least the first and the last."""
    n = len(durations)
    cost = np.asarray(durations, dtype=float)

    def pick(k: int) -> np.ndarray:
        return np.unique(np.round(np.linspace(0, n - 1, k)).astype(int))

    lo, hi = min(n, 2), n  # the answer lies in [lo, hi]
    if cost[pick(hi)].sum() <= budget:
        return pick(hi).tolist()
    while hi - lo > 1:  # the total grows (almost) with k; bisect, then step down if needed
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if cost[pick(mid)].sum() <= budget else (lo, mid)
    k = lo
    while k > 2 and cost[pick(k)].sum() > budget:
        k -= 1
    return pick(k).tolist()


def _greedy(run_dir: Path, board: Board, start: State | None) -> Clip:
    agent, _ = load_agent(run_dir)
    if start is None:  # random starts: the start of the last episode
        recs = read_episodes(run_dir / EPISODES)
        if not recs:
            raise UsageError(f"{run_dir} has no episode to take a start state from")
        start = State(recs[-1].start_position, recs[-1].start_black)
    trained = None
    if (run_dir / SUMMARY).exists():
        trained = read_json(run_dir / SUMMARY).get("real_actions")
    return Clip(
        "GREEDY POLICY",
        start,
        policy=agent.greedy_action,
        real_actions=trained if isinstance(trained, int) else None,
        max_steps=4 * board.n_cells,
    )


def _run_settings(path: Path, config: dict[str, Any]) -> tuple[Board, State | None, dict[str, Any]]:
    """Board, fixed start and arm settings from a run's config, or a one-line error."""
    try:
        board = Board.from_spec(str(config["board"]))
        start = config.get("start")
        if start is not None:
            row, col = start
            start = board.reset(board.index(int(row), int(col)))
        v_b = config.get("v_b")
        arm = {
            "v_b": None if v_b is None else float(v_b),
            "move_time": float(config.get("move_time", 1.0)),
            "control_hz": float(config.get("control_hz", 100.0)),
        }
    except (KeyError, TypeError, ValueError) as exc:
        raise RunFolderError(f"{path}: bad board, start or arm settings ({exc})") from None
    return board, start, arm


def load_run(run_dir: Path) -> tuple[Board, State | None, dict[str, Any]]:
    """Board, fixed start and arm settings of a run folder, or a one-line error."""
    if not (run_dir / CONFIG).is_file():
        raise UsageError(f"{run_dir}: not a run folder (no {CONFIG})")
    return _run_settings(run_dir / CONFIG, read_config(run_dir))


def run(args: argparse.Namespace) -> int:
    from minarm_mj.arm_env import ArmEnv
    from minarm_mj.frames import Curve
    from minarm_mj.video import render_clips

    width, height = parse_size(args.size)
    board, start, arm = load_run(args.run_dir)
    selection = select_clips(
        args.run_dir,
        args.episodes,
        board,
        start,
        speed=args.speed,
        fps=args.fps,
        max_seconds=args.max_seconds,
    )
    settings = VideoSettings(
        width,
        height,
        args.fps,
        crf=args.crf,
        quality=args.quality,
        camera=args.camera,
        layout=args.layout,
        speed=selection.speed,
    )
    clips = selection.clips
    name = "greedy" if args.episodes.strip().lower() == "greedy" else "episodes"
    out = args.out if args.out is not None else args.run_dir / f"{name}.mp4"
    if out.suffix.lower() != ".mp4":
        raise UsageError(f"--out must end in .mp4, got {out}")
    if args.png is not None and args.png.suffix.lower() != ".png":
        raise UsageError(f"--png must end in .png, got {args.png}")
    curve = None
    if args.layout == "split":
        curve = Curve.from_records(read_episodes(args.run_dir / EPISODES))
    env = ArmEnv(board, arm["v_b"], move_time=arm["move_time"], control_hz=arm["control_hz"])
    result = render_clips(
        env, clips, out, settings, curve=curve, banner=selection.banner, png=args.png
    )
    off_target = sum(m.touched != m.commanded for moves in result.moves for m in moves)
    replay_differs = sum(
        [-1 if m.touched is None else m.touched for m in moves] != list(clip.recorded)
        for clip, moves in zip(clips, result.moves, strict=True)
        if clip.recorded is not None
    )
    doc = {
        "video": str(result.path),
        "png": str(result.png),
        "frames": result.frames,
        "size": [width, height],
        "fps": args.fps,
        "layout": args.layout,
        "quality": args.quality,
        "speed": selection.speed,
        "banner": selection.banner,
        "video_s": result.seconds,
        "arm_s": sum(m.move_time for moves in result.moves for m in moves),
        "wall_s": result.wall_s,
        "x_real_time": result.seconds / result.wall_s,
        "kB_per_video_s": result.kb_per_s,
        "episodes": [
            {
                "title": clip.title,
                "commanded": [m.commanded for m in moves],
                "touched": [m.touched for m in moves],
            }
            for clip, moves in zip(clips, result.moves, strict=True)
        ],
        "moves_off_target": off_target,  # misses and wrong cells while rendering
        "replays_differing_from_training": replay_differs,
    }
    if args.json:
        print(json.dumps(doc))
    else:
        print(
            f"wrote {result.path} ({result.frames} frames, {result.seconds:.1f} s, "
            f"{result.kb_per_s:.1f} kB/s) and {result.png}",
            file=sys.stderr,
        )
    return 0
