"""`SerialBridge`: the Bridge over the link protocol, with the recovery rules of
docs/protocol.md §9 — exactly-once moves by strictly increasing target id, reconnect and
resume, re-handshake after a reset, one flagged re-issue of the same absolute pose when a
cold reset leaves a move's fate unknown, and a heartbeat that keeps the watchdog fed.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from hw_bridge import messages as m
from hw_bridge.bridge import (
    AckStatus,
    ArmConfig,
    BridgeEvent,
    BridgeStatus,
    DeviceInfo,
    MoveAck,
    MoveDone,
    move_ack,
    move_request,
)
from hw_bridge.errors import (
    BridgeError,
    DeviceReset,
    IncompatibleFirmware,
    LimitsMismatch,
    LinkLost,
    LinkTimeout,
    MoveTimeout,
    PortMissing,
    WrongBaud,
)
from hw_bridge.framing import PROTOCOL_VERSION
from hw_bridge.link import Link, LinkTiming
from hw_bridge.transport import SerialTransport

T = TypeVar("T")
E = TypeVar("E", bound=int)
RECOVERABLE = (LinkTimeout, LinkLost, DeviceReset)


def _wire_enum(cls: Callable[[int], E], value: int, what: str) -> E:
    """A code from the wire that this host's table must know (a schema-equal firmware bug)."""
    try:
        return cls(value)
    except ValueError:
        raise IncompatibleFirmware(
            f"device sent {what} {value}, unknown to protocol {PROTOCOL_VERSION}"
        ) from None


@dataclass
class _Pending:
    """The last move sent whose completion we have not seen."""

    target_id: int
    q_urad: np.ndarray
    duration_ms: int
    clamp: bool
    exec_ms: int = 0  # the duration the device executes (after stretching), once accepted
    reissue: bool = False  # set by recovery: send again with the REISSUE flag
    reissued: bool = False


class SerialBridge:
    """The MiniARM board over a serial port. Thread-safe; use as a context manager."""

    DONE_KEPT = 64  # completed moves kept for a late wait_done (oldest forgotten first)

    def __init__(
        self,
        port: str,
        baud: int = 1_000_000,
        *,
        config: ArmConfig | None = None,
        usb_latency: float | None = None,
        retries: int = 3,
        heartbeat: float | None = 0.1,
        reconnect_timeout: float = 2.0,
        max_recoveries: int = 6,
        seed: int | None = None,
    ) -> None:
        self.port = port
        self.baud = baud
        self._expected = config
        self._config: ArmConfig | None = config
        self._usb_latency = usb_latency
        self._retries = retries
        self._heartbeat = heartbeat
        self._reconnect_timeout = reconnect_timeout
        self._max_recoveries = max_recoveries
        self._seed = seed
        self._lock = threading.RLock()
        self._link: Link | None = None
        self._info: DeviceInfo | None = None
        self._boot_id: int | None = None
        self._epoch: int | None = None
        self._last_acked = 0
        self._last_done = 0
        self._pending: _Pending | None = None
        self._done: OrderedDict[int, MoveDone] = OrderedDict()
        # from MOVE_DONE, for a lost MOVE reply
        self._done_acks: OrderedDict[int, MoveAck] = OrderedDict()
        self._events: list[BridgeEvent] = []
        self._q_measured: np.ndarray | None = None
        self._hb_stop = threading.Event()
        self._hb_thread: threading.Thread | None = None
        self.heartbeat_error: BridgeError | None = None
        self.log: list[dict[str, Any]] = []  # link events for the replay log
        self.recoveries = 0

    # ---- connection -------------------------------------------------------------------------

    def __enter__(self) -> SerialBridge:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def connect(self) -> DeviceInfo:
        with self._lock:
            self._close_link()  # connect() again: a fresh port and handshake, not a second one
            self._open()
            try:
                self._with_recovery(self._handshake)
            except BaseException:
                self._close_link()
                raise
        running = self._hb_thread is not None and self._hb_thread.is_alive()
        if self._heartbeat and not running:  # a second connect() keeps the one heartbeat
            self._hb_stop.clear()
            self._hb_thread = threading.Thread(
                target=self._heartbeat_loop, name="heartbeat", daemon=True
            )
            self._hb_thread.start()
        assert self._info is not None
        return self._info

    def close(self) -> None:
        self._hb_stop.set()
        if self._hb_thread is not None:
            self._hb_thread.join(timeout=2)
            self._hb_thread = None
        with self._lock:
            self._close_link()

    def _open(self) -> None:
        transport = SerialTransport(self.port, self.baud)
        latency = self._usb_latency
        if latency is None:
            latency = 0.001 if transport.low_latency else 0.016
        timing = LinkTiming(self.baud, latency)
        if self._link is None:
            self._link = Link(transport, timing, self._retries, self._seed)
        else:
            self._link.replace_transport(transport)
            self._link.timing = timing
        self._log("open", low_latency=transport.low_latency)

    def _close_link(self) -> None:
        if self._link is not None:
            self._link.transport.close()

    @property
    def link(self) -> Link:
        if self._link is None:
            raise LinkLost(f"{self.port}: not connected (call connect() first)")
        return self._link

    @property
    def config(self) -> ArmConfig:
        if self._config is None:
            raise LinkLost(f"{self.port}: not connected (call connect() first)")
        return self._config

    @property
    def info(self) -> DeviceInfo | None:
        return self._info

    def _log(self, event: str, **fields: Any) -> None:
        self.log.append({"t": time.time(), "event": event, **fields})

    def _call(self, msg_type: m.MsgType, payload: bytes = b"", retries: int | None = None) -> Any:
        frame = self.link.request(msg_type, payload, retries)
        layout = m.REPLIES[msg_type]
        name = m.MsgType(msg_type).name
        try:
            if frame.type == m.MsgType.ERROR:
                err = m.UNSOLICITED[m.MsgType.ERROR].unpack(frame.payload)
                code = _wire_enum(m.Result, err.result, "error code")
                raise IncompatibleFirmware(f"device answered {name} with {code.name}")
            reply = layout.unpack(frame.payload)
        except m.MessageError as exc:
            raise IncompatibleFirmware(f"malformed {name} reply: {exc}") from exc
        self._drain_events()
        return reply

    def _handshake(self, retries: int | None = None) -> None:
        link = self.link
        hello_req = m.REQUESTS[m.MsgType.HELLO].pack(m.HelloReq(PROTOCOL_VERSION, m.SCHEMA_HASH))
        hello: m.HelloReply = self._call(m.MsgType.HELLO, hello_req, retries)
        if hello.protocol != PROTOCOL_VERSION or hello.schema_hash != m.SCHEMA_HASH:
            raise IncompatibleFirmware(
                f"firmware {hello.fw_major}.{hello.fw_minor}.{hello.fw_patch} speaks protocol "
                f"{hello.protocol} with schema {hello.schema_hash:08x}; this host speaks "
                f"{PROTOCOL_VERSION} with {m.SCHEMA_HASH:08x}: update firmware or host"
            )
        rebooted = self._boot_id is not None and hello.boot_id != self._boot_id
        lost_memory = self._epoch is not None and hello.epoch != self._epoch
        if self._boot_id is None or rebooted:
            link.forget_events()
        if rebooted:
            cause = _wire_enum(m.ResetCause, hello.reset_cause, "reset cause").name.lower()
            self._log(
                "boot_change",
                old=self._boot_id,
                new=hello.boot_id,
                cause=cause,
                memory_lost=lost_memory,
            )
        self._boot_id, self._epoch = hello.boot_id, hello.epoch
        link.accept_events = True
        cfg: m.ConfigReply = self._call(m.MsgType.GET_CONFIG)
        if self._expected is not None:
            if cfg.n != self._expected.n or cfg.limits_hash != self._expected.limits_hash:
                raise LimitsMismatch(
                    f"device limits hash {cfg.limits_hash:08x} ({cfg.n} joints) differs from the "
                    f"model's {self._expected.limits_hash:08x} ({self._expected.n} joints): "
                    "flash the firmware built from this model"
                )
        else:
            try:
                self._config = ArmConfig.from_wire(cfg.joints)
            except ValueError as exc:
                raise IncompatibleFirmware(f"device joint table refused: {exc}") from None
        self._info = DeviceInfo(
            "serial",
            self.port,
            self.baud,
            hello.protocol,
            (hello.fw_major, hello.fw_minor, hello.fw_patch),
            hello.schema_hash,
            hello.boot_id,
            cfg.limits_hash,
            hello.reset_cause,
        )
        st = self._status_raw()
        self._after_status(st, lost_memory)

    def _after_status(self, st: m.StatusReply, lost_memory: bool) -> None:
        """Settle the pending move's fate from what the device remembers."""
        self._q_measured = m.from_urad(st.q)
        p = self._pending
        if p is None or p.target_id in self._done:
            return
        if st.last_target >= p.target_id:
            if st.done_target >= p.target_id and st.last_target == p.target_id:
                self._done.setdefault(
                    p.target_id,
                    MoveDone(
                        p.target_id,
                        _wire_enum(m.DoneResult, st.done_result, "move result"),
                        m.from_urad(st.q),
                        st.device_time_us / 1e6,
                        from_status=True,
                        reissued=p.reissued,
                    ),
                )
        elif lost_memory:
            p.reissue = True  # the device forgot: it may or may not have executed the move

    def _recover(self, exc: BridgeError) -> None:
        """Reconnect if needed, HELLO again, re-read the device's state."""
        self.recoveries += 1
        self._log("recover", cause=type(exc).__name__, detail=str(exc))
        if not isinstance(exc, DeviceReset):
            self._close_link()
            deadline = time.monotonic() + self._reconnect_timeout
            while True:
                try:
                    self._open()
                    break
                except LinkLost as err:  # PortMissing included: not back yet
                    if time.monotonic() > deadline:
                        raise PortMissing(
                            f"{self.port} did not come back within {self._reconnect_timeout:.1f} s"
                            f" ({err}); after: {exc}"
                        ) from exc
                    time.sleep(0.01)
        self._handshake()

    def _with_recovery(self, op: Callable[[], T]) -> T:
        with self._lock:
            for attempt in range(self._max_recoveries):
                try:
                    result = op()
                    self.heartbeat_error = None  # the link works again: resume the heartbeat
                    return result
                except WrongBaud:
                    raise
                except RECOVERABLE as exc:
                    try:
                        self._recover(exc)
                    except (WrongBaud, PortMissing):
                        raise
                    except RECOVERABLE as again:
                        self._log("recover_failed", attempt=attempt, detail=str(again))
            try:
                result = op()
                self.heartbeat_error = None
                return result
            except RECOVERABLE as exc:  # same kind, but say that recovery was tried and why
                note = f"gave up after {self._max_recoveries} recoveries in one call: {exc}"
                if isinstance(exc, DeviceReset):
                    raise DeviceReset(note, exc.boot_id) from exc
                raise type(exc)(note) from exc

    def _heartbeat_loop(self) -> None:
        assert self._heartbeat is not None
        while not self._hb_stop.wait(self._heartbeat / 4):
            if self._link is None or self._link.idle_for() < self._heartbeat:
                continue
            if self.heartbeat_error is not None or not self._lock.acquire(blocking=False):
                continue
            try:
                self._with_recovery(lambda: self._call(m.MsgType.PING))
            except BridgeError as exc:
                # paused until a call gets through: the next foreground call meets the cause
                # itself (or recovers, and the heartbeat resumes before the watchdog bites)
                self.heartbeat_error = exc
                self._log("heartbeat_failed", detail=str(exc))
            finally:
                self._lock.release()

    # ---- events -----------------------------------------------------------------------------

    def _drain_events(self) -> None:
        link = self.link
        while link.events:
            msg_type, msg = link.events.popleft()
            t = msg.device_time_us / 1e6
            if msg_type == m.MsgType.MOVE_DONE:
                if msg.target_id <= self._last_done:
                    continue  # already learnt from STATUS after a reconnect
                p = self._pending
                reissued = p is not None and p.target_id == msg.target_id and p.reissued
                q = m.from_urad(msg.q[:, 1])
                result = _wire_enum(m.DoneResult, msg.result, "move result")
                self._done[msg.target_id] = MoveDone(msg.target_id, result, q, t, reissued=reissued)
                self._done_acks[msg.target_id] = move_ack(
                    msg.target_id, m.Result.OK, m.Adjust(msg.adjust), msg.q[:, 0], msg.duration_ms
                )
                for table in (self._done, self._done_acks):
                    while len(table) > self.DONE_KEPT:
                        table.popitem(last=False)
                self._q_measured = q
            else:
                q = m.from_urad(msg.q)
                kind = _wire_enum(m.EventKind, msg.kind, "event kind")
                self._events.append(BridgeEvent(kind, t, q, msg.arg))

    def events(self) -> list[BridgeEvent]:
        with self._lock:
            self._with_recovery(lambda: self.link.poll(0.0))
            self._drain_events()
            out, self._events = self._events, []
            return out

    # ---- moves ------------------------------------------------------------------------------

    def move(
        self, target_id: int, q: np.ndarray, duration: float, *, clamp: bool = False
    ) -> MoveAck:
        q_urad, duration_ms = move_request(self.config, target_id, q, duration)
        with self._lock:
            if target_id <= self._last_acked:
                return MoveAck(
                    target_id,
                    AckStatus.DUPLICATE,
                    m.from_urad(q_urad),
                    duration_ms / 1e3,
                    reason=f"target_id {target_id} <= last accepted {self._last_acked}",
                )
            self._pending = _Pending(target_id, q_urad, duration_ms, clamp)
            ack = self._with_recovery(self._send_pending)
            if not ack.accepted:
                self._pending = None
            return ack

    def _send_pending(self) -> MoveAck:
        p = self._pending
        assert p is not None
        known = self._done_acks.pop(p.target_id, None)
        if known is not None and not p.reissue:
            # completed before we saw the reply: the device may since have forgotten it
            self._last_acked = p.target_id
            p.exec_ms = round(known.duration * 1e3)
            return MoveAck(**{**known.__dict__, "recovered": True})
        flags = (m.MoveFlag.CLAMP if p.clamp else 0) | (m.MoveFlag.REISSUE if p.reissue else 0)
        req = m.MoveReq(p.target_id, p.duration_ms, flags, 0, p.q_urad)
        reply: m.MoveReply = self._call(m.MsgType.MOVE, m.REQUESTS[m.MsgType.MOVE].pack(req))
        if p.reissue:
            p.reissue, p.reissued = False, True
            self._log("reissue", target_id=p.target_id)
        result = _wire_enum(m.Result, reply.result, "move answer")
        # DUPLICATE repeats the original acceptance only when our id is the device's last one;
        # an older id is a plain refusal (nothing ran, and it is not ours to wait for)
        own_duplicate = result == m.Result.DUPLICATE and reply.last_target == p.target_id
        if own_duplicate:
            result = m.Result.OK  # accepted before our reply was lost: nothing ran twice
        ack = move_ack(p.target_id, result, m.Adjust(reply.adjust), reply.q, reply.duration_ms)
        if ack.accepted:
            self._last_acked = p.target_id
            p.exec_ms = reply.duration_ms
        return MoveAck(
            **{
                **ack.__dict__,
                "retries": self.link.last_retries,
                "reissued": p.reissued,
                "recovered": own_duplicate,
            }
        )

    def wait_done(self, target_id: int, timeout: float | None = None) -> MoveDone:
        if timeout is None:
            timeout = self._done_timeout()
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                self._drain_events()
                done = self._done.pop(target_id, None)
                if done is not None:
                    self._last_done = max(self._last_done, target_id)
                    self._done_acks.pop(target_id, None)
                    if self._pending is not None and self._pending.target_id == target_id:
                        self._pending = None
                    return done
                if time.monotonic() > deadline:
                    raise MoveTimeout(f"target {target_id}: no MOVE_DONE within {timeout:.1f} s")
                self._with_recovery(self._wait_step)

    def _done_timeout(self) -> float:
        """Twice the executed (stretched) duration plus 5 s for settling and recoveries."""
        with self._lock:
            p = self._pending
            return 5.0 + (2.0 * max(p.duration_ms, p.exec_ms) / 1e3 if p else 0.0)

    def _wait_step(self) -> None:
        p = self._pending
        if p is not None and p.reissue:
            self._send_pending()
            return
        link = self.link
        if self._heartbeat and link.idle_for() >= self._heartbeat:
            self._call(m.MsgType.PING)
        else:
            link.poll(min(0.02, self._heartbeat or 0.02))
            self._drain_events()

    # ---- the rest of the Bridge ------------------------------------------------------------

    def _status_raw(self) -> m.StatusReply:
        return self._call(m.MsgType.STATUS)

    def status(self) -> BridgeStatus:
        with self._lock:  # the heartbeat thread updates the same counters
            st = self._with_recovery(self._status_raw)
            self._q_measured = m.from_urad(st.q)
            counters = {
                "device_rx_frames": st.rx_frames,
                "device_rx_errors": st.rx_errors,
                "device_tx_frames": st.tx_frames,
                "device_cache_hits": st.cache_hits,
                **{f"host_{k}": v for k, v in self.link.decoder.counters.as_dict().items()},
                **{f"link_{k}": v for k, v in self.link.counters.__dict__.items()},
                "recoveries": self.recoveries,
            }
            return BridgeStatus(
                _wire_enum(m.State, st.state, "state"),
                m.Fault(st.faults),
                st.boot_id,
                st.last_target,
                st.done_target,
                _wire_enum(m.DoneResult, st.done_result, "move result"),
                self._q_measured,
                st.device_time_us / 1e6,
                counters,
            )

    def measured_joints(self) -> np.ndarray:
        return self.status().q_measured

    def _simple(self, msg_type: m.MsgType) -> None:
        self._with_recovery(lambda: self._call(msg_type))
        self._log(m.MsgType(msg_type).name.lower())

    def stop(self) -> None:
        self._simple(m.MsgType.STOP)

    def estop(self) -> None:
        self._simple(m.MsgType.ESTOP)

    def clear_estop(self) -> None:
        self._simple(m.MsgType.CLEAR_ESTOP)

    def clear_fault(self) -> None:
        self._simple(m.MsgType.CLEAR_FAULT)
