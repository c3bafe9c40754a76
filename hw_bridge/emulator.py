"""The board's firmware, simulated behind a real pseudo-terminal (docs/protocol.md is its spec).

The host side opens the pty's slave (published at a stable symlink) with pyserial exactly as
it opens /dev/ttyUSB0. The emulator serves the link protocol, applies the shared limit and
velocity rules (`hw_bridge.bridge.plan_move`), interpolates with the shared minimum-jerk
profile by device time, and keeps its own record of executed targets, which tests trust
over anything the host says. Faults are injected by received-frame count (hw_bridge.faults).
"""

from __future__ import annotations

import contextlib
import heapq
import os
import queue
import random
import select
import termios
import threading
import time
import tty
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hw_bridge import messages as m
from hw_bridge.bridge import SETTLE_TOLERANCE_URAD, ArmConfig, gate_move, plan_move
from hw_bridge.faults import Fault, FaultPlan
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
from ik.trajectory import Segment

_WATCHDOG = int(m.Fault.WATCHDOG)  # plain int: enum operators cost a microsecond each
_BAUD_OF_SPEED = {
    getattr(termios, name): int(name[1:])
    for name in dir(termios)
    if name.startswith("B") and name[1:].isdigit()
}


@dataclass(frozen=True)
class Executed:
    """One accepted MOVE, as the device's own record keeps it."""

    target_id: int
    q_urad: tuple[int, ...]
    duration_ms: int
    boot_id: int
    reissue: bool
    device_time_us: int


@dataclass
class EmulatorCounters:
    rx_frames: int = 0
    rx_errors: int = 0
    tx_frames: int = 0
    cache_hits: int = 0
    faults: int = 0
    resets: int = 0
    garbled_chunks: int = 0
    tx_overflow: int = 0
    events_resent: int = 0
    by_fault: dict[str, int] = field(default_factory=dict)


class DeviceEmulator:
    """A MiniARM board on a pty. Use as a context manager (thread) or `run_forever()`."""

    def __init__(
        self,
        config: ArmConfig,
        link: str | None = None,
        *,
        baud: int = 1_000_000,
        realistic: bool = False,
        latency_ms: float = 1.0,
        faults: str | FaultPlan | None = None,
        seed: int = 0,
        watchdog_s: float = 0.5,
        lag_s: float = 0.0,
        noise_urad: float = 0.0,
        echo: bool = False,
        stale_at_open: bool = False,
        protocol: int = PROTOCOL_VERSION,
        schema_hash: int = m.SCHEMA_HASH,
        firmware: tuple[int, int, int] = m.FIRMWARE_VERSION,
        event_resend_s: float = 0.02,
        settle_timeout_s: float = 0.5,
        tick_s: float = 0.005,
    ) -> None:
        self.config = config
        self.link = link
        self.baud = baud
        self.realistic = realistic
        self.latency = latency_ms / 1e3
        self.plan = faults if isinstance(faults, FaultPlan) else FaultPlan.parse(faults)
        self.watchdog_s = watchdog_s
        self.lag_s = lag_s
        self.noise_urad = noise_urad
        self.echo = echo
        self.stale_at_open = stale_at_open
        self.protocol = protocol
        self.schema_hash = schema_hash
        self.firmware = firmware
        self.event_resend_s = event_resend_s
        self.settle_timeout_s = settle_timeout_s
        self.tick_s = tick_s
        self.counters = EmulatorCounters()
        self._rng = random.Random(seed)
        self._noise = np.random.default_rng(seed)
        self._lock = threading.RLock()
        self._calls: queue.SimpleQueue[tuple[Callable[[], Any], queue.SimpleQueue[Any]]] = (
            queue.SimpleQueue()
        )
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        self._stopping = False
        self._thread: threading.Thread | None = None
        self._record: list[Executed] = []
        self._n_rx = 0
        self._master: int | None = None
        self._slave: int | None = None
        self.path = ""
        self._return_at: float | None = None  # port vanished: when it comes back
        self._gone = False
        self._hung_until = 0.0
        self._hung_since: float | None = None
        self._settle_start = 0.0
        self._lagging = False
        self._tx_heap: list[tuple[float, int, bytes]] = []
        self._tx_count = 0
        self._wire_free = 0.0
        self._rx_queue: deque[tuple[float, bytes, list[Fault]]] = deque()
        self._blackout = 0
        self._baud_checked = -1.0
        self._baud_ok = True
        # the arm itself survives every reset: it holds where it is
        self._q_phys = np.asarray(config.home, dtype=float).copy()
        self._last_phys_update = time.monotonic()
        self._touching = config.touching(self._q_phys)
        # retained across a warm reset (no-init RAM), lost in a cold one
        self._last_target = 0
        self._last_move: m.MoveReply | None = None
        self._done_target = 0
        self._done_result = m.DoneResult.REACHED
        self._faults = 0
        self._epoch = self._rng.getrandbits(32) | 1
        self._boot(m.ResetCause.POWER_ON)
        self._open_pty()

    # ---- life cycle -------------------------------------------------------------------------

    def __enter__(self) -> DeviceEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> DeviceEmulator:
        self._thread = threading.Thread(target=self.run_forever, name="emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stopping = True
        self._wake()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
        self._thread = None
        self._close_pty()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._wake_r = self._wake_w = -1

    def request_stop(self) -> None:
        """Safe from a signal handler: the loop ends at its next wake-up."""
        self._stopping = True
        self._wake()

    def run_forever(self) -> None:
        while not self._stopping:
            now = time.monotonic()
            with self._lock:
                self._run_calls()
                self._tick(now)
                timeout = self._next_wakeup(now)
                master = self._master if now >= self._hung_until else None
            fds = [self._wake_r] if master is None else [self._wake_r, master]
            try:
                ready, _, _ = select.select(fds, [], [], timeout)
            except (OSError, ValueError):
                continue  # the pty was closed under us by a vanish; the next tick reopens
            if self._wake_r in ready:
                with contextlib.suppress(OSError):
                    os.read(self._wake_r, 4096)
            if master is not None and master in ready:
                try:
                    data = os.read(master, 65536)
                except OSError:
                    data = b""
                if data:
                    with self._lock:
                        self._on_bytes(data, time.monotonic())

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")

    def _submit(self, fn: Callable[[], Any]) -> Any:
        """Run `fn` on the emulator's loop (or directly when no loop runs)."""
        if self._thread is None or self._thread is threading.current_thread():
            with self._lock:
                return fn()
        done: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._calls.put((fn, done))
        self._wake()
        return done.get(timeout=5)

    def _run_calls(self) -> None:
        while not self._calls.empty():
            try:
                fn, done = self._calls.get_nowait()
            except queue.Empty:
                return
            done.put(fn())

    # ---- what tests look at -----------------------------------------------------------------

    @property
    def record(self) -> list[Executed]:
        with self._lock:
            return list(self._record)

    @property
    def boot_id(self) -> int:
        return self._boot_id

    @property
    def q_physical(self) -> np.ndarray:
        with self._lock:
            return self._q_phys.copy()

    def press_estop(self) -> None:
        """The board's e-stop button: latch, hold, and tell the host."""
        self._submit(self._estop_button)

    def reset(self, cold: bool = True) -> None:
        self._submit(lambda: self._reset(cold))

    def vanish(self, seconds: float | None) -> None:
        self._submit(lambda: self._vanish(seconds, time.monotonic()))

    def servo_fault(self, joint: int) -> None:
        self._submit(lambda: self._servo_fault(joint))

    # ---- the pty ------------------------------------------------------------------------------

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # a pty starts cooked, with echo
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.path = os.ttyname(slave)
        if self.link:
            tmp = f"{self.link}.tmp{os.getpid()}"
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            os.symlink(self.path, tmp)
            os.replace(tmp, self.link)
        self._decoder = FrameDecoder()

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        if self.link:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.link)

    @property
    def port(self) -> str:
        """The path a host should open: the stable symlink if there is one."""
        return self.link or self.path

    def _vanish(self, seconds: float | None, now: float) -> None:
        self._close_pty()
        self._tx_heap.clear()
        self._rx_queue.clear()
        self._gone = seconds is None
        self._return_at = None if seconds is None else now + seconds

    def _host_baud(self) -> int | None:
        try:
            return _BAUD_OF_SPEED.get(termios.tcgetattr(self._master)[5])
        except (termios.error, OSError, TypeError):
            return None

    def _write(self, data: bytes) -> None:
        if self._master is None:
            return
        try:
            os.write(self._master, data)
        except BlockingIOError:
            self.counters.tx_overflow += 1  # nobody reads: the UART's bytes fall on the floor
        except OSError:
            pass

    def _send(self, data: bytes, now: float, delay: float = 0.0) -> None:
        due = now + delay
        if self.realistic:
            start = max(now, self._wire_free)
            self._wire_free = start + len(data) * 10 / self.baud
            due = max(due, self._wire_free + self.latency)
        if due <= now:
            self._write(data)
        else:
            self._tx_count += 1
            heapq.heappush(self._tx_heap, (due, self._tx_count, data))

    # ---- boot, reset, latches -------------------------------------------------------------------

    def _boot(self, cause: m.ResetCause) -> None:
        self._boot_id = self._rng.getrandbits(32) | 1
        self._reset_cause = cause
        self._t0 = time.monotonic()
        self._session = False
        self._stale_pending = self.stale_at_open
        self._cache: tuple[int, int, bytes] | None = None
        self._outbox: deque[tuple[int, bytes]] = deque()
        self._event_seq = 0
        self._last_event_tx = 0.0
        self._last_rx = time.monotonic()
        self._segment: Segment | None = None
        self._seg_start = 0.0
        self._moving_tid = 0
        self._settling = False
        self._reset_on_done: bool | None = None
        self._setpoint = self._q_phys.copy()
        self._decoder = FrameDecoder()
        self._tx_seq = 0

    def _reset(self, cold: bool) -> None:
        self.counters.resets += 1
        if cold:
            self._last_target = self._done_target = 0
            self._last_move = None
            self._done_result = m.DoneResult.REACHED
            self._faults = 0
            self._epoch = self._rng.getrandbits(32) | 1
        else:
            if self._segment is not None or self._settling:
                self._done_target, self._done_result = self._moving_tid, m.DoneResult.ABORTED
            self._faults &= int(m.Fault.ESTOP)
        self._tx_heap.clear()
        self._rx_queue.clear()
        self._boot(m.ResetCause.COLD if cold else m.ResetCause.WARM)

    def _device_us(self, now: float) -> int:
        return int((now - self._t0) * 1e6)

    def _measured_urad(self) -> np.ndarray:
        q = m.to_urad(self._q_phys).astype(np.int64)
        if self.noise_urad:
            q += np.round(self._noise.normal(0.0, self.noise_urad, q.shape)).astype(np.int64)
        return q.astype(np.int32)

    def _state(self) -> m.State:
        if self._segment is not None or self._settling:
            return m.State.MOVING
        return m.State.HOLD if self._faults else m.State.IDLE

    def _abort_motion(self, now: float) -> None:
        if self._segment is None and not self._settling:
            return
        self._setpoint = self._q_phys.copy()
        self._segment = None
        self._settling = False
        self._finish(m.DoneResult.ABORTED, now)

    def _estop_button(self) -> None:
        now = time.monotonic()
        self._faults |= int(m.Fault.ESTOP)
        self._abort_motion(now)
        self._emit_event(m.EventKind.ESTOP_BUTTON, 0, now)

    def _servo_fault(self, joint: int) -> None:
        now = time.monotonic()
        self._faults |= int(m.Fault.SERVO)
        self._abort_motion(now)
        self._emit_event(m.EventKind.SERVO_FAULT, joint, now)

    # ---- events (resent until acknowledged) -----------------------------------------------------

    def _emit(self, msg_type: int, payload: bytes, now: float) -> None:
        self._event_seq = self._event_seq % 255 + 1
        wire = encode_frame(msg_type, self._event_seq, 0, FLAG_EVENT, payload, self.protocol)
        self._outbox.append((self._event_seq, wire))
        if len(self._outbox) > 64:
            self._outbox.popleft()
        if len(self._outbox) == 1 and self._session:
            self._send(wire, now)
            self._last_event_tx = now

    def _emit_event(self, kind: m.EventKind, arg: int, now: float) -> None:
        msg = m.EventMsg(kind, self._device_us(now), arg, 0, self._measured_urad())
        self._emit(m.MsgType.EVENT, m.UNSOLICITED[m.MsgType.EVENT].pack(msg), now)

    def _finish(self, result: m.DoneResult, now: float) -> None:
        self._done_target, self._done_result = self._moving_tid, result
        if self._reset_on_done is not None:
            self._reset(self._reset_on_done)  # the fault: reset after executing, before MOVE_DONE
            return
        move = self._last_move
        assert move is not None and move.target_id == self._moving_tid
        q = np.stack([move.q, self._measured_urad()], axis=1)
        msg = m.MoveDoneMsg(
            self._moving_tid, result, move.adjust, move.duration_ms, self._device_us(now), 0, q
        )
        self._emit(m.MsgType.MOVE_DONE, m.UNSOLICITED[m.MsgType.MOVE_DONE].pack(msg), now)

    # ---- the periodic part ----------------------------------------------------------------------

    def _tick(self, now: float) -> None:
        returning = self._return_at is not None and now >= self._return_at
        if self._master is None and not self._gone and returning:
            self._return_at = None
            self._open_pty()
        while self._tx_heap and self._tx_heap[0][0] <= now:
            self._write(heapq.heappop(self._tx_heap)[2])
        while self._rx_queue and self._rx_queue[0][0] <= now:
            _, body, faults = self._rx_queue.popleft()
            self._on_body(body, faults, now)
        if now < self._hung_until:
            return
        if self._hung_since is not None:
            # a hung MCU ran neither its trajectory nor its watchdog: both resume from here
            paused = now - self._hung_since
            self._hung_since = None
            self._seg_start += paused
            self._settle_start += paused
            self._last_rx = now
        self._advance_arm(now)
        if self._session and not self._faults & _WATCHDOG and now - self._last_rx > self.watchdog_s:
            self._faults |= int(m.Fault.WATCHDOG)
            self._abort_motion(now)
            self._emit_event(m.EventKind.WATCHDOG, 0, now)
        if (
            self._outbox
            and self._session
            and self._master is not None
            and now - self._last_event_tx >= self.event_resend_s
        ):
            self._send(self._outbox[0][1], now)
            self._last_event_tx = now
            self.counters.events_resent += 1

    def _advance_arm(self, now: float) -> None:
        dt = now - self._last_phys_update
        self._last_phys_update = now
        if self._segment is None and not self._settling and not self._lagging:
            return  # holding still: nothing moves, nothing to detect
        if self._segment is not None:
            elapsed = now - self._seg_start
            self._setpoint = self._segment.position(min(elapsed, self._segment.duration))
            if elapsed >= self._segment.duration:
                self._segment = None
                self._settling = True
                self._settle_start = now
        if self.lag_s > 0:
            self._q_phys += (1.0 - np.exp(-dt / self.lag_s)) * (self._setpoint - self._q_phys)
            self._lagging = bool(np.max(np.abs(self._setpoint - self._q_phys)) > 1e-7)
        else:
            self._q_phys = self._setpoint.copy()
        touching = self.config.touching(self._q_phys)
        if touching != self._touching:
            self._touching = touching
            kind = m.EventKind.TOUCH_DOWN if touching else m.EventKind.TOUCH_UP
            self._emit_event(kind, 0, now)
        if self._settling:
            error = np.abs(m.to_urad(self._q_phys) - m.to_urad(self._setpoint))
            if error.max(initial=0) <= SETTLE_TOLERANCE_URAD:
                self._settling = False
                self._finish(m.DoneResult.REACHED, now)
            elif now - self._settle_start > self.settle_timeout_s:
                self._settling = False
                self._finish(m.DoneResult.TIMEOUT, now)

    def _next_wakeup(self, now: float) -> float:
        times = [now + 0.5]
        if self._master is None:
            times.append(now + 0.01)
        if self._segment is not None:
            times.append(min(now + self.tick_s, self._seg_start + self._segment.duration))
        if self._settling:
            times.append(now + min(self.tick_s, 0.001))
        if self._tx_heap:
            times.append(self._tx_heap[0][0])
        if self._rx_queue:
            times.append(self._rx_queue[0][0])
        if self._outbox and self._session:
            times.append(self._last_event_tx + self.event_resend_s)
        if self._session and not self._faults & _WATCHDOG:
            times.append(self._last_rx + self.watchdog_s + 1e-3)
        if now < self._hung_until:
            return min(0.5, self._hung_until - now)
        return max(0.0, min(times) - now)

    # ---- receiving ------------------------------------------------------------------------------

    def _on_bytes(self, data: bytes, now: float) -> None:
        if self.echo:
            self._write(data)  # a half-duplex adapter hears its own transmission
        if now - self._baud_checked > 0.02:  # the host may reopen at another rate any time
            self._baud_checked = now
            self._baud_ok = self._host_baud() in (None, self.baud)
        if not self._baud_ok:
            # the UART samples at the wrong rate: framing errors, and junk that looks like data
            self.counters.garbled_chunks += 1
            self._send(self._rng.randbytes(len(data)), now)
            return
        for body in self._decoder.feed_bodies(data):
            self._n_rx += 1
            faults = self.plan.at(self._n_rx)
            if self.realistic:
                due = now + self.latency + (len(body) + 2) * 10 / self.baud
                if self._rx_queue:
                    due = max(due, self._rx_queue[-1][0])
                self._rx_queue.append((due, body, faults))
            else:
                self._on_body(body, faults, now)

    def _on_body(self, body: bytes, faults: list[Fault], now: float) -> None:
        kinds = {f.kind: f.param for f in faults}
        for kind in kinds:
            self.counters.faults += 1
            self.counters.by_fault[kind] = self.counters.by_fault.get(kind, 0) + 1
        if "corrupt_rx" in kinds:
            flipped = bytearray(body)
            flipped[self._rng.randrange(len(flipped))] ^= 1 << self._rng.randrange(8)
            body = bytes(flipped)
        frame = self._decoder.check(body)
        if frame is None:
            self.counters.rx_errors += 1
            return
        self.counters.rx_frames += 1
        if not frame.from_device:  # our own frames heard back must not hide a silent host
            self._last_rx = now
        if "blackout" in kinds:
            self._blackout = int(kinds["blackout"] or 0)
        lost = self._blackout > 0
        self._blackout = max(0, self._blackout - 1)
        if "drop_rx" in kinds:
            return
        for kind in ("reset_cold_before", "reset_warm_before"):
            if kind in kinds:
                self._reset(kind == "reset_cold_before")
                return
        if "vanish" in kinds or "gone" in kinds:
            self._vanish(kinds.get("vanish"), now)
            return
        if "hang" in kinds:
            param = kinds["hang"]
            self._hung_since = now
            self._hung_until = float("inf") if param is None else now + param
            return
        executed = len(self._record)
        reply = self._handle(frame, now)
        reset_after = next(
            (k for k in ("reset_cold_after", "reset_warm_after") if k in kinds), None
        )
        if reset_after and len(self._record) > executed:
            self._reset_on_done = reset_after == "reset_cold_after"  # once the move completes
            reset_after = None
        if reply is not None:
            self._transmit(reply, kinds, now, lost)
        if reset_after:
            self._reset(reset_after == "reset_cold_after")

    def _transmit(
        self, reply: bytes, kinds: dict[str, float | None], now: float, lost: bool
    ) -> None:
        self.counters.tx_frames += 1
        if lost or "drop_tx" in kinds:
            return
        if "garbage" in kinds:
            burst = self._rng.randbytes(self._rng.randint(1, 64))
            self._send(burst, now)
        if "bogus_len" in kinds:
            self._send(_bogus_length(reply), now)
            return
        if "corrupt_tx" in kinds:
            noisy = bytearray(reply)
            noisy[self._rng.randrange(1, len(noisy) - 1)] ^= self._rng.randint(1, 255)
            reply = bytes(noisy)
        if "delay_tx" in kinds:
            self._send(reply, now, delay=float(kinds["delay_tx"] or 0.0))
            return
        self._send(reply, now)
        if "dup_tx" in kinds:
            self._send(reply, now)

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
                    self._send(self._outbox[0][1], now)
                    self._last_event_tx = now
            return None
        if self._stale_pending:
            self._stale_pending = False
            old = encode_frame(m.reply_type(m.MsgType.PING), 7, frame.seq ^ 0x55, 0, bytes(9))
            self._send(bytes([0x13, 0x37, 0x00, 0x42]) + old[: len(old) // 2] + old, now)
        cache = self._cache
        if cache and self._session and cache[0] == frame.seq and cache[1] == frame.type:
            self.counters.cache_hits += 1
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
            c = self.counters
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
            self._abort_motion(now)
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

        busy = self._segment is not None or self._settling
        refused = gate_move(req.target_id, self._last_target, self._faults, busy)
        repeat = refused == m.Result.DUPLICATE and req.target_id == self._last_target
        if repeat and self._last_move is not None:
            return self._last_move._replace(result=m.Result.DUPLICATE)
        if refused is not None:
            return answer(refused)
        plan = plan_move(
            self.config,
            m.to_urad(self._setpoint),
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
        self._record.append(
            Executed(
                req.target_id,
                tuple(int(v) for v in plan.q_urad),
                plan.duration_ms,
                self._boot_id,
                bool(req.flags & m.MoveFlag.REISSUE),
                self._device_us(now),
            )
        )
        self._segment = Segment(
            self._setpoint.copy(), m.from_urad(plan.q_urad), plan.duration_ms / 1e3
        )
        self._seg_start = now
        return reply


def _bogus_length(reply: bytes) -> bytes:
    """The same frame with a length field that lies, and a CRC that matches the lie."""
    frame = decode_body(cobs_decode(reply[1:-1]))
    fake = min(255, len(frame.payload) + 37)
    body = HEADER.pack(frame.version, frame.type, frame.seq, frame.ack, frame.flags, fake)
    body += frame.payload
    body += crc16(body).to_bytes(2, "big")
    return b"\x00" + cobs_encode(body) + b"\x00"
