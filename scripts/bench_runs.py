"""What a run folder costs as runs grow: `minarm train` at 100k and 1M real actions, and the arm.

Logic board (`sarsa`, config A, default checkpoint cadence, no plots): each run is a fresh
`minarm train` process, timed from the summary's `wall_s` (the training loop with every
record row and checkpoint, interpreter start-up and imports left out) and measured for
peak RSS (the child's own, from wait4). Reported per length: median real actions/s and
wall per real action over `--repeats` runs, and the ratios 1M / 100k of cost per real
action and of peak RSS (targets: <= 1.3 and <= 1.3, >= 50k real actions/s). The marginal
cost is also given as the slope between the two lengths, (T_1M - T_100k) / 900k, against
T_100k / 100k.

Arm (`--arm-actions`, default 100000; predictive, config A, default cadence): one run for
the checkpoints' share of its wall time (the training thread's time in checkpoints, from
the summary's `checkpoint_s`), then the same run SIGKILLed part way and resumed, checked
bit for bit against the first (episodes.csv, moves.csv and the agent's arrays).
`--per-episode` adds an arm run with `--checkpoint-seconds 0` (a checkpoint after every
episode) for comparison.

    .venv/bin/python scripts/bench_runs.py [--quick] [--repeats N] [--arm-actions K]
        [--per-episode] [--out FILE]

Prints one JSON document on stdout and a short table on stderr; /proc/loadavg is recorded
before and after (timings are wall clock on whatever else the machine runs).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

MINARM = [sys.executable, "-m", "minarm_mj.cli", "train"]
LOGIC = ["--backend", "logic", "--agent", "sarsa", "--no-plots", "--json"]
ARM = ["--no-plots", "--json", "--seed", "1"]


def loadavg() -> list[str]:
    return Path("/proc/loadavg").read_text().split()[:3]


def train(args: list[str], cwd: Path) -> tuple[dict[str, Any], float, float]:
    """One `minarm train` process: its summary, peak RSS (MB) and process wall (s)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([*MINARM, *args], cwd=cwd, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    out = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"minarm train {' '.join(args)} exited {proc.returncode}")
    return json.loads(out), usage.ru_maxrss / 1024, wall


def logic_runs(lengths: list[int], repeats: int, tmp: Path) -> dict[str, Any]:
    per: dict[int, list[dict[str, float]]] = {k: [] for k in lengths}
    for rep in range(repeats):
        for k in lengths:  # interleaved, so a load spike hits both lengths alike
            summary, rss, wall = train([*LOGIC, "--actions", str(k), "--out", f"l{k}-{rep}"], tmp)
            per[k].append(
                {
                    "wall_s": summary["wall_s"],
                    "process_wall_s": wall,
                    "peak_rss_mb": rss,
                    "checkpoints": summary["checkpoints"],
                    "checkpoint_s": summary["checkpoint_s"],
                }
            )
            print(
                f"logic sarsa {k} actions: {summary['wall_s']:.2f} s, {rss:.0f} MB", file=sys.stderr
            )
    rows = {}
    for k, runs in per.items():
        wall = statistics.median(r["wall_s"] for r in runs)
        rows[str(k)] = {
            "runs": runs,
            "wall_s_median": wall,
            "real_actions_per_s": k / wall,
            "us_per_real_action": 1e6 * wall / k,
            "peak_rss_mb_median": statistics.median(r["peak_rss_mb"] for r in runs),
        }
    short, long = (rows[str(k)] for k in (min(lengths), max(lengths)))
    slope = (long["wall_s_median"] - short["wall_s_median"]) / (max(lengths) - min(lengths))
    return {
        "lengths": rows,
        "cost_per_action_ratio": long["us_per_real_action"] / short["us_per_real_action"],
        "marginal_slope_ratio": slope / (short["wall_s_median"] / min(lengths)),
        "peak_rss_ratio": long["peak_rss_mb_median"] / short["peak_rss_mb_median"],
        "min_real_actions_per_s": min(r["real_actions_per_s"] for r in rows.values()),
    }


def _same_records(a: Path, b: Path) -> dict[str, bool]:
    import numpy as np

    from learning.runs import load_agent

    x, y = load_agent(a)[0].state_arrays(), load_agent(b)[0].state_arrays()
    return {
        "episodes_csv": (a / "episodes.csv").read_bytes() == (b / "episodes.csv").read_bytes(),
        "moves_csv": (a / "moves.csv").read_bytes() == (b / "moves.csv").read_bytes(),
        "agent": x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x),
    }


def arm_runs(actions: int, per_episode: bool, tmp: Path) -> dict[str, Any]:
    args = [*ARM, "--actions", str(actions)]
    summary, rss, _ = train([*args, "--out", "arm"], tmp)
    out: dict[str, Any] = {
        "real_actions": actions,
        "wall_s": summary["wall_s"],
        "episodes": summary["episodes"],
        "checkpoints": summary["checkpoints"],
        "checkpoint_s": summary["checkpoint_s"],
        "checkpoint_share": summary["checkpoint_s"] / summary["wall_s"],
        "peak_rss_mb": rss,
    }
    print(f"arm {actions} actions: {summary['wall_s']:.1f} s", file=sys.stderr)
    if per_episode:
        each, _, _ = train([*args, "--checkpoint-seconds", "0", "--out", "arm-each"], tmp)
        out["per_episode"] = {
            "wall_s": each["wall_s"],
            "checkpoints": each["checkpoints"],
            "checkpoint_s": each["checkpoint_s"],
            "checkpoint_share": each["checkpoint_s"] / each["wall_s"],
            "wall_vs_default": each["wall_s"] / summary["wall_s"],
        }
    # The same run killed part way (after at least one periodic checkpoint), then resumed.
    from learning.runs import RunFolderError, load_checkpoint

    proc = subprocess.Popen([*MINARM, *args, "--out", "killed"], cwd=tmp, stdout=subprocess.DEVNULL)
    deadline = time.monotonic() + max(30.0, summary["wall_s"])
    at_kill = 0
    while proc.poll() is None and time.monotonic() < deadline:
        try:
            at_kill = load_checkpoint(tmp / "killed")[0].loop.real_actions
        except RunFolderError:
            at_kill = 0
        if at_kill >= actions // 3:
            break
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    resumed, _, _ = train(["--resume", "killed", "--json"], tmp)
    out["sigkill"] = {
        "killed": proc.returncode == -signal.SIGKILL,
        "checkpoint_real_actions_at_kill": at_kill,
        "resumed_real_actions": resumed["real_actions"],
        "same_as_uninterrupted": _same_records(tmp / "arm", tmp / "killed"),
        "wall_ms_per_action_after_resume": resumed["wall_ms_per_action"],
    }
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10k / 100k logic, 2000 arm actions")
    parser.add_argument("--repeats", type=int, default=3, help="runs per logic length")
    parser.add_argument("--arm-actions", type=int, help="arm run length (default 100000)")
    parser.add_argument("--per-episode", action="store_true", help="also checkpoint every episode")
    parser.add_argument("--out", type=Path, help="also write the JSON here")
    args = parser.parse_args(argv)
    lengths = [10_000, 100_000] if args.quick else [100_000, 1_000_000]
    arm = args.arm_actions or (2000 if args.quick else 100_000)
    t0 = time.perf_counter()
    before = loadavg()
    with tempfile.TemporaryDirectory(prefix="bench-runs-") as tmp:
        logic = logic_runs(lengths, args.repeats, Path(tmp))
        arm_result = arm_runs(arm, args.per_episode, Path(tmp))
    report = {
        "logic_sarsa": logic,
        "arm_predictive": arm_result,
        "targets": {
            "cost_per_action_ratio": "<= 1.3",
            "peak_rss_ratio": "<= 1.3",
            "min_real_actions_per_s": ">= 50000",
            "arm checkpoint_share": "< 0.05",
        },
        "loadavg_before": before,
        "loadavg_after": loadavg(),
        "wall_s": time.perf_counter() - t0,
    }
    text = json.dumps(report)
    if args.out:
        from learning.runs import write_atomic

        write_atomic(args.out, (text + "\n").encode())
    print(text)
    for k, row in logic["lengths"].items():
        print(
            f"logic sarsa {int(k):>8d} actions: {row['real_actions_per_s']:9.0f} actions/s, "
            f"{row['us_per_real_action']:6.2f} us/action, peak {row['peak_rss_mb_median']:.0f} MB",
            file=sys.stderr,
        )
    print(
        f"ratios long/short: cost per action {logic['cost_per_action_ratio']:.2f}, "
        f"marginal slope {logic['marginal_slope_ratio']:.2f}, "
        f"peak RSS {logic['peak_rss_ratio']:.2f}",
        file=sys.stderr,
    )
    print(
        f"arm {arm} actions: {arm_result['wall_s']:.1f} s, checkpoints "
        f"{100 * arm_result['checkpoint_share']:.2f} % of wall; SIGKILL resume "
        f"{arm_result['sigkill']['same_as_uninterrupted']}",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
