"""The vendor SDK as DynamixelBridge uses it: retries for lost or damaged status packets,
errors that name the servo and the cause, a port that reopens when it comes back.

The SDK's PortHandler is kept, with two changes that a lab wants on real adapters too: the
port is opened exclusively (a second program on the bus corrupts both) with the open errors
named as SerialBridge names them (dialout group, busy, missing), and a read that finds no
byte waits on the descriptor for up to half a millisecond instead of spinning (the SDK polls
with timeout 0, which holds a CPU core and, in one process, starves an emulator thread).
Requests go out through the SDK (`readTx`, `writeTxOnly`, `syncReadTx`, GroupSyncWrite);
status packets come in through the SDK's `rxPacket`, and are taken only from the servo
asked and only with the length the request implies. The SDK's readRx/readTxRx check the id
alone and slice the data out of whatever packet came: a status delayed from an earlier
request (a servo that answers late, after the host timed out and asked again) then passes
for the answer, its CRC bytes read as data. Reading the status per servo also keeps the
ERROR byte (the alert bit of a hardware error), which GroupSyncRead throws away.

A late answer to the very same request cannot be told apart by its bytes (the protocol
has no sequence number), so after every failed attempt the reads change shape: they ask
for up to SHAPES - 1 bytes more than needed, and a status of the length asked for is the
answer to this request and no earlier one still on its way.
"""

from __future__ import annotations

import contextlib
import select
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import serial
from dynamixel_sdk import (
    BROADCAST_ID,
    COMM_SUCCESS,
    INST_PING,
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
WAIT_S = 0.0005  # a read with nothing there waits this long for the first byte
SHAPES = 8  # read lengths in turn after failures (a late answer is then of another length)


class _Port(PortHandler):
    """PortHandler, opened exclusively, waiting on the descriptor instead of spinning."""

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
            select.select([self.ser.fileno()], [], [], WAIT_S)
            data = self.ser.read(length)
        return data


@dataclass
class BusCounters:
    transactions: int = 0
    retries: int = 0
    lost_status: int = 0
    damaged_status: int = 0
    stale_status: int = 0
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
        reconnect_timeout: float = 2.0,
        log: list[dict[str, Any]] | None = None,
    ) -> None:
        self.path = port
        self.baud = baud
        self.protocol = protocol
        self.labels = labels
        self.retries = retries
        self.recoveries = recoveries
        self.reconnect_timeout = reconnect_timeout
        self.log = [] if log is None else log  # recoveries, for the replay log
        self.ph = PacketHandler(float(protocol))
        self.counters = BusCounters()
        self._port: _Port | None = None
        self._status_bytes = 11 if protocol == 2 else 6  # a status packet without data
        self._table_size = (X_TABLE if protocol == 2 else RX_TABLE).size
        self._shape = 0  # advanced by every failed attempt

    def label(self, servo_id: int) -> str:
        return self.labels.get(servo_id, f"servo {servo_id}")

    # ---- the port ----------------------------------------------------------------------------

    def open(self) -> None:
        port = _Port(self.path)
        port.baudrate = self.baud
        port.openPort()  # raises the transport's named errors
        self._port = port

    def close(self) -> None:
        if self._port is not None and self._port.is_open:
            with contextlib.suppress(serial.SerialException, OSError):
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
        except (serial.SerialException, OSError) as exc:
            self._reopen(exc)
            return call()

    # ---- errors --------------------------------------------------------------------------------

    def _check(self, servo_id: int, error: int, what: str) -> bool:
        """True when the status says "send again" (a damaged instruction packet)."""
        if self.protocol == 2:
            if error & ERR2_ALERT:
                self._hardware_error(servo_id)
            code = error & 0x7F
            if code == ERR2_CRC:
                return True
            if code:
                raise BusError(f"{self.label(servo_id)}: {what}: {ERR2_NAMES.get(code, code)}")
            return False
        if error & ERR1_HARDWARE:
            raise ServoFault(
                f"{self.label(servo_id)} reports {error_names(ERR1_NAMES, error & ERR1_HARDWARE)}"
                f" error: the servo shut its torque off; remove the cause, then power-cycle it"
            )
        if error & ERR1_CHECKSUM:
            return True
        if error:
            raise BusError(f"{self.label(servo_id)}: {what}: {error_names(ERR1_NAMES, error)}")
        return False

    def _recovering(self, call: Callable[[], T]) -> T:
        """A call whose retries all failed is made again on a reopened port, a few times:
        longer outages (a hung adapter, a burst of noise) than one call's retries cover."""
        for attempt in range(self.recoveries):
            try:
                return call()
            except ServoNotAnswering as exc:
                self.log.append(
                    {"t": time.time(), "event": "recover", "cause": type(exc).__name__,
                     "detail": str(exc), "attempt": attempt}
                )  # fmt: skip
                self._reopen(exc)
        return call()

    def _hardware_error(self, servo_id: int) -> None:
        reg = X_TABLE["hardware_error_status"]
        value, result, _ = self._sdk(lambda: self.ph.read1ByteTxRx(self.port, servo_id, reg.addr))
        what = error_names(HW_NAMES, value) if result == COMM_SUCCESS else "an unread"
        raise ServoFault(
            f"{self.label(servo_id)} reports a hardware error ({what}): the servo shut its "
            "torque off; remove the cause, then reboot it (minarm replay clears it with "
            "clear_fault) or power-cycle it"
        )

    def _extra(self, addr: int, length: int) -> int:
        """Bytes to read beyond `length` now (the request's shape, see the module doc)."""
        return min(self._shape, max(0, self._table_size - addr - length))

    def _retry(self, servo_id: int, what: str, attempt: Callable[[], tuple[T, int, int]]) -> T:
        for n in range(self.retries + 1):
            self.counters.transactions += 1
            if n:
                self.counters.retries += 1
            value, result, error = self._sdk(attempt)
            if result == COMM_SUCCESS and not self._check(servo_id, error, what):
                return value
            self._shape = (self._shape + 1) % SHAPES
            if result != COMM_SUCCESS:
                self.counters.lost_status += 1
        raise ServoNotAnswering(
            f"{self.label(servo_id)} stopped answering ({what}: no valid status packet after "
            f"{self.retries + 1} tries at {self.baud} baud)"
        )

    # ---- calls -----------------------------------------------------------------------------------

    def ping(self, servo_id: int) -> int | None:
        """Model number, or None when nothing answers every try. (Not the SDK's ping: it
        takes any status of that id for the answer and, on Protocol 1.0, fails with an
        IndexError on a short one.)"""
        for _ in range(self.retries + 1):
            self.counters.transactions += 1
            self.counters.tx_bytes += 10 if self.protocol == 2 else 6
            data, result, _ = self._sdk(lambda: self._ping_once(servo_id))
            if result == COMM_SUCCESS:
                self.counters.rx_bytes += self._status_bytes + 3 if self.protocol == 2 else 6
                if self.protocol == 2:
                    return int.from_bytes(data[:2], "little")
                return self.read_int(servo_id, 0, 2)  # Protocol 1.0: the model number register
            self._shape = (self._shape + 1) % SHAPES
        return None

    def _ping_once(self, servo_id: int) -> tuple[bytes, int, int]:
        packet = [0] * (10 if self.protocol == 2 else 6)
        if self.protocol == 2:
            packet[4:8] = [servo_id, 3, 0, INST_PING]
        else:
            packet[2:5] = [servo_id, 2, INST_PING]
        result = self.ph.txPacket(self.port, packet)
        if result != COMM_SUCCESS:
            return b"", result, 0
        self.port.setPacketTimeout(self._status_bytes + 3)
        return self._status(servo_id, 3 if self.protocol == 2 else 0)

    def read(self, servo_id: int, addr: int, length: int) -> bytes:
        return self._recovering(lambda: self._read(servo_id, addr, length))

    def _read(self, servo_id: int, addr: int, length: int) -> bytes:
        self.counters.tx_bytes += 14 if self.protocol == 2 else 8
        self.counters.rx_bytes += self._status_bytes + length

        def attempt() -> tuple[bytes, int, int]:
            asked = length + self._extra(addr, length)
            result = self.ph.readTx(self.port, servo_id, addr, asked)
            if result != COMM_SUCCESS:
                return b"", result, 0
            data, result, error = self._status(servo_id, asked)
            return data[:length], result, error

        return self._retry(servo_id, f"read {length} bytes at {addr}", attempt)

    def read_int(self, servo_id: int, addr: int, length: int, signed: bool = False) -> int:
        return int.from_bytes(self.read(servo_id, addr, length), "little", signed=signed)

    def write(self, servo_id: int, addr: int, data: bytes) -> None:
        self._recovering(lambda: self._write(servo_id, addr, data))

    def _write(self, servo_id: int, addr: int, data: bytes) -> None:
        self.counters.tx_bytes += (12 if self.protocol == 2 else 7) + len(data)
        self.counters.rx_bytes += self._status_bytes

        def attempt() -> tuple[None, int, int]:
            result = self.ph.writeTxOnly(self.port, servo_id, addr, len(data), list(data))
            if result != COMM_SUCCESS:
                return None, result, 0
            self.port.setPacketTimeout(self._status_bytes)
            _, result, error = self._status(servo_id, 0)
            return None, result, error

        self._retry(servo_id, f"write {len(data)} bytes at {addr}", attempt)

    def write_int(self, servo_id: int, addr: int, length: int, value: int) -> None:
        self.write(servo_id, addr, int(value).to_bytes(length, "little", signed=value < 0))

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
        self.counters.tx_bytes += 14 + len(ids)
        self.counters.rx_bytes += len(ids) * (self._status_bytes + length)
        failed = ids[0]
        for n in range(self.retries + 1):
            self.counters.transactions += 1
            if n:
                self.counters.retries += 1
            out = self._sdk(lambda: self._sync_read_once(ids, addr, length))
            if isinstance(out, dict):
                return out
            failed = out
            self._shape = (self._shape + 1) % SHAPES
        raise ServoNotAnswering(
            f"{self.label(failed)} stopped answering (sync read of {length} bytes at {addr}: "
            f"no valid status packet after {self.retries + 1} tries at {self.baud} baud)"
        )

    def _sync_read_once(self, ids: Sequence[int], addr: int, length: int) -> dict[int, bytes] | int:
        """The data by servo, or the first servo whose status did not come."""
        port = self.port
        asked = length + self._extra(addr, length)
        result = self.ph.syncReadTx(port, addr, asked, list(ids), len(ids), False)
        if result != COMM_SUCCESS:
            return ids[0]
        out: dict[int, bytes] = {}
        for servo_id in ids:
            data, result, error = self._status(servo_id, asked)
            if result != COMM_SUCCESS:
                self.counters.lost_status += 1
                return servo_id
            if self._check(servo_id, error, f"sync read at {addr}"):
                self.counters.damaged_status += 1
                return servo_id
            out[servo_id] = bytes(data[:length])
        return out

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
            size = packet[at_len] | (packet[at_len + 1] << 8 if self.protocol == 2 else 0)
            if packet[at_err - 4 if self.protocol == 2 else 2] == servo_id and size == expected:
                return bytes(packet[at_err + 1 : at_err + 1 + length]), result, packet[at_err]
            self.counters.stale_status += 1  # another servo's, or a late answer: not ours

    def reboot(self, servo_id: int) -> None:
        def attempt() -> tuple[None, int, int]:
            result, error = self.ph.reboot(self.port, servo_id)
            return None, result, error & 0x7F  # the alert is what the reboot clears

        self._retry(servo_id, "reboot", attempt)
