"""Servo-bus benchmarks (issue 10): seven-servo sync reads per second over a real pty with
the bus emulator in another process, and the bus time of a 1 s move through DynamixelBridge
at 1 Mbaud and 57600 baud with a 1 ms and a 16 ms USB latency timer.

The bus time is computed, not measured (a pty has no baud rate and no USB adapter): the
bridge's own counters give the transactions and bytes of one move (goal SYNC_WRITE, goal
read-back, status polls, final position reads), and the SDK's timing rules turn them into
seconds: every byte takes `tx_time_per_byte` (10 bits at the baud rate, PortHandler), and
every status packet waits for the adapter's latency timer, which the SDK's timeout budgets
twice (LATENCY_TIMER = 16 ms); "typical" counts one timer per answered transaction,
"budget" the SDK's timeout (bytes x tx_time_per_byte + 2 x timer + 2 ms).

Prints one JSON document on stdout and a short table on stderr. Targets: >= 1000 sync reads
per second; < 2 % of a 1 s move on the bus at 1 Mbaud with a 1 ms timer.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from typing import Any

from bench_replay import EmulatorProcess
from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, PacketHandler, PortHandler


def bench_sync_reads(n: int, repeats: int) -> dict[str, Any]:
    """GroupSyncRead of Present Position (4 bytes) from seven servos, the SDK's own port and
    the bridge's (which waits on the descriptor instead of spinning)."""
    from hw_bridge.dynamixel.access import _Port

    bus = EmulatorProcess("dynamixel", "", 1)
    out: dict[str, Any] = {"servos": 7, "reads": n, "repeats": repeats}
    try:
        for name, port_type in (("sdk_port", PortHandler), ("bridge_port", _Port)):
            port = port_type(bus.link)
            port.openPort()
            ph = PacketHandler(2.0)
            for i in range(1, 8):
                ph.write1ByteTxRx(port, i, 9, 0)  # Return Delay Time 0, as the bridge sets
            group = GroupSyncRead(port, ph, 132, 4)
            for i in range(1, 8):
                group.addParam(i)
            rates, failures = [], 0
            for _ in range(repeats):
                t0 = time.perf_counter()
                for _ in range(n):
                    failures += group.txRxPacket() != COMM_SUCCESS
                rates.append(n / (time.perf_counter() - t0))
            port.closePort()
            out[name] = {
                "per_s_median": statistics.median(rates),
                "per_s_runs": rates,
                "failed": failures,
            }
    finally:
        bus.finish()
    return out


def _one_move_counts(protocol: str, move_s: float) -> dict[str, Any]:
    """Transactions and bytes of one move (write, read-back, polls, final reads)."""
    from hw_bridge.dynamixel.bridge import DynamixelBridge
    from hw_bridge.dynamixel.bus_file import BusFile, JointServo
    from hw_bridge.dynamixel.tables import MODELS
    from minarm_mj.physics_arm import scene_arm_config
    from minarm_mj.scene import build_scene

    scene = build_scene()
    config = scene_arm_config(scene)
    bus = EmulatorProcess(protocol, "", 1)
    joints = tuple(
        JointServo(name, sid, MODELS[model], direction, zero)
        for name, (sid, model, direction, zero) in zip(
            config.joint_names, bus.mounting, strict=True
        )
    )
    bus_file = BusFile(bus.link, 1_000_000, 2 if protocol == "dynamixel" else 1, joints)
    bridge = DynamixelBridge(bus_file, config)
    counts = []
    try:
        bridge.connect()
        table = scene.cell_table
        targets = [table.hover[0], table.hover[5], table.hover[2], table.hover[7]]
        for target_id, q in enumerate(targets, start=1):
            c0 = dict(bridge.access.counters.__dict__)
            t0 = time.perf_counter()
            ack = bridge.move(target_id, q, move_s)
            done = bridge.wait_done(target_id)
            wall = time.perf_counter() - t0
            c1 = bridge.access.counters.__dict__
            counts.append(
                {
                    **{k: c1[k] - c0[k] for k in ("transactions", "tx_bytes", "rx_bytes")},
                    "move_s": ack.duration,
                    "wall_s": wall,
                    "done": done.result.name,
                }
            )
    finally:
        bridge.close()
        bus.finish()
    return {"protocol": protocol, "moves": counts}


def bus_time(count: dict[str, Any], baud: int, latency_ms: float) -> dict[str, float]:
    """Seconds on the bus for one move's traffic, by the SDK's timing rules."""
    per_byte = 10.0 / baud  # PortHandler.tx_time_per_byte, in seconds
    wire = (count["tx_bytes"] + count["rx_bytes"]) * per_byte
    answered = count["transactions"] - 1  # the SYNC_WRITE is not answered
    typical = wire + answered * latency_ms / 1e3
    budget = wire + answered * (2 * latency_ms + 2.0) / 1e3
    return {
        "typical_s": typical,
        "typical_share": typical / count["move_s"],
        "sdk_budget_s": budget,
        "sdk_budget_share": budget / count["move_s"],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reads", type=int, default=2000, help="sync reads per run")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--move-time", type=float, default=1.0)
    args = parser.parse_args()
    reads = bench_sync_reads(args.reads, args.repeats)
    timing = {}
    for protocol in ("dynamixel", "dynamixel-1"):
        counted = _one_move_counts(protocol, args.move_time)
        moves = counted["moves"]
        median = {
            k: statistics.median(m[k] for m in moves)
            for k in ("transactions", "tx_bytes", "rx_bytes", "move_s")
        }
        timing[protocol] = {
            "per_move": median,
            "moves": moves,
            "bus_time": {
                f"{baud}_baud_{lat:g}ms": bus_time(median, baud, lat)
                for baud in (1_000_000, 57_600)
                for lat in (1.0, 16.0)
            },
        }
    result = {
        "sync_reads": reads,
        "bus_time_per_move": timing,
        "load": os.getloadavg(),
        "note": "pty, emulator in another process; bus time from counted bytes and the SDK's "
        "timing rules; shared, loaded machine",
    }
    print(json.dumps(result, indent=2))
    lines = [
        f"7-servo sync reads/s: SDK port {reads['sdk_port']['per_s_median']:.0f}, bridge port "
        f"{reads['bridge_port']['per_s_median']:.0f} (median of {args.repeats})",
    ]
    for protocol, t in timing.items():
        pm = t["per_move"]
        lines.append(
            f"{protocol}: {pm['transactions']:.0f} transactions, "
            f"{pm['tx_bytes'] + pm['rx_bytes']:.0f}"
            f" bytes per {pm['move_s']:.1f} s move"
        )
        for key, bt in t["bus_time"].items():
            lines.append(
                f"  {key:22s} typical {bt['typical_share'] * 100:5.2f} %   SDK budget "
                f"{bt['sdk_budget_share'] * 100:5.2f} %"
            )
    print("\n".join(lines), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
