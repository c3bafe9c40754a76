"""A thin pyserial wrapper: open with an exclusive lock, best-effort line settings, and every
OS failure turned into one of the bridge's named exceptions.

Reads use select + os.read on pyserial's descriptor: pyserial's `read(n)` waits for n bytes
or the whole timeout, while the link wants whatever has arrived, as soon as it arrives.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import select
import struct

import serial

from hw_bridge.errors import LinkLost, LinkTimeout, PermissionDenied, PortBusy, PortMissing

TIOCGSERIAL = 0x541E
TIOCSSERIAL = 0x541F
ASYNC_LOW_LATENCY = 1 << 13
READ_CHUNK = 65536

DIALOUT_HINT = (
    "add yourself to the port's group (usually: sudo usermod -aG dialout $USER, then log in "
    "again) or fix the udev rule"
)


def _set_low_latency(fd: int) -> bool:
    """Ask the USB-serial driver for 1 ms latency (FTDI's default timer is 16 ms)."""
    try:
        buf = bytearray(fcntl.ioctl(fd, TIOCGSERIAL, bytes(64)))
        flags = struct.unpack_from("<i", buf, 4 * 4)[0]
        struct.pack_into("<i", buf, 4 * 4, flags | ASYNC_LOW_LATENCY)
        fcntl.ioctl(fd, TIOCSSERIAL, bytes(buf))
    except OSError:
        return False
    return True


class SerialTransport:
    """One open port. `read_some` returns what has arrived (possibly b'') within `timeout`."""

    def __init__(self, port: str, baud: int, write_timeout: float = 0.5) -> None:
        self.port = port
        self.baud = baud
        # DTR/RTS set before open so they are never asserted: on many boards a DTR edge resets
        # the MCU. A pty refuses the modem-line ioctls; pyserial ignores that, and so do we.
        self._serial = serial.Serial()
        self._serial.port = port
        self._serial.baudrate = baud
        self._serial.timeout = 0
        self._serial.write_timeout = write_timeout
        self._serial.exclusive = True
        self._serial.dtr = False
        self._serial.rts = False
        try:
            self._serial.open()
        except (serial.SerialException, OSError) as exc:
            raise _open_error(port, exc) from exc
        self._fd = self._serial.fileno()
        self.low_latency = _set_low_latency(self._fd)

    def read_some(self, timeout: float) -> bytes:
        try:
            ready, _, _ = select.select([self._fd], [], [], max(0.0, timeout))
            if not ready:
                return b""
            data = os.read(self._fd, READ_CHUNK)
        except (OSError, ValueError) as exc:
            raise LinkLost(f"{self.port}: read failed ({exc}): device unplugged?") from exc
        if not data:
            raise LinkLost(f"{self.port}: end of file: device unplugged?")
        return data

    def write(self, data: bytes) -> None:
        try:
            try:
                sent = os.write(self._fd, data)  # the usual case: all of it, at once
            except BlockingIOError:
                sent = 0
            if sent < len(data):
                self._serial.write(data[sent:])  # pyserial waits, honouring write_timeout
        except serial.SerialTimeoutException as exc:
            raise LinkTimeout(
                f"{self.port}: write timed out: the device is not reading (hung?)"
            ) from exc
        except (serial.SerialException, OSError) as exc:
            raise LinkLost(f"{self.port}: write failed ({exc}): device unplugged?") from exc

    def close(self) -> None:
        # forget the number too: the OS hands it to the next open file, which a late write on
        # this transport (a failed reconnect leaves it in place) must not reach
        self._fd = -1
        with contextlib.suppress(serial.SerialException, OSError):
            self._serial.close()


def _open_error(port: str, exc: BaseException) -> Exception:
    code = getattr(exc, "errno", None)
    if code is None and exc.args and isinstance(exc.args[0], int):
        code = exc.args[0]
    if code in (errno.EAGAIN, errno.EBUSY):
        return PortBusy(f"{port} is in use by another process (close it, or find it: fuser {port})")
    if code in (errno.EACCES, errno.EPERM):
        return PermissionDenied(f"permission denied on {port}: {DIALOUT_HINT}")
    if code == errno.ENOENT:
        return PortMissing(
            f"{port} does not exist: is the device plugged in? (ls /dev/serial/by-id)"
        )
    return LinkLost(f"cannot open {port}: {exc}")
