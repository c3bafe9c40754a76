"""The vendor SDK as DynamixelBridge uses it: retries for lost or damaged status packets,
errors that name the servo and the cause, a port that reopens when it comes back.

The SDK's PortHandler is kept, with two changes that a lab wants on real adapters too: the
port is opened exclusively (a second program on the bus corrupts both) with the open errors
named as SerialBridge names them (dialout group, busy, missing), and a read that finds no
byte sleeps on the descriptor until one comes or the packet is due, instead of spinning
(the SDK polls with timeout 0, which holds a CPU core and, in one process, starves an
emulator thread of the interpreter lock).

Requests go out through the SDK (`readTx`, `writeTxOnly`, `syncReadTx`, GroupSyncWrite);
status packets come in through the SDK's `rxPacket` (header, length, checksum or CRC), and
are taken only from the servo asked and only with the length the request implies. The
SDK's readRx/readTxRx/ping/reboot check the id alone and slice the data out of whatever
packet came. Reading the status per servo also keeps the ERROR byte (the alert bit of a
hardware error), which GroupSyncRead throws away.

Status packets carry no sequence number: one that comes late (a servo that answered after
the host had timed out and asked again), twice, or after the SDK flushed the input before
the next request is byte for byte a plausible answer to that request. All that tells
statuses apart is their servo id and data length, the *signature*; `Ledger` keeps those
that earlier calls may still send. A read asks for a window of the control table (the
registers wanted and up to SHAPES - 1 neighbouring bytes) whose signature none of those
has, so a status of the length asked for answers this call. A write's, ping's or reboot's
status has a fixed length; where an earlier call may still send that signature it is not
believed, and the register (model number, hardware error) is read back instead. Protocol
1.0 has no instruction byte in a status: our own instruction heard back on a half-duplex
line parses as one (its instruction code as the ERROR byte), so a packet equal to the one
just sent is an echo and skipped.

A call that gets no answer tries again, reopening the port between rounds, for at least
`patience` seconds as well as a count of tries: a loaded host's kernel can hold a pty's or
a USB adapter's bytes back for hundreds of milliseconds.
"""

from __future__ import annotations

import contextlib
import itertools
import select
import termios
import time
from collections import deque
from collections.abc import Callable, Collection, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import serial
from dynamixel_sdk import (
    BROADCAST_ID,
    COMM_SUCCESS,
    INST_PING,
    INST_REBOOT,
    MAX_ID,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)

from hw_bridge.dynamixel.tables import (
    ERR1_CHECKSUM,
    ERR1_HARDWARE,
    ERR1_NAMES,
    ERR2_ALERT,
    ERR2_CRC,
    ERR2_NAMES,
    HW_NAMES,
    RX_TABLE,
    X_TABLE,
    error_names,
)
from hw_bridge.errors import (
    BusError,
    LinkLost,
    PortMissing,
    ServoFault,
    ServoNotAnswering,
)
from hw_bridge.transport import _open_error

T = TypeVar("T")
MAX_WAIT_S = 0.1  # the longest a read with nothing there sleeps on the descriptor
PATIENCE_S = 2.0  # a call keeps trying this long before it names a servo not answering
CALLS_KEPT = 8  # calls whose missing statuses may still come (see Ledger)
SHAPES = 12  # read lengths to choose from (the one needed and up to 11 more bytes)
UNCONFIRMED = -9100  # (not an SDK result) a status not believed, and the read-back disagreed
Signature = tuple[int, int]  # a status packet's servo id and data length
# a port that went away: the SDK's flush before each request fails with termios.error (EIO)
PORT_ERRORS = (serial.SerialException, OSError, termios.error)


class _NoAnswer(Exception):
    """One round of tries got no valid status (`_recovering` decides what comes next)."""

    def __init__(self, servo_id: int, what: str, tries: int) -> None:
        super().__init__(f"servo {servo_id}: {what}: no valid status packet in {tries} tries")
        self.servo_id, self.what, self.tries = servo_id, what, tries


class _Port(PortHandler):
    """PortHandler, opened exclusively, waiting on the descriptor instead of spinning; it
    remembers the last packet it sent (to know our own echo)."""

    sent = b""

    def setupPort(self, cflag_baud: int) -> bool:
        if self.is_open:
            self.closePort()
        try:
            self.ser = serial.Serial(
                port=self.port_name,
                baudrate=self.baudrate,
                bytesize=serial.EIGHTBITS,
                timeout=0,
                exclusive=True,
            )
        except (serial.SerialException, OSError) as exc:
            raise _open_error(self.port_name, exc) from exc
        self.is_open = True
        self.ser.reset_input_buffer()
        self.tx_time_per_byte = (1000.0 / self.baudrate) * 10.0
        return True

    def readPort(self, length: int) -> bytes:
        data = self.ser.read(length)
        if not data:
            # sleep on the descriptor until a byte comes or the packet's time is up (the
            # SDK's loop checks the timeout after each empty read)
            left = (self.packet_timeout - self.getTimeSinceStart()) / 1e3
            select.select([self.ser.fileno()], [], [], min(max(left, 0.0), MAX_WAIT_S))
            data = self.ser.read(length)
        return data

    def writePort(self, packet: Sequence[int]) -> int:
        self.sent = bytes(packet)
        return self.ser.write(self.sent)


class Ledger:
    """The signatures of status packets that may still arrive for earlier requests, so that
    none is taken for a later request's answer.

    A *call* (one read, write, group read or ping, with all its tries) may take a late
    status of one of its own tries: that answers the same question. It must not take one
    of an earlier call's. Kept are the statuses given up on by the last CALLS_KEPT calls
    that gave up on any (a timeout, a damaged packet: such a status may still come, late,
    once or twice), and those of the previous call's last transaction, until this call has
    taken an answer (a duplicate travels ahead of the answer to the next request: a bus
    answers in order). A read asks one data length of all its servos."""

    def __init__(self) -> None:
        self._foreign: deque[frozenset[Signature]] = deque(maxlen=CALLS_KEPT)
        self._previous: frozenset[Signature] = frozenset()  # the last call's last statuses
        self._last: frozenset[Signature] = frozenset()  # this call's last transaction's
        self._missing: set[Signature] = set()  # this call's statuses given up on
        self._depth = 0

    @contextlib.contextmanager
    def call(self) -> Iterator[None]:
        """One call (calls made inside it belong to it)."""
        self._depth += 1
        try:
            yield
        finally:
            self._depth -= 1
            if not self._depth:
                if self._missing:
                    self._foreign.append(frozenset(self._missing))
                    self._missing = set()
                self._previous, self._last = self._last, frozenset()

    def ambiguous(self, signature: Signature) -> bool:
        """Could an earlier call's status have this signature?"""
        return signature in self._previous or any(signature in f for f in self._foreign)

    def window(self, ids: Sequence[int], length: int) -> int:
        """The shortest read length >= `length` whose status none of `ids` may still send
        for an earlier call, among SHAPES lengths; where every one is taken, the oldest kept
        call is forgotten first."""
        while True:
            for span in range(length, length + SHAPES):
                if not any(self.ambiguous((i, span)) for i in ids):
                    return span
            self._foreign.popleft()  # the previous call alone takes one length at most

    def finished(self, expected: Collection[Signature], taken: Collection[Signature]) -> None:
        """A transaction that expected these statuses ended, having taken those."""
        self._missing |= set(expected) - set(taken)
        self._last = frozenset(expected)
        if taken:
            self._previous = frozenset()  # a duplicate of it would have come before


@dataclass
class BusCounters:
    transactions: int = 0
    retries: int = 0
    lost_status: int = 0
    damaged_status: int = 0
    stale_status: int = 0  # statuses skipped: another servo's, another length, a late one
    unconfirmed: int = 0  # fixed-length statuses not believed, whose read-back disagreed
    echoes: int = 0  # our own packets heard back (Protocol 1.0 on a half-duplex line)
    reopens: int = 0
    tx_bytes: int = 0  # instruction packets' bytes (stuffing aside)
    rx_bytes: int = 0  # status packets' bytes expected


class BusAccess:
    """One port, one protocol; every call retried `retries` times before it names a cause."""

    def __init__(
        self,
        port: str,
        baud: int,
        protocol: int,
        labels: dict[int, str],
        *,
        retries: int = 4,
        recoveries: int = 3,
        patience: float = PATIENCE_S,
        reconnect_timeout: float = 2.0,
        log: list[dict[str, Any]] | None = None,
    ) -> None:
        self.path = port
        self.baud = baud
        self.protocol = protocol
        self.labels = labels
        self.retries = retries
        self.recoveries = recoveries
        self.patience = patience
        self.reconnect_timeout = reconnect_timeout
        self.log = [] if log is None else log  # recoveries, for the replay log
        self.ph = PacketHandler(float(protocol))
        self.counters = BusCounters()
        self.ledger = Ledger()  # survives a reopen: a late status may come to the new port
        self._port: _Port | None = None
        self._status_bytes = 11 if protocol == 2 else 6  # a status packet without data
        self._table = X_TABLE if protocol == 2 else RX_TABLE
        self.alerts_known = False  # a hardware error the caller knows of: take the data

    @contextlib.contextmanager
    def knowing_alerts(self) -> Iterator[None]:
        """Calls whose statuses may carry a hardware error the caller has already latched
        (DynamixelBridge's Fault.SERVO): the data of such a status is still the servo's."""
        before, self.alerts_known = self.alerts_known, True
        try:
            yield
        finally:
            self.alerts_known = before

    def label(self, servo_id: int) -> str:
        return self.labels.get(servo_id, f"servo {servo_id}")

    # ---- the port ----------------------------------------------------------------------------

    def open(self) -> None:
        port = _Port(self.path)
        port.baudrate = self.baud
        # raises the transport's named errors; False (port left unopened): a rate the SDK
        # cannot set
        if not port.openPort():
            raise BusError(f"{self.path}: {self.baud} baud is not a rate the Dynamixel SDK can set")
        self._port = port

    def close(self) -> None:
        if self._port is not None and self._port.is_open:
            with contextlib.suppress(*PORT_ERRORS):
                self._port.closePort()
        self._port = None

    @property
    def port(self) -> _Port:
        if self._port is None:
            raise LinkLost(f"{self.path}: not connected (call connect() first)")
        return self._port

    def _reopen(self, cause: BaseException) -> None:
        """The adapter went away (unplugged): wait for it to come back, then reopen."""
        self.close()
        deadline = time.monotonic() + self.reconnect_timeout
        while True:
            try:
                self.open()
                self.counters.reopens += 1
                return
            except LinkLost as err:
                if time.monotonic() > deadline:
                    raise PortMissing(
                        f"{self.path} did not come back within {self.reconnect_timeout:.1f} s "
                        f"({err}); after: {cause}"
                    ) from cause
                time.sleep(0.01)

    def _sdk(self, call: Callable[[], T]) -> T:
        """One SDK call; a vanished port is reopened and the call made again."""
        if self._port is not None:
            # the bridge's lock serialises calls; a call cut short (Ctrl-C) must not leave
            # the SDK's own busy flag set for ever
            self._port.is_using = False
        try:
            return call()
        except PORT_ERRORS as exc:
            self._reopen(exc)
        try:
            return call()
        except PORT_ERRORS as exc:  # gone again at once: the adapter is failing
            self.close()
            raise LinkLost(f"{self.path} went away twice in one request ({exc})") from exc

    # ---- errors --------------------------------------------------------------------------------

    def _check(self, servo_id: int, error: int, what: str) -> bool:
        """True when the status says "send again" (a damaged instruction packet)."""
        if self.protocol == 2:
            if error & ERR2_ALERT and not self.alerts_known:
                self._hardware_error(servo_id)
            code = error & 0x7F
            if code == ERR2_CRC:
                return True
            if code:
                raise BusError(f"{self.label(servo_id)}: {what}: {ERR2_NAMES.get(code, code)}")
            return False
        if error & ERR1_HARDWARE and not self.alerts_known:
            raise ServoFault(
                f"{self.label(servo_id)} reports {error_names(ERR1_NAMES, error & ERR1_HARDWARE)}"
                f" error: the servo shut its torque off; remove the cause, then power-cycle it"
            )
        error &= ~ERR1_HARDWARE  # (known)
        if error & ERR1_CHECKSUM:
            return True
        if error:
            raise BusError(f"{self.label(servo_id)}: {what}: {error_names(ERR1_NAMES, error)}")
        return False

    def _recovering(self, call: Callable[[], T]) -> T:
        """One call: a round of tries that all failed is made again on a reopened port,
        until at least `recoveries` reopens and `patience` seconds have passed (a hung
        adapter, a burst of noise, a loaded host whose kernel holds the bytes back)."""
        start = time.monotonic()
        tries = 0
        with self.ledger.call():
            for attempt in itertools.count():
                try:
                    return call()
                except _NoAnswer as exc:
                    tries += exc.tries
                    elapsed = time.monotonic() - start
                    if attempt >= self.recoveries and elapsed >= self.patience:
                        raise ServoNotAnswering(
                            f"{self.label(exc.servo_id)} stopped answering ({exc.what}: no "
                            f"valid status packet in {tries} tries over {elapsed:.1f} s at "
                            f"{self.baud} baud)"
                        ) from None
                    self.log.append(
                        {"t": time.time(), "event": "recover", "cause": "ServoNotAnswering",
                         "detail": str(exc), "attempt": attempt}
                    )  # fmt: skip
                    self._reopen(exc)
        raise AssertionError("unreachable")  # pragma: no cover

    def _hardware_error(self, servo_id: int) -> None:
        reg = X_TABLE["hardware_error_status"]
        what = "an unread"
        for _ in range(self.retries + 1):
            data, result, _ = self._sdk(lambda: self._read_once(servo_id, reg.addr, reg.size))
            if result == COMM_SUCCESS:
                what = error_names(HW_NAMES, data[0])
                break
        raise ServoFault(
            f"{self.label(servo_id)} reports a hardware error ({what}): the servo shut its "
            "torque off; remove the cause, then reboot it (minarm replay clears it with "
            "clear_fault) or power-cycle it"
        )

    def _retry(self, servo_id: int, what: str, attempt: Callable[[], tuple[T, int, int]]) -> T:
        refused = 0  # the ERROR of an unconfirmed write: the servo's reason, most likely
        unconfirmed = 0
        for n in range(self.retries + 1):
            self.counters.transactions += 1
            if n:
                self.counters.retries += 1
            value, result, error = self._sdk(attempt)
            if result == COMM_SUCCESS and not self._check(servo_id, error, what):
                return value
            if result == UNCONFIRMED:
                self.counters.unconfirmed += 1
                unconfirmed += 1
                refused = error or refused
            elif result != COMM_SUCCESS:
                self.counters.lost_status += 1
        if refused:
            self._check(servo_id, refused, what)  # raises the servo's own refusal, if one
        if unconfirmed == self.retries + 1:
            raise BusError(f"{self.label(servo_id)}: {what} did not take after {unconfirmed} tries")
        raise _NoAnswer(servo_id, what, self.retries + 1)

    # ---- one status --------------------------------------------------------------------------

    def _status(self, servo_id: int, length: int) -> tuple[bytes, int, int]:
        """The status packet of `servo_id` carrying `length` data bytes (others skipped):
        (data, result, error), within the timeout the request set on the port."""
        port = self.port
        # Protocol 2.0: LEN = INST + ERR + data + CRC; 1.0: LEN = ERR + data + CHK
        expected = length + (4 if self.protocol == 2 else 2)
        at_len, at_err = (5, 8) if self.protocol == 2 else (3, 4)
        while True:
            packet, result = (
                self.ph.rxPacket(port, False) if self.protocol == 2 else self.ph.rxPacket(port)
            )
            if result != COMM_SUCCESS:
                return b"", result, 0
            if self.protocol == 1 and bytes(packet) == port.sent:
                self.counters.echoes += 1  # our own instruction, heard back
                continue
            size = packet[at_len] | (packet[at_len + 1] << 8 if self.protocol == 2 else 0)
            if packet[at_err - 4 if self.protocol == 2 else 2] == servo_id and size == expected:
                return bytes(packet[at_err + 1 : at_err + 1 + length]), result, packet[at_err]
            self.counters.stale_status += 1  # another servo's, or a late answer: not ours

    def _window(self, ids: Sequence[int], addr: int, length: int) -> tuple[int, int]:
        """(start, span) of a read that holds [addr, addr + length) and whose status no
        earlier request can send (see Ledger)."""
        span = self.ledger.window(ids, length)
        return min(addr, self._table.size - span), span

    def _read_once(self, servo_id: int, addr: int, length: int) -> tuple[bytes, int, int]:
        """One READ; (data, result, error), the error unchecked."""
        start, span = self._window([servo_id], addr, length)
        self.counters.tx_bytes += 14 if self.protocol == 2 else 8
        self.counters.rx_bytes += self._status_bytes + span
        result = self.ph.readTx(self.port, servo_id, start, span)
        if result != COMM_SUCCESS:
            return b"", result, 0
        data, result, error = self._status(servo_id, span)
        signature = (servo_id, span)
        self.ledger.finished([signature], [signature] if result == COMM_SUCCESS else [])
        return data[addr - start : addr - start + length], result, error

    def _fixed_status(
        self, servo_id: int, length: int, send: Callable[[], int]
    ) -> tuple[bytes, int, int, bool]:
        """Send a request whose status has a fixed `length` and take that status: (data,
        result, error, sure); not sure when an earlier request may still send one alike."""
        signature = (servo_id, length)
        sure = not self.ledger.ambiguous(signature)
        result = send()
        if result != COMM_SUCCESS:
            return b"", result, 0, sure
        self.port.setPacketTimeout(self._status_bytes + length)
        data, result, error = self._status(servo_id, length)
        self.ledger.finished([signature], [signature] if result == COMM_SUCCESS else [])
        return data, result, error, sure

    # ---- calls -----------------------------------------------------------------------------------

    def ping(self, servo_id: int, *, patient: bool = False) -> int | None:
        """Model number, or None when nothing answers `retries` + 1 tries (`patient`: nor
        for `patience` seconds; a servo that must be there). Not the SDK's ping: it takes
        any status of that id for the answer and, on Protocol 1.0, fails with an
        IndexError on a short one."""
        length = 3 if self.protocol == 2 else 0  # model number and firmware; 1.0: nothing
        packet = [0] * (10 if self.protocol == 2 else 6)
        if self.protocol == 2:
            packet[4:8] = [servo_id, 3, 0, INST_PING]
        else:
            packet[2:5] = [servo_id, 2, INST_PING]

        def send() -> int:
            self.counters.transactions += 1
            self.counters.tx_bytes += len(packet)
            self.counters.rx_bytes += self._status_bytes + length
            return self.ph.txPacket(self.port, list(packet))

        start = time.monotonic()
        with self.ledger.call():
            for n in itertools.count():
                if n > self.retries and (not patient or time.monotonic() - start > self.patience):
                    return None
                data, result, _, sure = self._sdk(
                    lambda: self._fixed_status(servo_id, length, send)
                )
                if result != COMM_SUCCESS:
                    continue
                if self.protocol == 2 and sure:
                    return int.from_bytes(data[:2], "little")
                # Protocol 1.0's ping carries no model number, and an unsure answer may be
                # an earlier request's: the model number register answers for the servo
                try:
                    return self.read_int(servo_id, 0, 2)
                except ServoNotAnswering:
                    return None
        raise AssertionError("unreachable")  # pragma: no cover

    def broadcast_ping(self) -> dict[int, int]:
        """Protocol 2.0: model number by id of every servo that answers one broadcast PING
        (the SDK's), each confirmed by reading its model number register."""
        found: dict[int, int] = {}
        with self.ledger.call():
            for _ in range(self.retries + 1):
                self.counters.transactions += 1
                data, result = self._sdk(lambda: self.ph.broadcastPing(self.port))
                self.ledger.finished([(i, 3) for i in range(MAX_ID + 1)], [(i, 3) for i in data])
                if result == COMM_SUCCESS:
                    found = {i: model for i, (model, _fw) in data.items()}
                    break
            return {i: self.read_int(i, 0, 2) for i in found}

    def read(self, servo_id: int, addr: int, length: int) -> bytes:
        return self._recovering(lambda: self._read(servo_id, addr, length))

    def _read(self, servo_id: int, addr: int, length: int) -> bytes:
        return self._retry(
            servo_id,
            f"read {length} bytes at {addr}",
            lambda: self._read_once(servo_id, addr, length),
        )

    def read_int(self, servo_id: int, addr: int, length: int, signed: bool = False) -> int:
        return int.from_bytes(self.read(servo_id, addr, length), "little", signed=signed)

    def write(self, servo_id: int, addr: int, data: bytes) -> None:
        self._recovering(lambda: self._write(servo_id, addr, data))

    def _write(self, servo_id: int, addr: int, data: bytes) -> None:
        def send() -> int:
            self.counters.tx_bytes += (12 if self.protocol == 2 else 7) + len(data)
            self.counters.rx_bytes += self._status_bytes
            return self.ph.writeTxOnly(self.port, servo_id, addr, len(data), list(data))

        def attempt() -> tuple[bytes | None, int, int]:
            _, result, error, sure = self._fixed_status(servo_id, 0, send)
            if sure or result != COMM_SUCCESS:
                return None, result, error
            # this status may be an earlier write's: the register says whether ours took
            back, read, now = self._read_once(servo_id, addr, len(data))
            if read != COMM_SUCCESS:
                return None, read, 0
            return (back, COMM_SUCCESS, now) if back == data else (back, UNCONFIRMED, error)

        self._retry(servo_id, f"write {len(data)} bytes at {addr}", attempt)

    def broadcast_write(self, addr: int, data: bytes) -> None:
        self.counters.transactions += 1
        self.counters.tx_bytes += (12 if self.protocol == 2 else 7) + len(data)
        self._sdk(lambda: self.ph.writeTxOnly(self.port, BROADCAST_ID, addr, len(data), list(data)))

    def sync_write(self, addr: int, length: int, data: dict[int, bytes]) -> None:
        """One packet, no status: the caller reads back what matters."""
        group = GroupSyncWrite(self.port, self.ph, addr, length)
        for servo_id, chunk in data.items():
            group.addParam(servo_id, list(chunk))
        self.counters.transactions += 1
        self.counters.tx_bytes += (14 if self.protocol == 2 else 8) + len(data) * (length + 1)
        self._sdk(group.txPacket)

    def group_read(self, ids: Sequence[int], addr: int, length: int) -> dict[int, bytes]:
        """The same registers of several servos: one SYNC_READ (2.0), one READ each (1.0).
        A servo whose status is lost or damaged makes the whole read go again."""
        if self.protocol == 1:
            return {i: self.read(i, addr, length) for i in ids}
        return self._recovering(lambda: self._sync_read(ids, addr, length))

    def _sync_read(self, ids: Sequence[int], addr: int, length: int) -> dict[int, bytes]:
        failed = ids[0]
        for n in range(self.retries + 1):
            self.counters.transactions += 1
            if n:
                self.counters.retries += 1
            out = self._sdk(lambda: self._sync_read_once(ids, addr, length))
            if isinstance(out, dict):
                return out
            failed = out
        raise _NoAnswer(failed, f"sync read of {length} bytes at {addr}", self.retries + 1)

    def _sync_read_once(self, ids: Sequence[int], addr: int, length: int) -> dict[int, bytes] | int:
        """The data by servo, or the first servo whose status did not come."""
        start, span = self._window(ids, addr, length)
        self.counters.tx_bytes += 14 + len(ids)
        self.counters.rx_bytes += len(ids) * (self._status_bytes + span)
        result = self.ph.syncReadTx(self.port, start, span, list(ids), len(ids), False)
        if result != COMM_SUCCESS:
            return ids[0]
        statuses: dict[int, tuple[bytes, int]] = {}
        for servo_id in ids:
            data, result, error = self._status(servo_id, span)
            if result != COMM_SUCCESS:
                break
            statuses[servo_id] = (data, error)
        self.ledger.finished([(i, span) for i in ids], [(i, span) for i in statuses])
        out: dict[int, bytes] = {}
        for servo_id in ids:
            if servo_id not in statuses:
                self.counters.lost_status += 1
                return servo_id
            data, error = statuses[servo_id]
            if self._check(servo_id, error, f"sync read at {addr}"):
                self.counters.damaged_status += 1
                return servo_id
            out[servo_id] = data[addr - start : addr - start + length]
        return out

    def reboot(self, servo_id: int) -> None:
        """Protocol 2.0's REBOOT (not the SDK's, which takes any status of the id)."""
        packet = [0, 0, 0, 0, servo_id, 3, 0, INST_REBOOT, 0, 0]
        reg = X_TABLE["hardware_error_status"]

        def send() -> int:
            return self.ph.txPacket(self.port, list(packet))

        def attempt() -> tuple[bytes | None, int, int]:
            _, result, error, sure = self._fixed_status(servo_id, 0, send)
            error &= 0x7F  # the alert is what the reboot clears
            if sure or result != COMM_SUCCESS:
                return None, result, error
            # perhaps an earlier request's status: a rebooted servo has no hardware error
            back, read, now = self._read_once(servo_id, reg.addr, reg.size)
            if read != COMM_SUCCESS:
                return None, read, 0
            cleared = not now & ERR2_ALERT and back == b"\x00"
            return (back, COMM_SUCCESS, now) if cleared else (back, UNCONFIRMED, error)

        self._recovering(lambda: self._retry(servo_id, "reboot", attempt))
