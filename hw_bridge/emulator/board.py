"""The MiniARM board's firmware as an emulator front end (docs/protocol.md is its spec).

It serves the link protocol (COBS frames, HELLO session, reply cache for repeated seqs,
events resent until acknowledged, watchdog), applies the shared limit and velocity rules
(`hw_bridge.bridge.gate_move`, `plan_move`) and drives the arm behind it, whose settling is
the MOVE_DONE and whose touches are the TOUCH events. It keeps its own record of executed
targets, which tests trust over anything the host says. Board-only faults (device resets,
a lying length field, stale bytes at open) are injected here; the wire's are the host's.
"""

from __future__ import annotations

import random
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from hw_bridge import messages as m
from hw_bridge.bridge import ArmConfig, gate_move, plan_move
from hw_bridge.emulator.arm import ArmEvent, KinematicArm, ServoArm
from hw_bridge.emulator.host import PtyDevice
from hw_bridge.faults import BOARD, FaultPlan
from hw_bridge.framing import (
    FLAG_EVENT,
    HEADER,
    PROTOCOL_VERSION,
    Frame,
    FrameDecoder,
    cobs_decode,
    cobs_encode,
    crc16,
    decode_body,
    encode_frame,
)

_WATCHDOG = int(m.Fault.WATCHDOG)  # plain int: enum operators cost a microsecond each
_FRESH = random.SystemRandom()  # boot ids: a restarted emulator is a new boot, whatever --seed


@dataclass(frozen=True)
class Executed:
    """One accepted MOVE, as the device's own record keeps it."""

    target_id: int
    q_urad: tuple[int, ...]
    duration_ms: int
    boot_id: int
    reissue: bool
    device_time_us: int


class BoardFirmware:
    """The link protocol over an arm; a front end of `PtyDevice`."""

    def __init__(
        self,
        arm: ServoArm,
        *,
        watchdog_s: float = 0.5,
        stale_at_open: bool = False,
        protocol: int = PROTOCOL_VERSION,
        schema_hash: int = m.SCHEMA_HASH,
        firmware: tuple[int, int, int] = m.FIRMWARE_VERSION,
        event_resend_s: float = 0.02,
    ) -> None:
        self.arm = arm
        self.config = arm.config
        self.watchdog_s = watchdog_s
        self.stale_at_open = stale_at_open
        self.protocol = protocol
        self.schema_hash = schema_hash
        self.firmware = firmware
        self.event_resend_s = event_resend_s
        self.record: list[Executed] = []
        self._host: PtyDevice | None = None
        self._decoder = FrameDecoder()
        # retained across a warm reset (no-init RAM), lost in a cold one
        self._last_target = 0
        self._last_move: m.MoveReply | None = None
        self._done_target = 0
        self._done_result = m.DoneResult.REACHED
        self._faults = 0
        self._epoch = _FRESH.getrandbits(32) | 1
        self._boot(m.ResetCause.POWER_ON, 0.0)

    # ---- the host's calls -------------------------------------------------------------------

    def attach(self, host: PtyDevice) -> None:
        self._host = host
        self._boot(m.ResetCause.POWER_ON, 0.0)

    @property
    def host(self) -> PtyDevice:
        assert self._host is not None, "attach the firmware to a PtyDevice first"
        return self._host

    def reopened(self) -> None:
        self._decoder = FrameDecoder()

    def split(self, data: bytes, now: float) -> list[bytes]:
        return self._decoder.feed_bodies(data)

    def parse(self, packet: bytes) -> Frame | None:
        frame = self._decoder.check(packet)
        if frame is not None and not frame.from_device:  # our own frames heard back
            self._last_rx = self._now()  # must not hide a silent host
        return frame

    def _now(self) -> float:
        return time.monotonic()

    def serve(
        self, frame: Frame, kinds: dict[str, float | None], now: float
    ) -> list[tuple[bytes, float]]:
        self._take(self.arm.catch_up(now), now)  # the arm as it is now, before the request
        for kind in ("reset_cold_before", "reset_warm_before"):
            if kind in kinds:
                self.reset(kind == "reset_cold_before", now)
                return []
        executed = len(self.record)
        reply = self._handle(frame, now)
        reset_after = next(
            (k for k in ("reset_cold_after", "reset_warm_after") if k in kinds), None
        )
        if reset_after and len(self.record) > executed:
            self._reset_on_done = reset_after == "reset_cold_after"  # once the move completes
            reset_after = None
        if reply is not None and "bogus_len" in kinds:
            reply = _bogus_length(reply)
        replies = [] if reply is None else [(reply, 0.0)]
        if reset_after:
            self.host.transmit(replies, kinds, now, False)
            self.reset(reset_after == "reset_cold_after", now)
            return []
        return replies

    def tick(self, now: float) -> None:
        host = self.host
        if host.hung_since is not None:
            # a hung MCU ran neither its trajectory nor its watchdog: both resume from here
            self.arm.pause(now - host.hung_since)
            self._last_rx = now
        self._take(self.arm.catch_up(now), now)
        if self._session and not self._faults & _WATCHDOG and now - self._last_rx > self.watchdog_s:
            self._faults |= int(m.Fault.WATCHDOG)
            self._take(self.arm.hold(), now)
            self._emit_event(m.EventKind.WATCHDOG, 0, now)
        if (
            self._outbox
            and self._session
            and host.open
            and now - self._last_event_tx >= self.event_resend_s
        ):
            host.send(self._outbox[0][1], now)
            self._last_event_tx = now
            host.counters.events_resent += 1

    def next_wakeup(self, now: float) -> float:
        times = [now + 0.5]
        tick = self.arm.next_tick_at()
        if tick is not None:
            times.append(tick)
        if self._outbox and self._session:
            times.append(self._last_event_tx + self.event_resend_s)
        if self._session and not self._faults & _WATCHDOG:
            times.append(self._last_rx + self.watchdog_s + 1e-3)
        return min(times)

    # ---- what tests look at -----------------------------------------------------------------

    @property
    def boot_id(self) -> int:
        return self._boot_id

    def press_estop(self) -> None:
        """The board's e-stop button: latch, hold, and tell the host."""
        now = self._now()
        self._faults |= int(m.Fault.ESTOP)
        self._take(self.arm.hold(), now)
        self._emit_event(m.EventKind.ESTOP_BUTTON, 0, now)

    def servo_fault(self, joint: int) -> None:
        now = self._now()
        self._faults |= int(m.Fault.SERVO)
        self._take(self.arm.hold(), now)
        self._emit_event(m.EventKind.SERVO_FAULT, joint, now)

    def reset(self, cold: bool, now: float | None = None) -> None:
        """A power cycle (cold) or a soft reset; `now`: the time of the request that caused
        it (requests after it in the same read are served at that time too)."""
        host = self.host
        host.counters.resets += 1
        if cold:
            self._last_target = self._done_target = 0
            self._last_move = None
            self._done_result = m.DoneResult.REACHED
            self._faults = 0
            self._epoch = _FRESH.getrandbits(32) | 1
        else:
            if self.arm.busy:
                self._done_target, self._done_result = self._moving_tid, m.DoneResult.ABORTED
            self._faults &= int(m.Fault.ESTOP)
        self.arm.hold()  # the servos stop where they are; no MOVE_DONE survives a reset
        host.forget_pending()
        self._boot(m.ResetCause.COLD if cold else m.ResetCause.WARM, now or self._now())

    # ---- boot and state -----------------------------------------------------------------------

    def _boot(self, cause: m.ResetCause, now: float) -> None:
        self._boot_id = _FRESH.getrandbits(32) | 1
        self._reset_cause = cause
        self._t0 = now or self._now()
        self._session = False
        self._stale_pending = self.stale_at_open
        self._cache: tuple[int, int, bytes] | None = None
        self._outbox: deque[tuple[int, bytes]] = deque()
        self._event_seq = 0
        self._last_event_tx = 0.0
        self._last_rx = self._t0
        self._moving_tid = 0
        self._reset_on_done: bool | None = None
        self._decoder = FrameDecoder()
        self._tx_seq = 0

    def _device_us(self, now: float) -> int:
        return max(0, int((now - self._t0) * 1e6))  # (a reset may come between now and here)

    def _measured_urad(self, q: np.ndarray | None = None) -> np.ndarray:
        return m.to_urad(self.arm.measured() if q is None else q)

    def _state(self) -> int:
        if self.arm.busy:
            return m.State.MOVING
        return m.State.HOLD if self._faults else m.State.IDLE

    def _take(self, events: list[ArmEvent], now: float) -> None:
        for ev in events:
            if ev.kind == "done":
                assert ev.result is not None
                self._finish(ev.result, ev.q, now)
            else:
                kind = m.EventKind.TOUCH_DOWN if ev.kind == "touch_down" else m.EventKind.TOUCH_UP
                self._emit_event(kind, 0, now, ev.q)

    # ---- events (resent until acknowledged) -----------------------------------------------------

    def _emit(self, msg_type: int, payload: bytes, now: float) -> None:
        self._event_seq = self._event_seq % 255 + 1
        wire = encode_frame(msg_type, self._event_seq, 0, FLAG_EVENT, payload, self.protocol)
        self._outbox.append((self._event_seq, wire))
        if len(self._outbox) > 64:
            self._outbox.popleft()
        if len(self._outbox) == 1 and self._session:
            self.host.send(wire, now)
            self._last_event_tx = now

    def _emit_event(
        self, kind: m.EventKind, arg: int, now: float, q: np.ndarray | None = None
    ) -> None:
        msg = m.EventMsg(kind, self._device_us(now), arg, 0, self._measured_urad(q))
        self._emit(m.MsgType.EVENT, m.UNSOLICITED[m.MsgType.EVENT].pack(msg), now)

    def _finish(self, result: m.DoneResult, q: np.ndarray, now: float) -> None:
        self._done_target, self._done_result = self._moving_tid, result
        if self._reset_on_done is not None:
            self.reset(self._reset_on_done, now)  # the fault: after executing, before MOVE_DONE
            return
        move = self._last_move
        if move is None or move.target_id != self._moving_tid:
            return  # a hold with no move of ours running (after a reset)
        both = np.stack([move.q, self._measured_urad(q)], axis=1)
        msg = m.MoveDoneMsg(
            self._moving_tid, result, move.adjust, move.duration_ms, self._device_us(now), 0, both
        )
        self._emit(m.MsgType.MOVE_DONE, m.UNSOLICITED[m.MsgType.MOVE_DONE].pack(msg), now)

    # ---- the request handlers -------------------------------------------------------------------

    def _reply(self, frame: Frame, payload: bytes, msg_type: int | None = None) -> bytes:
        self._tx_seq = (self._tx_seq + 1) & 0xFF
        rtype = m.reply_type(frame.type) if msg_type is None else msg_type
        return encode_frame(rtype, self._tx_seq, frame.seq, 0, payload, self.protocol)

    def _error(self, frame: Frame, result: m.Result) -> bytes:
        payload = m.UNSOLICITED[m.MsgType.ERROR].pack(m.ErrorReply(result, self._boot_id))
        return self._reply(frame, payload, m.MsgType.ERROR)

    def _handle(self, frame: Frame, now: float) -> bytes | None:
        if frame.from_device:
            return None  # our own frame heard back on a half-duplex bus
        if frame.version != self.protocol:
            return self._error(frame, m.Result.BAD_VERSION)
        if frame.type == m.MsgType.EVENT_ACK:
            if self._outbox and self._outbox[0][0] == frame.ack:
                self._outbox.popleft()
                if self._outbox and self._session:
                    self.host.send(self._outbox[0][1], now)
                    self._last_event_tx = now
            return None
        if self._stale_pending:
            self._stale_pending = False
            old = encode_frame(m.reply_type(m.MsgType.PING), 7, frame.seq ^ 0x55, 0, bytes(9))
            self.host.send(bytes([0x13, 0x37, 0x00, 0x42]) + old[: len(old) // 2] + old, now)
        cache = self._cache
        if cache and self._session and cache[0] == frame.seq and cache[1] == frame.type:
            self.host.counters.cache_hits += 1
            return cache[2]
        layout = m.REQUESTS.get(frame.type)
        if layout is None:
            return self._error(frame, m.Result.UNKNOWN_TYPE)
        try:
            request = layout.unpack(frame.payload)
        except m.MessageError:
            return self._error(frame, m.Result.BAD_REQUEST)
        if frame.type == m.MsgType.HELLO:
            self._session = True
            self._cache = None
            if self._outbox:
                self._last_event_tx = 0.0  # resend what is pending at once
            payload = self._hello_reply()
        elif not self._session:
            return self._error(frame, m.Result.NOT_READY)
        else:
            payload = self._serve(frame.type, request, now)
        reply = self._reply(frame, payload)
        self._cache = (frame.seq, frame.type, reply)
        return reply

    def _hello_reply(self) -> bytes:
        major, minor, patch = self.firmware
        msg = m.HelloReply(
            m.Result.OK,
            self.protocol,
            major,
            minor,
            patch,
            self.schema_hash,
            self._boot_id,
            self._epoch,
            self._reset_cause,
            self.config.n,
        )
        return m.REPLIES[m.MsgType.HELLO].pack(msg)

    def _serve(self, msg_type: int, request: Any, now: float) -> bytes:
        layout = m.REPLIES[msg_type]
        if msg_type == m.MsgType.PING:
            return layout.pack(m.PingReply(m.Result.OK, self._device_us(now)))
        if msg_type == m.MsgType.GET_CONFIG:
            msg = m.ConfigReply(m.Result.OK, self.config.limits_hash, 0, self.config.wire)
            return layout.pack(msg)
        if msg_type == m.MsgType.STATUS:
            c = self.host.counters
            msg = m.StatusReply(
                m.Result.OK,
                self._state(),
                self._faults,
                self._boot_id,
                self._device_us(now),
                self._last_target,
                self._done_target,
                self._done_result,
                c.rx_frames,
                c.rx_errors,
                c.tx_frames,
                c.cache_hits,
                0,
                self._measured_urad(),
            )
            return layout.pack(msg)
        if msg_type == m.MsgType.MOVE:
            return layout.pack(self._move(request, now))
        if msg_type in (m.MsgType.STOP, m.MsgType.ESTOP):
            if msg_type == m.MsgType.ESTOP:
                self._faults |= int(m.Fault.ESTOP)
            self._take(self.arm.hold(), now)
        elif msg_type == m.MsgType.CLEAR_ESTOP:
            self._faults &= ~int(m.Fault.ESTOP)
        elif msg_type == m.MsgType.CLEAR_FAULT:
            self._faults &= ~int(m.Fault.WATCHDOG | m.Fault.SERVO)
        return layout.pack(m.SimpleReply(m.Result.OK, self._faults))

    def _move(self, req: m.MoveReq, now: float) -> m.MoveReply:
        def answer(result: m.Result) -> m.MoveReply:
            return m.MoveReply(
                result, 0, req.target_id, self._last_target, req.duration_ms, 0, req.q
            )

        refused = gate_move(req.target_id, self._last_target, self._faults, self.arm.busy)
        repeat = refused == m.Result.DUPLICATE and req.target_id == self._last_target
        if repeat and self._last_move is not None:
            return self._last_move._replace(result=m.Result.DUPLICATE)
        if refused is not None:
            return answer(refused)
        plan = plan_move(
            self.config,
            m.to_urad(self.arm.goal),
            req.q,
            req.duration_ms,
            clamp=bool(req.flags & m.MoveFlag.CLAMP),
        )
        if not plan.accepted:
            return answer(plan.result)
        self._last_target = self._moving_tid = req.target_id
        reply = m.MoveReply(
            m.Result.OK,
            plan.adjust,
            req.target_id,
            req.target_id,
            plan.duration_ms,
            0,
            plan.q_urad,
        )
        self._last_move = reply
        self.record.append(
            Executed(
                req.target_id,
                tuple(int(v) for v in plan.q_urad),
                plan.duration_ms,
                self._boot_id,
                bool(req.flags & m.MoveFlag.REISSUE),
                self._device_us(now),
            )
        )
        duration = np.full(self.config.n, plan.duration_ms / 1e3)
        self.arm.command(m.from_urad(plan.q_urad), duration)
        return reply


def _bogus_length(reply: bytes) -> bytes:
    """The same frame with a length field that lies, and a CRC that matches the lie."""
    frame = decode_body(cobs_decode(reply[1:-1]))
    fake = min(255, len(frame.payload) + 37)
    body = HEADER.pack(frame.version, frame.type, frame.seq, frame.ack, frame.flags, fake)
    body += frame.payload
    body += crc16(body).to_bytes(2, "big")
    return b"\x00" + cobs_encode(body) + b"\x00"


FIRMWARE_OPTIONS = frozenset(
    ("watchdog_s", "stale_at_open", "protocol", "schema_hash", "firmware", "event_resend_s")
)


class BoardEmulator(PtyDevice):
    """The board on a pty: `PtyDevice` + `BoardFirmware` + an arm. Given an ArmConfig
    instead of an arm, the arm is a `KinematicArm` (the link tests' arm)."""

    def __init__(
        self,
        arm: ServoArm | ArmConfig,
        link: str | None = None,
        *,
        faults: str | FaultPlan | None = None,
        seed: int = 0,
        lag_s: float = 0.0,
        noise_urad: float = 0.0,
        **options: Any,
    ) -> None:
        """`options`: BoardFirmware's (watchdog_s, stale_at_open, protocol, ...) and
        PtyDevice's (baud, realistic, latency_ms, echo)."""
        firmware = {k: v for k, v in options.items() if k in FIRMWARE_OPTIONS}
        host = {k: v for k, v in options.items() if k not in FIRMWARE_OPTIONS}
        if isinstance(arm, ArmConfig):
            arm = KinematicArm(arm, lag_s=lag_s, noise_urad=noise_urad, seed=seed)
        self.firmware = BoardFirmware(arm, **firmware)
        self.arm = arm
        self.config = arm.config
        plan = faults if isinstance(faults, FaultPlan) else FaultPlan.parse(faults, BOARD)
        super().__init__(self.firmware, link, faults=plan, seed=seed, **host)

    @property
    def record(self) -> list[Executed]:
        with self.lock:
            return list(self.firmware.record)

    @property
    def moves_executed(self) -> int:
        return len(self.record)

    @property
    def boot_id(self) -> int:
        return self.firmware.boot_id

    def press_estop(self) -> None:
        self.submit(self.firmware.press_estop)

    def reset(self, cold: bool = True) -> None:
        self.submit(lambda: self.firmware.reset(cold))

    def servo_fault(self, joint: int) -> None:
        self.submit(lambda: self.firmware.servo_fault(joint))
