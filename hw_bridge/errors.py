"""Exceptions of the hardware bridge: each names its cause and, where one exists, the fix."""

from __future__ import annotations


class BridgeError(Exception):
    """Base of every bridge failure."""


class LinkError(BridgeError):
    """The serial link failed."""


class LinkTimeout(LinkError):
    """No valid reply after every retransmission (or a write that could not complete)."""


class WrongBaud(LinkTimeout):
    """Bytes arrive but never form a frame: the two ends almost surely disagree on the baud."""


class LinkCorrupt(LinkTimeout):
    """Replies arrive as our frames but every one fails its CRC: noise, not the baud rate."""


class LinkLost(LinkError):
    """The port went away (unplugged, device closed) and did not come back in time."""


class PortMissing(LinkLost):
    """The port path does not exist (ENOENT)."""


class PortBusy(LinkError):
    """Another process holds the port (exclusive lock, errno 11)."""


class PermissionDenied(LinkError):
    """The port exists but this user may not open it (errno 13)."""


class DeviceReset(LinkError):
    """The device answered NOT_READY: it rebooted and wants a new HELLO."""

    def __init__(self, message: str, boot_id: int | None = None) -> None:
        super().__init__(message)
        self.boot_id = boot_id


class IncompatibleFirmware(BridgeError):
    """Protocol version, message schema or joint layout differ from this host's."""


class LimitsMismatch(IncompatibleFirmware):
    """The device's joint limits hash differs from the model's: refuse to move."""


class MoveTimeout(BridgeError):
    """A move did not report completion within the caller's timeout."""


class BusError(BridgeError):
    """The servo bus refused something (a write out of range, a missing register)."""


class ServoMissing(BusError):
    """A servo of the bus file did not answer a ping."""


class WrongModel(BusError):
    """A servo answered with another model number than the bus file's."""


class ServoFault(BusError):
    """A servo reports a hardware error (overload, overheating, voltage) or lost its torque."""


class JointOutsideLimits(BusError):
    """A joint sits beyond the model's limits (moved by hand): torque on would drive it."""


class ServoNotAnswering(LinkTimeout):
    """A servo stopped answering (no status packet after every retry)."""


class LimitsOutOfRange(IncompatibleFirmware):
    """The model's joint limits, through the calibration, fall outside a servo's range."""
