"""`minarm run`: the main job. Train the paper's learner with the simulated arm executing
every real action (`minarm train` with its defaults), then render the learned greedy
sequence to MP4 + PNG (`minarm render`), and print the summary and the paths."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys

from minarm_mj.cli import build_parser
from minarm_mj.commands.render import parse_size
from minarm_mj.commands.train import folder_argument
from minarm_mj.video import VideoSettings

NAME = "run"
HELP = "The main job: train on the simulated arm (paper defaults), render the greedy video."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out",
        type=folder_argument,
        metavar="RUN_DIR",
        help="run folder (default runs/<date>-<time>)",
    )
    parser.add_argument("--agent", help="learner (default predictive)")
    parser.add_argument("--actions", type=int, metavar="K", help="real actions (default 1000)")
    parser.add_argument("--seed", type=int, help="random seed (default 0)")
    parser.add_argument("--size", default="1280x720", metavar="WxH", help="video frame size")
    parser.add_argument("--json", action="store_true", help="print one JSON summary")


def _call(argv: list[str]) -> tuple[int, dict]:
    """Run a sibling command with --json and return its code and document."""
    args = build_parser().parse_args([*argv, "--json"])
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = int(args._run(args) or 0)
    return code, json.loads(buf.getvalue())


def run(args: argparse.Namespace) -> int:
    VideoSettings(*parse_size(args.size))  # a bad --size fails now, not after training
    train = ["train"]
    for option, value in (
        ("--out", args.out),
        ("--agent", args.agent),
        ("--actions", args.actions),
        ("--seed", args.seed),
    ):
        if value is not None:
            train += [option, str(value)]
    code, summary = _call(train)
    if code != 0:
        return code
    code, video = _call(["render", summary["run_dir"], "--size", args.size])
    if code != 0:
        return code
    doc = {"train": summary, "render": video}
    if args.json:
        print(json.dumps(doc))
        return 0
    lines = [
        f"trained {summary['agent']} for {summary['real_actions']} real actions on the "
        f"simulated arm in {summary['wall_s']:.1f} s wall ({summary['sim_s']:.0f} s of arm "
        f"time), {summary['misses']} misses, {summary['wrong_cells']} wrong cells",
        f"greedy path {summary['greedy_path']} return {summary['greedy_return']} "
        f"(optimum {summary['optimal_return']}), first optimal after "
        f"{summary['first_optimal']} real actions",
        f"run folder  {summary['run_dir']}",
        f"plots       {', '.join(summary['plots'])}",
        f"video       {video['video']} ({video['video_s']:.1f} s, "
        f"{video['kB_per_video_s']:.0f} kB/s)",
        f"last frame  {video['png']}",
    ]
    print("\n".join(lines), file=sys.stderr)
    return 0
