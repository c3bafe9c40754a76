"""Seeded fault injection for the device emulator, triggered by message count (not wall time,
so a run is reproducible on a loaded machine).

Spec: comma-separated items, e.g. `drop_tx@5,reset_cold_after@12,vanish@30:0.2` (kind at
the n-th frame the device receives, optional parameter) and/or `every=20,seed=7[,mix=a+b]`
(one fault drawn from `mix` roughly every 20 frames, forever).
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field

# kind -> default parameter (seconds, or a count for blackout; None = forever)
KINDS: dict[str, float | None] = {
    "corrupt_rx": 0.0,  # flip a bit of the received frame (CRC fails, request lost)
    "corrupt_tx": 0.0,  # flip a byte of the reply on the wire
    "drop_rx": 0.0,  # ignore the request
    "drop_tx": 0.0,  # execute, but lose the reply
    "dup_tx": 0.0,  # send the reply twice
    "delay_tx": 0.15,  # send the reply this late (past the host's timeout)
    "garbage": 0.0,  # a burst of random bytes (zeros included) before the reply
    "bogus_len": 0.0,  # instead of the reply, a CRC-valid frame whose length field lies
    "blackout": 5,  # lose the replies to this many consecutive frames (past all retries)
    "reset_cold_before": 0.0,  # power-cycle on receipt: request lost, all state lost
    "reset_cold_after": 0.0,  # power-cycle after the request was executed (a MOVE: completed)
    "reset_warm_before": 0.0,  # soft reset on receipt: retained RAM keeps the target ids
    "reset_warm_after": 0.0,
    "vanish": 0.15,  # the port disappears for this long, then returns at the same path
    "gone": None,  # the port disappears for good
    "hang": 0.15,  # stop reading and answering for this long (None: forever)
}
# The mixed schedule leaves out what no host can survive (gone, hang forever).
RECOVERABLE = tuple(k for k in KINDS if k != "gone")


class FaultSpecError(ValueError):
    """A --faults spec that cannot be parsed."""


@dataclass(frozen=True)
class Fault:
    kind: str
    param: float | None


@dataclass
class FaultPlan:
    explicit: dict[int, list[Fault]] = field(default_factory=dict)
    every: int = 0
    mix: tuple[str, ...] = RECOVERABLE
    seed: int = 0
    _rng: random.Random = field(init=False, repr=False)
    _next: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed)
        self._next = self._draw_gap() if self.every else 0

    def _draw_gap(self) -> int:
        return self._rng.randint(max(1, self.every // 2), self.every + self.every // 2)

    @classmethod
    def parse(cls, spec: str | None) -> FaultPlan:
        explicit: dict[int, list[Fault]] = {}
        every, seed, mix = 0, 0, RECOVERABLE
        for raw in (spec or "").split(","):
            item = raw.strip()
            if not item:
                continue
            try:
                if "=" in item:
                    key, value = item.split("=", 1)
                    if key == "every":
                        every = int(value)
                        if every < 2:
                            raise ValueError
                    elif key == "seed":
                        seed = int(value)
                    elif key == "mix":
                        mix = tuple(value.split("+"))
                        bad = [k for k in mix if k not in KINDS]
                        if bad or not mix:
                            raise FaultSpecError(f"unknown fault kind(s) in mix: {bad}")
                    else:
                        raise FaultSpecError(f"unknown fault option {key!r}")
                    continue
                kind, at = item.split("@", 1)
                index, _, param = at.partition(":")
                if kind not in KINDS:
                    raise FaultSpecError(f"unknown fault kind {kind!r} (known: {', '.join(KINDS)})")
                value = float(param) if param else KINDS[kind]
                explicit.setdefault(int(index), []).append(Fault(kind, value))
            except FaultSpecError:
                raise
            except ValueError as exc:
                raise FaultSpecError(
                    f"bad fault item {item!r}: use KIND@N[:PARAM], every=K (K>=2), seed=S, mix=a+b"
                ) from exc
        return cls(explicit, every, mix, seed)

    def at(self, n: int) -> list[Fault]:
        """The faults for the n-th received frame (n counts from 1, call once per n in order)."""
        faults = list(self.explicit.get(n, ()))
        if self.every and n >= self._next:
            kind = self._rng.choice(self.mix)
            faults.append(Fault(kind, KINDS[kind]))
            self._next = n + self._draw_gap()
        return faults
