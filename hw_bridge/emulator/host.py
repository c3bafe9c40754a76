"""The device host: a real pseudo-terminal served by one thread, with the wire's timing and
the faults that any serial device can suffer. What the bytes mean is a front end's business
(`board.py`, `dxl2.py`, `dxl1.py`); what moves is the arm behind the front end.

The host side opens the pty's slave, published at a stable symlink, with pyserial exactly as
it opens /dev/ttyUSB0. The host paces bytes by the baud rate and adds the USB latency on
request (a pty delivers at memory speed), garbles everything when the host opens the port at
another baud rate (visible on the master side through termios), echoes on a half-duplex
line, and injects faults by received-packet count (`hw_bridge.faults`), so that a run is
reproducible on a loaded machine.

The symlink is never forced: an existing regular file (or anything that is not a symlink
to a pty) is refused, and so is a link that a running emulator holds (an exclusive `flock`
on `LINK.lock` for the emulator's life), so a second emulator cannot steal a live device.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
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
from typing import Any, Protocol

from hw_bridge.faults import Fault, FaultPlan

BAUD_OF_SPEED = {
    getattr(termios, name): int(name[1:])
    for name in dir(termios)
    if name.startswith("B") and name[1:].isdigit()
}
# the kinds every host applies, whatever the protocol; the rest are the front end's
HOST_KINDS = frozenset(
    {
        "corrupt_rx",
        "drop_rx",
        "drop_tx",
        "dup_tx",
        "stale_tx",
        "delay_tx",
        "garbage",
        "corrupt_tx",
        "blackout",
        "vanish",
        "gone",
        "hang",
    }
)


class LinkPathError(ValueError):
    """--link names something the emulator must not replace (one-line message)."""


@dataclass
class EmulatorCounters:
    rx_packets: int = 0  # complete packets received (valid or not)
    rx_frames: int = 0  # packets that passed their checksum
    rx_errors: int = 0
    tx_frames: int = 0
    cache_hits: int = 0
    faults: int = 0
    resets: int = 0
    garbled_chunks: int = 0
    tx_overflow: int = 0
    events_resent: int = 0
    by_fault: dict[str, int] = field(default_factory=dict)


class FrontEnd(Protocol):
    """One protocol over the host's bytes (see board.py for the board's)."""

    def attach(self, host: PtyDevice) -> None: ...

    def split(self, data: bytes, now: float) -> list[bytes]:
        """The complete packets in a chunk of received bytes (not yet checked)."""
        ...

    def parse(self, packet: bytes) -> Any | None:
        """A checked request, or None (checksum, length): counted as a receive error."""
        ...

    def serve(
        self, request: Any, kinds: dict[str, float | None], now: float
    ) -> list[tuple[bytes, float]]:
        """The reply packets to one request, each with its delay (s); `kinds` are this
        packet's faults."""
        ...

    def tick(self, now: float) -> None:
        """Periodic work: the arm, events, watchdogs."""
        ...

    def next_wakeup(self, now: float) -> float:
        """Absolute time the front end next needs `tick`."""
        ...

    def reopened(self) -> None:
        """The pty came back (after a vanish): start a fresh stream."""
        ...


def _check_link(link: str) -> None:
    """Only a symlink to a pty (a past emulator's) may be replaced."""
    try:
        if not os.path.islink(link):
            if os.path.lexists(link):
                raise LinkPathError(
                    f"{link} exists and is not a link: refusing to replace it (choose --link)"
                )
            return
        target = os.readlink(link)
    except OSError as exc:
        raise LinkPathError(f"{link}: cannot inspect ({exc.strerror or exc})") from None
    if not target.startswith("/dev/pts/"):
        raise LinkPathError(
            f"{link} is a link to {target}, not an emulator's pty: refusing to replace it"
        )


class LinkLock:
    """An exclusive flock on LINK.lock, held for the emulator's life."""

    def __init__(self, link: str) -> None:
        self.path = f"{link}.lock"
        try:
            self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise LinkPathError(f"{self.path}: cannot create ({exc.strerror or exc})") from None
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = os.pread(self._fd, 32, 0).decode(errors="replace").strip() or "?"
            os.close(self._fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise LinkPathError(
                    f"{link} is held by a running emulator (pid {holder}): stop it or "
                    "choose another --link"
                ) from None
            raise LinkPathError(f"{self.path}: cannot lock ({exc.strerror or exc})") from None
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, f"{os.getpid()}\n".encode(), 0)

    def release(self) -> None:
        if self._fd < 0:
            return
        with contextlib.suppress(OSError):
            os.unlink(self.path)
        os.close(self._fd)
        self._fd = -1


class PtyDevice:
    """A serial device on a pty: the host loop of every emulator. Use as a context manager
    (a thread) or `run_forever()` (the CLI)."""

    def __init__(
        self,
        front: FrontEnd,
        link: str | None = None,
        *,
        baud: int = 1_000_000,
        realistic: bool = False,
        latency_ms: float = 1.0,
        faults: str | FaultPlan | None = None,
        seed: int = 0,
        echo: bool = False,
    ) -> None:
        self.front = front
        self.link = link
        self.baud = baud
        self.realistic = realistic
        self.latency = latency_ms / 1e3
        self.plan = faults if isinstance(faults, FaultPlan) else FaultPlan.parse(faults)
        self.echo = echo
        self.counters = EmulatorCounters()
        self.rng = random.Random(seed)
        self.lock = threading.RLock()
        self._calls: queue.SimpleQueue[tuple[Callable[[], Any], queue.SimpleQueue[Any]]] = (
            queue.SimpleQueue()
        )
        self._stopping = False
        self._thread: threading.Thread | None = None
        self._master: int | None = None
        self._slave: int | None = None
        self.path = ""
        self._return_at: float | None = None  # port vanished: when it comes back
        self._gone = False
        self._hung_until = 0.0
        self.hung_since: float | None = None
        self._tx_heap: list[tuple[float, int, bytes]] = []
        self._tx_count = 0
        self._wire_free = 0.0
        self._rx_queue: deque[tuple[float, bytes, list[Fault]]] = deque()
        self._blackout = 0
        self._last_reply = b""  # the last reply packet sent (stale_tx sends it again)
        self._baud_checked = -1.0
        self._baud_ok = True
        self._lock_file: LinkLock | None = None
        if link:
            _check_link(link)
            self._lock_file = LinkLock(link)
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        front.attach(self)
        try:
            self._open_pty()
        except BaseException:
            self.stop()
            raise

    # ---- life cycle -------------------------------------------------------------------------

    def __enter__(self) -> PtyDevice:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> PtyDevice:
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
        if self._lock_file is not None:
            self._lock_file.release()
            self._lock_file = None

    def request_stop(self) -> None:
        """Safe from a signal handler: the loop ends at its next wake-up."""
        self._stopping = True
        self._wake()

    def run_forever(self) -> None:
        while not self._stopping:
            now = time.monotonic()
            with self.lock:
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
                    with self.lock:
                        self._on_bytes(data, time.monotonic())

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")

    def submit(self, fn: Callable[[], Any]) -> Any:
        """Run `fn` on the loop (or directly when no loop runs): the loop owns the state."""
        if self._thread is None or self._thread is threading.current_thread():
            with self.lock:
                return fn()
        done: queue.SimpleQueue[tuple[bool, Any]] = queue.SimpleQueue()
        self._calls.put((fn, done))
        self._wake()
        ok, value = done.get(timeout=5)
        if not ok:
            raise value
        return value

    def _run_calls(self) -> None:
        while not self._calls.empty():
            try:
                fn, done = self._calls.get_nowait()
            except queue.Empty:
                return
            try:
                done.put((True, fn()))
            except Exception as exc:  # the caller's error, raised in the caller's thread
                done.put((False, exc))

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
        self.front.reopened()

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        if self.link and self._lock_file is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.link)

    @property
    def port(self) -> str:
        """The path a host should open: the stable symlink if there is one."""
        return self.link or self.path

    @property
    def open(self) -> bool:
        return self._master is not None

    def vanish(self, seconds: float | None) -> None:
        """Close the port; it comes back after `seconds` (None: never)."""
        self.submit(lambda: self._vanish(seconds, time.monotonic()))

    def _vanish(self, seconds: float | None, now: float) -> None:
        self._close_pty()
        self._tx_heap.clear()
        self._rx_queue.clear()
        self._gone = seconds is None or seconds == float("inf")
        self._return_at = None if self._gone else now + float(seconds or 0.0)

    def forget_pending(self) -> None:
        """A device reset: bytes queued for the wire or for parsing are lost."""
        self._tx_heap.clear()
        self._rx_queue.clear()

    def _host_baud(self) -> int | None:
        try:
            return BAUD_OF_SPEED.get(termios.tcgetattr(self._master)[5])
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

    def send(self, data: bytes, now: float, delay: float = 0.0) -> None:
        """Put bytes on the wire `delay` s from now (paced by baud and latency if realistic)."""
        due = now + delay
        if self.realistic:
            start = max(due, self._wire_free)
            self._wire_free = start + len(data) * 10 / self.baud
            due = max(due, self._wire_free + self.latency)
        if due <= now:
            self._write(data)
        else:
            self._tx_count += 1
            heapq.heappush(self._tx_heap, (due, self._tx_count, data))

    # ---- the periodic part ----------------------------------------------------------------------

    def _tick(self, now: float) -> None:
        returning = self._return_at is not None and now >= self._return_at
        if self._master is None and not self._gone and returning:
            self._return_at = None
            self._open_pty()
        while self._tx_heap and self._tx_heap[0][0] <= now:
            self._write(heapq.heappop(self._tx_heap)[2])
        while self._rx_queue and self._rx_queue[0][0] <= now:
            _, packet, faults = self._rx_queue.popleft()
            self._on_packet(packet, faults, now)
        if now < self._hung_until:
            return
        self.front.tick(now)
        self.hung_since = None

    def _next_wakeup(self, now: float) -> float:
        if now < self._hung_until:
            return min(0.5, self._hung_until - now)
        times = [now + 0.5, self.front.next_wakeup(now)]
        if self._master is None:
            times.append(now + 0.01)
        if self._tx_heap:
            times.append(self._tx_heap[0][0])
        if self._rx_queue:
            times.append(self._rx_queue[0][0])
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
            self.send(self.rng.randbytes(len(data)), now)
            return
        for packet in self.front.split(data, now):
            self.counters.rx_packets += 1
            faults = self.plan.at(self.counters.rx_packets)
            if self.realistic:
                due = now + self.latency + len(packet) * 10 / self.baud
                if self._rx_queue:
                    due = max(due, self._rx_queue[-1][0])
                self._rx_queue.append((due, packet, faults))
            else:
                self._on_packet(packet, faults, now)

    def _on_packet(self, packet: bytes, faults: list[Fault], now: float) -> None:
        kinds = {f.kind: f.param for f in faults}
        for kind in kinds:
            self.counters.faults += 1
            self.counters.by_fault[kind] = self.counters.by_fault.get(kind, 0) + 1
        if "corrupt_rx" in kinds:
            flipped = bytearray(packet)
            flipped[self.rng.randrange(len(flipped))] ^= 1 << self.rng.randrange(8)
            packet = bytes(flipped)
        request = self.front.parse(packet)
        if request is None:
            self.counters.rx_errors += 1
            return
        self.counters.rx_frames += 1
        if "blackout" in kinds:
            self._blackout = int(kinds["blackout"] or 0)
        lost = self._blackout > 0
        self._blackout = max(0, self._blackout - 1)
        if "drop_rx" in kinds:
            return
        if "vanish" in kinds or "gone" in kinds:
            self._vanish(kinds.get("vanish"), now)
            return
        if "hang" in kinds:
            param = kinds["hang"]
            self.hung_since = now
            self._hung_until = now + (float("inf") if param is None else param)
            return
        replies = self.front.serve(request, kinds, now)
        self.transmit(replies, kinds, now, lost)

    def transmit(
        self,
        replies: list[tuple[bytes, float]],
        kinds: dict[str, float | None],
        now: float,
        lost: bool,
    ) -> None:
        """Send a request's reply packets; the wire faults hit one of them."""
        if not replies:
            return
        self.counters.tx_frames += len(replies)
        if lost:
            return
        hit = self.rng.randrange(len(replies)) if len(replies) > 1 else 0
        stale, self._last_reply = self._last_reply, replies[-1][0]
        for i, (reply, delay) in enumerate(replies):
            here = kinds if i == hit else {}
            if "stale_tx" in here and stale:
                # a copy of the previous request's answer that comes after the host flushed
                # its input and asked again: byte for byte a plausible answer
                self.send(stale, now, delay)
            if "drop_tx" in here:
                continue
            if "garbage" in here:
                self.send(self.rng.randbytes(self.rng.randint(1, 64)), now, delay)
            if "corrupt_tx" in here:
                noisy = bytearray(reply)
                noisy[self.rng.randrange(1, len(noisy) - 1)] ^= self.rng.randint(1, 255)
                reply = bytes(noisy)
            if "delay_tx" in here:
                delay += float(here["delay_tx"] or 0.0)
            self.send(reply, now, delay)
            if "dup_tx" in here:
                self.send(reply, now, delay)
