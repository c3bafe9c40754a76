"""Compare two replay logs (HW_LINK.md "Replay log"): the simulator's, the board's, a servo
bus's, or two runs on one of them.

Equal means: the same plan (board, start, cells, policy, IK table, trajectory), every step
in order (target ids one up per MOVE, each log on its own), the same cell and phase and the
same `q_cmd` bit for bit; the same device answer (ack, executed duration, `q_exec` within
half the coarser log's angle quantum: a servo bus executes whole encoder ticks; both sides
apply the one copy of the rules) except on steps re-issued after a cold reset or sent again
after a reset aborted them, where the device plans the repeat from where the arm already
is, and on the ease-in, planned from each arm's measured pose; the same touched cells,
boards after and final board; the same ending of every move (REACHED, STALL held by a
cell, TIMEOUT: every stand-in runs the same physics); final measured poses within one
encoder tick of the coarser log (at least 2*pi/4096 rad); both replays completed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hw_bridge.messages import URAD
from hw_bridge.replay import EASE_IN, LogContents

ENCODER_TICK = 2 * math.pi / 4096  # an X-series servo's tick: the least final-pose tolerance
PLAN_KEYS = ("board", "start", "cells", "v_b", "policy_hash", "source", "model_limits_hash")
SHOWN = 20  # differences listed one by one; the rest are counted


@dataclass
class Comparison:
    equal: bool
    steps: int
    differences: list[str]
    reissued: dict[str, list[int]]  # steps re-issued after a cold reset (same id, flagged)
    resumed: dict[str, list[int]]  # steps answered after a reconnect or reset
    resent: dict[str, list[int]]  # steps sent again under a new id after a reset aborted them
    final_error_rad: float | None
    tolerance_rad: float
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def _plan_identity(header: dict[str, Any]) -> dict[str, Any]:
    ident = {k: header.get(k) for k in PLAN_KEYS}
    ident["cell_table_key"] = (header.get("ik") or {}).get("cell_table_key")
    ident["trajectory"] = header.get("trajectory")
    return ident


def _max_diff(a: Any, b: Any) -> float:
    try:
        return float(np.max(np.abs(np.asarray(a, float) - np.asarray(b, float))))
    except (TypeError, ValueError):
        return float("inf")


def _flagged(log: LogContents, key: str) -> list[int]:
    return [s["step"] for s in log.steps if s.get(key)]


def _target_id_errors(name: str, log: LogContents) -> list[str]:
    """Each log on its own: step k used id first + k - 1 plus the ids of earlier resends."""
    expected = log.header.get("first_target_id", 1)
    for s in log.steps:
        expected += len(s.get("aborted_target_ids") or ())
        if s.get("target_id") != expected:
            return [
                f"log {name} step {s.get('step')}: target_id {s.get('target_id')}, "
                f"expected {expected} (skipped or repeated)"
            ]
        expected += 1
    return []


def _resolution(log: LogContents) -> float:
    value = (log.header.get("bridge") or {}).get("resolution_rad", URAD)
    return float(value) if isinstance(value, int | float) and value > 0 else URAD


def compare_logs(a: LogContents, b: LogContents, tolerance_rad: float | None = None) -> Comparison:
    """`tolerance_rad` for the final poses: default one tick of the coarser log."""
    coarse = max(_resolution(a), _resolution(b))
    if tolerance_rad is None:
        tolerance_rad = max(ENCODER_TICK, coarse)
    exec_tolerance = coarse / 2 + URAD
    diffs: list[str] = []
    ident_a, ident_b = _plan_identity(a.header), _plan_identity(b.header)
    for key in ident_a:
        if ident_a[key] != ident_b[key]:
            diffs.append(f"plan {key}: {ident_a[key]!r} vs {ident_b[key]!r}")
    for name, log in (("A", a), ("B", b)):
        if not log.completed:
            why = (log.end or {}).get("error") or ("truncated" if log.truncated else "no end")
            diffs.append(f"log {name} did not complete ({why})")
    if len(a.steps) != len(b.steps):
        diffs.append(f"steps: {len(a.steps)} vs {len(b.steps)}")
    for name, log in (("A", a), ("B", b)):
        diffs += _target_id_errors(name, log)
    reissued = {"a": _flagged(a, "reissued"), "b": _flagged(b, "reissued")}
    resumed = {"a": _flagged(a, "resumed"), "b": _flagged(b, "resumed")}
    resent = {"a": _flagged(a, "aborted_target_ids"), "b": _flagged(b, "aborted_target_ids")}
    repeat = {*reissued["a"], *reissued["b"], *resent["a"], *resent["b"]}
    step_diffs: list[str] = []
    for sa, sb in zip(a.steps, b.steps, strict=False):
        n = sa.get("step")
        where = f"step {n}"
        if sb.get("step") != n:
            step_diffs.append(f"{where}: step numbers {n} vs {sb.get('step')}")
            continue
        for key in ("cell_step", "cell", "phase"):
            if sa.get(key) != sb.get(key):
                step_diffs.append(f"{where}: {key} {sa.get(key)!r} vs {sb.get(key)!r}")
        if sa.get("q_cmd") != sb.get("q_cmd"):
            d = _max_diff(sa.get("q_cmd"), sb.get("q_cmd"))
            step_diffs.append(f"{where}: q_cmd not bit-identical (max |diff| {d:.3g} rad)")
        if n not in repeat and sa.get("phase") != EASE_IN:
            for key in ("ack", "duration"):
                if sa.get(key) != sb.get(key):
                    step_diffs.append(f"{where}: {key} {sa.get(key)!r} vs {sb.get(key)!r}")
            d = _max_diff(sa.get("q_exec"), sb.get("q_exec"))
            if not d <= exec_tolerance:
                step_diffs.append(f"{where}: q_exec differs by {d:.3g} rad")
        keys = ("touch", "board_after") if n in repeat else ("touch", "board_after", "done")
        for key in keys:
            if sa.get(key) != sb.get(key):
                step_diffs.append(f"{where}: {key} {sa.get(key)!r} vs {sb.get(key)!r}")
    diffs += step_diffs[:SHOWN]
    if len(step_diffs) > SHOWN:
        diffs.append(f"... and {len(step_diffs) - SHOWN} more step differences")
    end_a, end_b = a.end or {}, b.end or {}
    if a.completed and b.completed:
        for key in ("visited", "final_board"):
            if end_a.get(key) != end_b.get(key):
                diffs.append(f"{key}: {end_a.get(key)!r} vs {end_b.get(key)!r}")
    final_error = None
    qa = end_a.get("q_measured") or (a.steps[-1].get("q_measured") if a.steps else None)
    qb = end_b.get("q_measured") or (b.steps[-1].get("q_measured") if b.steps else None)
    if qa is not None and qb is not None:
        final_error = _max_diff(qa, qb)
        if not final_error <= tolerance_rad:
            diffs.append(
                f"final measured pose differs by {final_error:.3g} rad (> {tolerance_rad:g})"
            )
    notes = [f"q_exec compared to {exec_tolerance:.3g} rad (the coarser log's half tick)"]
    return Comparison(
        not diffs,
        min(len(a.steps), len(b.steps)),
        diffs,
        reissued,
        resumed,
        resent,
        final_error,
        tolerance_rad,
        notes,
    )
