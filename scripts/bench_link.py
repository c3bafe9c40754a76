"""Link benchmarks over a real pty, with the emulator in another process (issue 5 targets):

- round trips/s and p50/p99 latency of PING request/reply (target >= 5000/s, p99 < 1 ms);
- link overhead of 1 s-per-move replay with realistic timing, 1 Mbaud + 1 ms USB (< 2 %);
- the decoder on 10 MB of random bytes: false frames (0) and peak memory (tracemalloc);
- 1000 targets with a fault every ~20 frames (mixed kinds): duplicated / skipped (0 / 0).

Prints one JSON document on stdout and a short table on stderr.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import random
import sys
import tempfile
import time
import tracemalloc
from typing import Any

import numpy as np

from hw_bridge import messages as m
from hw_bridge.emulator.board import Executed
from hw_bridge.framing import FrameDecoder
from hw_bridge.serial_bridge import SerialBridge


def _serve(link: str, kwargs: dict[str, Any], ready: Any, stop: Any, out: Any) -> None:
    from hw_bridge.emulator.board import BoardEmulator
    from minarm_mj.physics_arm import model_arm_config

    emu = BoardEmulator(model_arm_config(), link, **kwargs).start()  # the link test arm
    ready.set()
    stop.wait()
    out.put({"record": [e.__dict__ for e in emu.record], "by_fault": emu.counters.by_fault})
    emu.stop()


class EmulatorProcess:
    """The emulator in a child process; `record()` stops it and returns its execution record."""

    def __init__(self, **kwargs: Any) -> None:
        ctx = mp.get_context("spawn")
        self.link = os.path.join(tempfile.mkdtemp(prefix="minarm-bench-"), "tty")
        self._ready, self._stop, self._out = ctx.Event(), ctx.Event(), ctx.Queue()
        self._proc = ctx.Process(
            target=_serve, args=(self.link, kwargs, self._ready, self._stop, self._out)
        )
        self._proc.start()
        if not self._ready.wait(60):
            raise RuntimeError("emulator process did not start")

    def record(self) -> list[Executed]:
        """Stop the emulator; its execution record (and `by_fault`: faults injected by kind)."""
        self._stop.set()
        out = self._out.get(timeout=60)
        self._proc.join(timeout=30)
        self.by_fault: dict[str, int] = out["by_fault"]
        return [Executed(**r) for r in out["record"]]


def _config():
    from minarm_mj.physics_arm import model_arm_config

    return model_arm_config()


def bench_round_trips(n: int) -> dict[str, float]:
    emu = EmulatorProcess()
    with SerialBridge(emu.link, config=_config(), heartbeat=None) as bridge:
        link, layout = bridge.link, m.REPLIES[m.MsgType.PING]
        for _ in range(200):  # warm-up
            layout.unpack(link.request(m.MsgType.PING).payload)
        lat = np.empty(n)
        start = time.perf_counter()
        for i in range(n):
            t0 = time.perf_counter()
            layout.unpack(link.request(m.MsgType.PING).payload)
            lat[i] = time.perf_counter() - t0
        wall = time.perf_counter() - start
        retransmits = link.counters.retransmits
    emu.record()
    return {
        "round_trips": n,
        "per_s": n / wall,
        "p50_ms": float(np.percentile(lat, 50) * 1e3),
        "p99_ms": float(np.percentile(lat, 99) * 1e3),
        "max_ms": float(lat.max() * 1e3),
        "retransmits": retransmits,
    }


def _walk(config: Any, n: int, step: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = config.home.copy()
    out = np.empty((n, config.n))
    lo, hi = config.lower + 0.2, config.upper - 0.2
    for i in range(n):
        q = np.clip(q + rng.uniform(-step, step, config.n), lo, hi)
        out[i] = q
    return out


def bench_realistic(moves: int) -> dict[str, float]:
    """Overhead = wall time not spent executing the commanded durations."""
    config = _config()
    emu = EmulatorProcess(realistic=True, latency_ms=1.0, baud=1_000_000)
    targets = _walk(config, moves, 0.3, seed=1)
    executed = 0.0
    with SerialBridge(emu.link, 1_000_000, config=config, usb_latency=0.001) as bridge:
        start = time.perf_counter()
        for i, q in enumerate(targets, start=1):
            ack = bridge.move(i, q, 1.0)
            executed += ack.duration
            bridge.wait_done(i)
        wall = time.perf_counter() - start
    emu.record()
    return {
        "moves": moves,
        "wall_s": wall,
        "executed_s": executed,
        "overhead_fraction": (wall - executed) / wall,
        "overhead_ms_per_move": (wall - executed) / moves * 1e3,
    }


def bench_decoder(megabytes: int, chunk: int = 4096) -> dict[str, float]:
    data = random.Random(7).randbytes(megabytes * 1_000_000)
    decoder = FrameDecoder()
    tracemalloc.start()
    start = time.perf_counter()
    false_frames = 0
    for i in range(0, len(data), chunk):
        false_frames += len(decoder.feed(data[i : i + chunk]))
    wall = time.perf_counter() - start
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    c = decoder.counters
    return {
        "bytes": len(data),
        "false_frames": false_frames,
        "peak_kib": peak / 1024,
        "mb_per_s": len(data) / wall / 1e6,
        "rejected_crc": c.crc_errors,
        "rejected_cobs": c.cobs_errors,
        "rejected_length": c.bad_length + c.short,
        "overlong": c.overlong,
    }


def count_executions(
    record: list[Executed], expected: dict[int, tuple[int, ...]]
) -> dict[str, int]:
    """The emulator's own record against the targets sent (target id -> pose in urad)."""
    seen: list[int] = []
    duplicated = reissued = wrong_pose = 0
    for e in record:
        wrong_pose += e.q_urad != expected.get(e.target_id)
        if seen and e.target_id == seen[-1] and e.reissue:
            reissued += 1  # the flagged re-issue of the same absolute pose after a cold reset
        elif e.target_id in seen:
            duplicated += 1
        else:
            seen.append(e.target_id)
    return {
        "duplicated": duplicated,
        "skipped": len(set(expected) - set(seen)),
        "out_of_order": int(seen != sorted(seen)),
        "wrong_pose": wrong_pose,
        "flagged_reissues": reissued,
    }


def bench_faults(n: int, every: int, seed: int) -> dict[str, Any]:
    config = _config()
    emu = EmulatorProcess(faults=f"every={every},seed={seed}", seed=seed)
    targets = _walk(config, n, 0.01, seed=seed)
    start = time.perf_counter()
    with SerialBridge(emu.link, config=config, seed=seed) as bridge:
        for i, q in enumerate(targets, start=1):
            if not bridge.move(i, q, 0.005).accepted:
                raise RuntimeError(f"target {i} refused")
            bridge.wait_done(i)
        recoveries = bridge.recoveries
        link = bridge.link.counters
    wall = time.perf_counter() - start
    expected = {i: tuple(int(v) for v in m.to_urad(q)) for i, q in enumerate(targets, start=1)}
    return {
        "targets": n,
        "fault_every": every,
        "wall_s": wall,
        **count_executions(emu.record(), expected),
        "recoveries": recoveries,
        "retransmits": link.retransmits,
        "stale_replies": link.stale_replies,
        "duplicate_events": link.duplicate_events,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--round-trips", type=int, default=20_000)
    parser.add_argument("--moves", type=int, default=10, help="1 s moves, realistic timing")
    parser.add_argument("--decoder-mb", type=int, default=10)
    parser.add_argument("--targets", type=int, default=1000)
    parser.add_argument("--fault-every", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3, help="round-trip runs (median)")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    runs = [bench_round_trips(args.round_trips) for _ in range(args.repeats)]
    runs.sort(key=lambda r: r["per_s"])
    result = {
        "round_trips": {**runs[len(runs) // 2], "runs_per_s": [r["per_s"] for r in runs]},
        "realistic": bench_realistic(args.moves),
        "decoder": bench_decoder(args.decoder_mb),
        "faults": bench_faults(args.targets, args.fault_every, args.seed),
        "note": "pty, emulator in another process; shared loaded machine",
    }
    print(json.dumps(result, indent=2))
    rt, rl, dc, ft = (result[k] for k in ("round_trips", "realistic", "decoder", "faults"))
    table = [
        f"round trips      {rt['per_s']:8.0f} /s"
        f"   p50 {rt['p50_ms']:.3f} ms  p99 {rt['p99_ms']:.3f} ms",
        f"1 s moves        overhead {rl['overhead_fraction'] * 100:.2f} %"
        f"  ({rl['overhead_ms_per_move']:.1f} ms/move)",
        f"decoder 10 MB    false frames {dc['false_frames']}  peak {dc['peak_kib']:.0f} KiB"
        f"  {dc['mb_per_s']:.0f} MB/s",
        f"{ft['targets']} targets   duplicated {ft['duplicated']}  skipped {ft['skipped']}"
        f"  re-issues {ft['flagged_reissues']}  recoveries {ft['recoveries']}",
    ]
    print("\n".join(table), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
