"""Stop-and-wait requests over a transport (docs/protocol.md §5, §8).

One request is outstanding at a time; its reply is the device frame whose `ack` equals the
request's `seq`. Anything else that arrives is dispatched, never flushed: device events are
acknowledged and queued exactly once, stale or duplicated replies are counted and dropped,
our own frames heard back on a half-duplex line are ignored by the direction bit.
Not thread-safe by itself: SerialBridge serialises access.
"""

from __future__ import annotations

import random
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Protocol

from hw_bridge import messages as m
from hw_bridge.errors import (
    DeviceReset,
    IncompatibleFirmware,
    LinkCorrupt,
    LinkTimeout,
    WrongBaud,
)
from hw_bridge.framing import (
    FLAG_EVENT,
    FLAG_RETRY,
    MAX_ENCODED,
    PROTOCOL_VERSION,
    Frame,
    FrameDecoder,
    encode_frame,
)


class Transport(Protocol):
    port: str
    baud: int

    def read_some(self, timeout: float) -> bytes: ...

    def write(self, data: bytes) -> None: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class LinkTiming:
    """Reply timeout from the baud rate and the USB latency, as the Dynamixel SDK derives it:
    bytes on the wire both ways, twice the adapter's latency timer, plus a processing margin."""

    baud: int
    usb_latency: float = 0.016  # FTDI's default latency timer; 0.001 with low-latency mode
    margin: float = 0.005

    def reply_timeout(self, request_bytes: int) -> float:
        wire = 10.0 * (request_bytes + MAX_ENCODED + 2) / self.baud
        return wire + 2.0 * self.usb_latency + self.margin


@dataclass
class LinkCounters:
    requests: int = 0
    retransmits: int = 0
    timeouts: int = 0
    stale_replies: int = 0
    echoes: int = 0
    events: int = 0
    duplicate_events: int = 0
    ignored_before_session: int = 0
    bad_payloads: int = 0


class Link:
    def __init__(
        self, transport: Transport, timing: LinkTiming, retries: int = 3, seed: int | None = None
    ) -> None:
        self.transport = transport
        self.timing = timing
        self.retries = retries
        self.decoder = FrameDecoder()
        self.counters = LinkCounters()
        self._seq = random.Random(seed).randrange(256)  # a fresh session never starts at 1
        self._inbox: deque[Frame] = deque()
        self.events: deque[tuple[int, Any]] = deque()  # (MsgType, decoded message)
        self.accept_events = False
        self._last_event_seq: int | None = None
        self.last_tx = time.monotonic()
        self.last_retries = 0

    def replace_transport(self, transport: Transport) -> None:
        """After a reconnect: new port, same event history (the device may resend)."""
        self.transport = transport
        self.decoder = FrameDecoder()
        self._inbox.clear()
        self.accept_events = False

    def forget_events(self) -> None:
        """A new boot restarts the device's event numbering."""
        self._last_event_seq = None

    def idle_for(self) -> float:
        return time.monotonic() - self.last_tx

    def _write(self, data: bytes) -> None:
        self.transport.write(data)
        self.last_tx = time.monotonic()

    def request(self, msg_type: int, payload: bytes = b"", retries: int | None = None) -> Frame:
        """Send and wait for the matching reply, resending the same seq on timeout."""
        self._seq = (self._seq + 1) & 0xFF
        seq = self._seq
        tries = (self.retries if retries is None else retries) + 1
        timeout = self.timing.reply_timeout(len(payload) + 12)
        counters = self.decoder.counters
        frames_before, bytes_before, damaged_before = (
            counters.frames,
            counters.bytes,
            counters.damaged,
        )
        self.counters.requests += 1
        for attempt in range(tries):
            flags = FLAG_RETRY if attempt else 0
            self._write(encode_frame(msg_type, seq, 0, flags, payload))
            if attempt:
                self.counters.retransmits += 1
            reply = self._pump(time.monotonic() + timeout, seq, msg_type)
            if reply is not None:
                self.last_retries = attempt
                return self._check(reply)
            self.counters.timeouts += 1
        port, baud = self.transport.port, self.transport.baud
        got = counters.bytes - bytes_before
        damaged = counters.damaged - damaged_before
        if got and counters.frames == frames_before and damaged:
            raise LinkCorrupt(
                f"{port}: {damaged} replies arrived damaged (CRC) and none intact in {tries} "
                "tries: electrical noise, a loose cable or a failing adapter?"
            )
        if got and counters.frames == frames_before:
            raise WrongBaud(
                f"{port}: {got} bytes arrived at {baud} baud but none formed a frame: "
                "wrong baud rate? (use the firmware's rate, e.g. --baud 1000000)"
            )
        name = m.MsgType(msg_type).name
        raise LinkTimeout(
            f"{port}: no reply to {name} after {tries} tries of {timeout * 1e3:.0f} ms "
            "(device hung, unpowered or not our firmware?)"
        )

    def _check(self, reply: Frame) -> Frame:
        if reply.version != PROTOCOL_VERSION:
            raise IncompatibleFirmware(
                f"device speaks protocol version {reply.version}, this host {PROTOCOL_VERSION}"
            )
        if reply.type == m.MsgType.ERROR:
            try:
                err = m.UNSOLICITED[m.MsgType.ERROR].unpack(reply.payload)
            except m.MessageError:
                return reply
            if err.result == m.Result.NOT_READY:
                raise DeviceReset(
                    f"{self.transport.port}: device rebooted (boot id {err.boot_id:08x})",
                    err.boot_id,
                )
            if err.result == m.Result.BAD_VERSION:
                raise IncompatibleFirmware(f"device refuses protocol version {PROTOCOL_VERSION}")
        return reply

    def poll(self, timeout: float) -> None:
        """Dispatch whatever arrives within `timeout`; return early once an event arrived."""
        self._pump(time.monotonic() + timeout, None, None)

    def _pump(self, deadline: float, seq: int | None, msg_type: int | None) -> Frame | None:
        events_before = len(self.events)
        first = True
        while True:
            while self._inbox:
                frame = self._inbox.popleft()
                if self._dispatch(frame, seq, msg_type):
                    return frame
            if seq is None and len(self.events) > events_before:
                return None
            left = deadline - time.monotonic()
            if left <= 0 and not first:
                return None
            first = False  # even a zero timeout looks once at what has arrived
            chunk = self.transport.read_some(max(0.0, left))
            if chunk:
                self._inbox.extend(self.decoder.feed(chunk))

    def _dispatch(self, frame: Frame, seq: int | None, msg_type: int | None) -> bool:
        """True when `frame` is the awaited reply; everything else is handled here."""
        if not frame.from_device:
            self.counters.echoes += 1
            return False
        if frame.flags & FLAG_EVENT:
            self._on_event(frame)
            return False
        if (
            seq is not None
            and frame.ack == seq
            and (frame.type == m.reply_type(msg_type or 0) or frame.type == m.MsgType.ERROR)
        ):
            return True
        self.counters.stale_replies += 1
        return False

    def _on_event(self, frame: Frame) -> None:
        if not self.accept_events:
            self.counters.ignored_before_session += 1  # the device resends after HELLO
            return
        layout = m.UNSOLICITED.get(frame.type)
        try:
            if layout is None:
                raise m.MessageError(f"unknown event type {frame.type:#x}")
            msg = layout.unpack(frame.payload)
        except m.MessageError:
            self.counters.bad_payloads += 1
            return
        self._write(encode_frame(m.MsgType.EVENT_ACK, 0, frame.seq, 0))
        if frame.seq == self._last_event_seq:
            self.counters.duplicate_events += 1  # our previous ack was lost
            return
        self._last_event_seq = frame.seq
        self.counters.events += 1
        self.events.append((frame.type, msg))
