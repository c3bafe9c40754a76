"""`minarm render`: an MP4 (and a PNG of its last frame) of what a run learned.

`greedy` plays the trained agent's greedy policy on the simulated arm from the run's start
state (for a random-starts run: the start of its last episode). `first`, `last`, `all` or
episode numbers replay recorded training episodes from moves.csv (MuJoCo runs only): each
episode starts with a full physics reset, as in training, so a replay touches what the
training moves touched; any difference is counted in the summary, not hidden.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from learning.board import Board, State
from learning.runs import (
    CONFIG,
    EPISODES,
    SUMMARY,
    RunFolderError,
    load_agent,
    read_config,
    read_episodes,
    read_json,
)
from minarm_mj.cli import UsageError
from minarm_mj.video import QUALITIES, Clip, VideoSettings

NAME = "render"
HELP = "Render a run folder's greedy sequence or training episodes to MP4 (+ PNG)."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="run folder of minarm train")
    parser.add_argument(
        "--out", type=Path, metavar="FILE.mp4", help="video to write (default RUN_DIR/NAME.mp4)"
    )
    parser.add_argument("--size", default="1280x720", metavar="WxH", help="frame size (1280x720)")
    parser.add_argument(
        "--episodes",
        default="greedy",
        metavar="LIST",
        help="comma list of greedy, first, last, all or episode numbers (default greedy)",
    )
    parser.add_argument("--fps", type=int, default=30, help="frames per second (default 30)")
    parser.add_argument(
        "--quality",
        choices=QUALITIES,
        default="fast",
        help="fast: no MSAA, no shadows (CPU-friendly, default); high: 4x MSAA and shadows",
    )
    parser.add_argument("--crf", type=int, default=23, help="x264 quality, lower is better (23)")
    parser.add_argument("--json", action="store_true", help="print a JSON summary")


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--size must be WxH, e.g. 1280x720, got {text!r}") from None
    return w, h


def _clips(args: argparse.Namespace, board: Board, start: State | None) -> list[Clip]:
    tokens = [t.strip().lower() for t in args.episodes.split(",") if t.strip()]
    if not tokens:
        raise UsageError("--episodes is empty")
    run_dir: Path = args.run_dir
    records = None
    moves = None

    def recorded() -> tuple[list[Any], Any]:
        nonlocal records, moves
        if records is None:
            from minarm_mj.moves import MOVES, read_moves

            if not (run_dir / MOVES).exists():
                raise UsageError(f"{run_dir} has no moves record (not a MuJoCo run)")
            records = read_episodes(run_dir / EPISODES)
            moves = read_moves(run_dir / MOVES)
        return records, moves

    clips: list[Clip] = []
    for token in tokens:
        if token == "greedy":
            clips.append(_greedy(run_dir, board, start))
            continue
        recs, table = recorded()
        if token == "all":
            chosen = list(range(len(recs)))
        elif token in ("first", "last"):
            chosen = [0 if token == "first" else len(recs) - 1]
        elif token.isdigit():
            chosen = [int(token)]
        else:
            raise UsageError(f"--episodes: unknown item {token!r}")
        for e in chosen:
            if not 0 <= e < len(recs):
                raise UsageError(f"--episodes: the run has episodes 0..{len(recs) - 1}, not {e}")
            r = recs[e]
            actions = table.episode_actions(r.episode)
            touched = table.touched[table.episode == r.episode].tolist()
            clips.append(
                Clip(
                    f"EPISODE {r.episode}",
                    State(r.start_position, r.start_black),
                    actions=actions,
                    real_actions=r.real_actions - len(actions),
                    counting=True,
                    recorded=touched,
                )
            )
    return clips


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
        "GREEDY",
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


def run(args: argparse.Namespace) -> int:
    from minarm_mj.arm_env import ArmEnv
    from minarm_mj.video import render_clips

    width, height = parse_size(args.size)
    settings = VideoSettings(width, height, args.fps, crf=args.crf, quality=args.quality)
    if not (args.run_dir / CONFIG).is_file():
        raise UsageError(f"{args.run_dir}: not a run folder (no {CONFIG})")
    board, start, arm = _run_settings(args.run_dir / CONFIG, read_config(args.run_dir))
    clips = _clips(args, board, start)
    name = "greedy" if args.episodes.strip().lower() == "greedy" else "episodes"
    out = args.out if args.out is not None else args.run_dir / f"{name}.mp4"
    if out.suffix.lower() != ".mp4":
        raise UsageError(f"--out must end in .mp4, got {out}")
    env = ArmEnv(board, arm["v_b"], move_time=arm["move_time"], control_hz=arm["control_hz"])
    result = render_clips(env, clips, out, settings)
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
