"""What a run folder costs as runs grow: `minarm train` at 100k and 1M real actions, and the arm.

Logic board (`sarsa`, config A, default checkpoint cadence, no plots): each run is a fresh
`minarm train` process, timed from the summary's `wall_s` (the training loop with every
record row and checkpoint, interpreter start-up and imports left out) and measured for
peak RSS (the child's own, from wait4). Reported per length: median real actions/s and
wall per real action over `--repeats` runs, and the ratios 1M / 100k of cost per real
action and of peak RSS (targets: <= 1.3 and <= 1.3, >= 50k real actions/s). The marginal
cost is also given as the slope between the two lengths, (T_1M - T_100k) / 900k, against
T_100k / 100k.

Arm (predictive, config A, seed 1, the default cadence: a checkpoint after every episode),
at each length of `--arm-actions` (default 5000 and 10000, so that the share shows whether
it grows with the run), `--arm-repeats` times, interleaved with the same run checkpointing
only at its start and end (`--checkpoint-every 0`, the baseline). Per length, medians of:
the checkpoints' share of the wall (the training thread's time in `RunFolder.checkpoint`,
the first and final checkpoints included, over the training loop's wall; summary.json's
`checkpoint_s / wall_s`), the same in CPU time (`checkpoint_cpu_s / train_cpu_s`, which a
busy machine's preemptions leave out), and the wall's excess over the baseline's (which
would also catch costs outside the checkpoint call, but is at the mercy of the load).
Then the shortest run SIGKILLed part way (at a third of its actions or later) and resumed,
checked bit for bit against an uninterrupted one (episodes.csv, moves.csv and the agent's
arrays).

    .venv/bin/python scripts/bench_runs.py [--quick] [--repeats N] [--arm-actions K,K]
        [--arm-repeats N] [--skip-logic] [--out FILE]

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


def _arm_run(args: list[str], tmp: Path, out: str) -> dict[str, Any]:
    summary, rss, _ = train([*args, "--out", out], tmp)
    return {
        "wall_s": summary["wall_s"],
        "episodes": summary["episodes"],
        "checkpoints": summary["checkpoints"],
        "checkpoint_s": summary["checkpoint_s"],
        "checkpoint_share": summary["checkpoint_s"] / summary["wall_s"],
        "checkpoint_cpu_share": summary["checkpoint_cpu_s"] / summary["train_cpu_s"],
        "ms_per_checkpoint": 1e3 * summary["checkpoint_s"] / summary["checkpoints"],
        "peak_rss_mb": rss,
    }


def arm_lengths(lengths: list[int], repeats: int, tmp: Path) -> dict[str, Any]:
    rows: dict[str, Any] = {}
    per: dict[int, dict[str, list[dict[str, Any]]]] = {
        k: {"every_episode": [], "baseline": []} for k in lengths
    }
    for rep in range(repeats):
        for k in lengths:  # interleaved, so a load spike hits lengths and variants alike
            args = [*ARM, "--actions", str(k)]
            every = _arm_run(args, tmp, f"arm{k}-{rep}")
            base = _arm_run([*args, "--checkpoint-every", "0"], tmp, f"arm{k}-{rep}-base")
            per[k]["every_episode"].append(every)
            per[k]["baseline"].append(base)
            print(
                f"arm {k} actions: {every['wall_s']:.1f} s, {every['checkpoints']} checkpoints "
                f"{100 * every['checkpoint_share']:.2f} % of wall; baseline "
                f"{base['wall_s']:.1f} s ({' '.join(loadavg())})",
                file=sys.stderr,
            )
    for k, runs in per.items():
        every, base = runs["every_episode"], runs["baseline"]
        wall = statistics.median(r["wall_s"] for r in every)
        base_wall = statistics.median(r["wall_s"] for r in base)
        rows[str(k)] = {
            "runs": runs,
            "episodes": every[0]["episodes"],
            "checkpoints": every[0]["checkpoints"],
            "checkpoint_share_median": statistics.median(r["checkpoint_share"] for r in every),
            "checkpoint_cpu_share_median": statistics.median(
                r["checkpoint_cpu_share"] for r in every
            ),
            "ms_per_checkpoint_median": statistics.median(r["ms_per_checkpoint"] for r in every),
            "wall_s_median": wall,
            "baseline_wall_s_median": base_wall,
            "wall_excess_over_baseline": wall / base_wall - 1,
            "ms_per_real_action": 1e3 * wall / k,
        }
    short, long = (rows[str(k)] for k in (min(lengths), max(lengths)))
    return {
        "lengths": rows,
        "share_ratio_long_short": long["checkpoint_share_median"]
        / short["checkpoint_share_median"],
    }


def arm_sigkill(actions: int, tmp: Path) -> dict[str, Any]:
    """An uninterrupted run and the same run SIGKILLed part way and resumed, compared."""
    from learning.runs import RunFolderError, load_checkpoint

    args = [*ARM, "--actions", str(actions)]
    full = _arm_run(args, tmp, "full")
    proc = subprocess.Popen([*MINARM, *args, "--out", "killed"], cwd=tmp, stdout=subprocess.DEVNULL)
    deadline = time.monotonic() + max(30.0, 2 * full["wall_s"])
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
    return {
        "real_actions": actions,
        "killed": proc.returncode == -signal.SIGKILL,
        "checkpoint_real_actions_at_kill": at_kill,
        "resumed_real_actions": resumed["real_actions"],
        "same_as_uninterrupted": _same_records(tmp / "full", tmp / "killed"),
        "wall_ms_per_action_after_resume": resumed["wall_ms_per_action"],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10k / 100k logic, 500 / 1000 arm")
    parser.add_argument("--repeats", type=int, default=3, help="runs per logic length")
    parser.add_argument(
        "--arm-actions", help="arm run lengths, comma-separated (default 5000,10000)"
    )
    parser.add_argument("--arm-repeats", type=int, default=3, help="runs per arm length")
    parser.add_argument("--skip-logic", action="store_true", help="the arm runs only")
    parser.add_argument("--out", type=Path, help="also write the JSON here")
    args = parser.parse_args(argv)
    lengths = [10_000, 100_000] if args.quick else [100_000, 1_000_000]
    default_arm = "500,1000" if args.quick else "5000,10000"
    arm = sorted({int(k) for k in (args.arm_actions or default_arm).split(",")})
    t0 = time.perf_counter()
    before = loadavg()
    with tempfile.TemporaryDirectory(prefix="bench-runs-") as tmp:
        logic = None if args.skip_logic else logic_runs(lengths, args.repeats, Path(tmp))
        arm_result = arm_lengths(arm, args.arm_repeats, Path(tmp))
        arm_result["sigkill"] = arm_sigkill(arm[0], Path(tmp))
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
    if logic is not None:
        for k, row in logic["lengths"].items():
            print(
                f"logic sarsa {int(k):>8d} actions: {row['real_actions_per_s']:9.0f} actions/s, "
                f"{row['us_per_real_action']:6.2f} us/action, "
                f"peak {row['peak_rss_mb_median']:.0f} MB",
                file=sys.stderr,
            )
        print(
            f"ratios long/short: cost per action {logic['cost_per_action_ratio']:.2f}, "
            f"marginal slope {logic['marginal_slope_ratio']:.2f}, "
            f"peak RSS {logic['peak_rss_ratio']:.2f}",
            file=sys.stderr,
        )
    for k, row in arm_result["lengths"].items():
        print(
            f"arm {int(k):>6d} actions: {row['checkpoints']} checkpoints, "
            f"{row['ms_per_checkpoint_median']:.2f} ms each, "
            f"{100 * row['checkpoint_share_median']:.2f} % of wall "
            f"({100 * row['checkpoint_cpu_share_median']:.2f} % of CPU); wall "
            f"{100 * row['wall_excess_over_baseline']:+.2f} % over the baseline",
            file=sys.stderr,
        )
    kill = arm_result["sigkill"]
    print(
        f"share long/short {arm_result['share_ratio_long_short']:.2f}; SIGKILL at "
        f"{kill['checkpoint_real_actions_at_kill']} of {kill['real_actions']}, resumed: "
        f"{kill['same_as_uninterrupted']}",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
