"""Seeded fault injection for the emulators, triggered by received-packet count (not wall
time, so a run is reproducible on a loaded machine).

Spec: comma-separated items, e.g. `drop_tx@5,reset_cold_after@12,vanish@30:0.2` (kind at
the n-th packet the device receives, optional parameter) and/or `every=20,seed=7[,mix=a+b]`
(one fault drawn from `mix` roughly every 20 packets, forever). Which kinds exist depends on
the protocol: the wire's faults apply to every emulator, the board's resets and the servo
bus's mute and overload only to their own front ends.
"""

from __future__ import annotations

import math
import random
from collections.abc import Mapping
from dataclasses import dataclass, field

INF = math.inf


@dataclass(frozen=True)
class Kind:
    """What a fault's parameter means: nothing, seconds, or a count of packets."""

    default: float | None
    unit: str = ""  # "" (no parameter), "s" or "packets"
    forever: bool = False  # the parameter may be inf
    recoverable: bool = True  # a host can get through it (mixed schedules draw only these)


WIRE_KINDS: dict[str, Kind] = {
    "corrupt_rx": Kind(0.0),  # flip a bit of the received packet (checksum fails, request lost)
    "corrupt_tx": Kind(0.0),  # flip a byte of a reply on the wire
    "drop_rx": Kind(0.0),  # ignore the request
    "drop_tx": Kind(0.0),  # execute, but lose a reply (of a multi-packet reply: one of them)
    "dup_tx": Kind(0.0),  # send a reply twice
    "stale_tx": Kind(0.0),  # the previous reply once more, just before this one (a late copy)
    "delay_tx": Kind(0.15, "s"),  # send a reply this late (past the host's timeout)
    "garbage": Kind(0.0),  # a burst of random bytes (zeros included) before a reply
    "blackout": Kind(5, "packets"),  # lose the replies to this many consecutive packets
    "vanish": Kind(0.15, "s", forever=True),  # the port disappears this long, then returns
    "gone": Kind(None, recoverable=False),  # the port disappears for good
    "hang": Kind(0.15, "s", forever=True),  # stop reading and answering this long
}
BOARD_KINDS: dict[str, Kind] = {
    "bogus_len": Kind(0.0),  # instead of the reply, a CRC-valid frame whose length field lies
    "reset_cold_before": Kind(0.0),  # power-cycle on receipt: request lost, all state lost
    "reset_cold_after": Kind(0.0),  # power-cycle after executing (a MOVE: once completed)
    "reset_warm_before": Kind(0.0),  # soft reset on receipt: retained RAM keeps the target ids
    "reset_warm_after": Kind(0.0),
}
BUS_KINDS: dict[str, Kind] = {
    "mute": Kind(3, "packets", forever=True),  # one servo stops answering (its TX line dies)
    "overload": Kind(None, recoverable=False),  # one servo's overload: torque off, alert set
}
BOARD = {**WIRE_KINDS, **BOARD_KINDS}
BUS = {**WIRE_KINDS, **BUS_KINDS}
# the kinds the old module exported, for the board (the default protocol)
KINDS = {name: kind.default for name, kind in BOARD.items()}
RECOVERABLE = tuple(k for k, kind in BOARD.items() if kind.recoverable)


class FaultSpecError(ValueError):
    """A --faults spec that cannot be parsed or cannot work (one-line message)."""


@dataclass(frozen=True)
class Fault:
    kind: str
    param: float | None


def _parameter(kind: str, spec: Kind, text: str, item: str) -> float | None:
    if not text:
        return spec.default
    if not spec.unit:
        raise FaultSpecError(f"fault {kind!r} takes no parameter (in {item!r})")
    try:
        value = float(text)
    except ValueError:
        raise FaultSpecError(f"bad parameter {text!r} in {item!r}: a number") from None
    if math.isnan(value) or value < 0 or (math.isinf(value) and not spec.forever):
        forever = " or inf" if spec.forever else ""
        raise FaultSpecError(f"{item!r}: {kind} needs a finite number >= 0{forever}")
    if spec.unit == "packets" and math.isfinite(value) and (value < 1 or value != int(value)):
        raise FaultSpecError(f"{item!r}: {kind} counts packets, a whole number >= 1")
    return value


@dataclass
class FaultPlan:
    explicit: dict[int, list[Fault]] = field(default_factory=dict)
    every: int = 0
    mix: tuple[str, ...] = RECOVERABLE
    seed: int = 0
    defaults: Mapping[str, float | None] = field(default_factory=lambda: KINDS)
    _rng: random.Random = field(init=False, repr=False)
    _next: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed)
        self._next = self._draw_gap() if self.every else 0

    def _draw_gap(self) -> int:
        return self._rng.randint(max(1, self.every // 2), self.every + self.every // 2)

    @classmethod
    def parse(cls, spec: str | None, kinds: Mapping[str, Kind] = BOARD) -> FaultPlan:
        explicit: dict[int, list[Fault]] = {}
        every, seed = 0, 0
        mix = tuple(k for k, kind in kinds.items() if kind.recoverable)
        usage = "use KIND@N[:PARAM], every=K (K>=2), seed=S, mix=a+b"
        for raw in (spec or "").split(","):
            item = raw.strip()
            if not item:
                continue
            if "=" in item:
                key, value = item.split("=", 1)
                if key == "mix":
                    mix = tuple(value.split("+"))
                    bad = [k for k in mix if k not in kinds or not kinds[k].recoverable]
                    if bad or not mix:
                        raise FaultSpecError(f"mix={value}: not recoverable fault kinds: {bad}")
                    continue
                if key not in ("every", "seed"):
                    raise FaultSpecError(f"unknown fault option {key!r} ({usage})")
                try:
                    number = int(value)
                except ValueError:
                    raise FaultSpecError(f"{item!r}: {key} must be a whole number") from None
                if key == "every":
                    if number < 2:
                        raise FaultSpecError(f"{item!r}: every must be >= 2")
                    every = number
                else:
                    seed = number
                continue
            kind, at, rest = item.partition("@")
            if not at:
                raise FaultSpecError(f"bad fault item {item!r}: {usage}")
            if kind not in kinds:
                raise FaultSpecError(f"unknown fault kind {kind!r} (known: {', '.join(kinds)})")
            index, _, param = rest.partition(":")
            try:
                n = int(index)
            except ValueError:
                raise FaultSpecError(f"bad fault item {item!r}: {usage}") from None
            if n < 1:
                raise FaultSpecError(f"{item!r}: packets count from 1")
            value = _parameter(kind, kinds[kind], param, item)
            explicit.setdefault(n, []).append(Fault(kind, value))
        defaults = {name: k.default for name, k in kinds.items()}
        return cls(explicit, every, mix, seed, defaults)

    def at(self, n: int) -> list[Fault]:
        """The faults for the n-th received packet (n counts from 1, call once per n)."""
        faults = list(self.explicit.get(n, ()))
        if self.every and n >= self._next:
            kind = self._rng.choice(self.mix)
            faults.append(Fault(kind, self.defaults.get(kind)))
            self._next = n + self._draw_gap()
        return faults
