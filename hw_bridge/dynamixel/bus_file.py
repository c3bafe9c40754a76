"""The bus file (TOML): which servo drives which joint, and how it is mounted.

    port = "/dev/serial/by-id/usb-FTDI_USB__-__Serial_Converter_FT4TFSV1-if00-port0"
    baud = 1000000
    protocol = 2                  # 2: X series (Protocol 2.0); 1: RX series (Protocol 1.0)

    [[joints]]                    # one table per model joint, in the model's joint order
    name = "shoulder_yaw"
    id = 1
    model = "XM430-W350"
    direction = 1                 # +1: the joint's angle grows with the servo's ticks
    offset = 2048                 # ticks at the joint's zero angle

A joint at angle q (rad) is at raw ticks offset + direction * q * ticks_per_rad. `minarm
calibrate` writes this file (atomically); DynamixelBridge and `minarm replay --bus` read it
and refuse, in one line naming the field, anything that cannot be right.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hw_bridge.dynamixel.tables import MODELS, ServoModel
from learning.runs import write_atomic

SDK_BAUDS = (
    9600,
    19200,
    38400,
    57600,
    115200,
    230400,
    460800,
    500000,
    576000,
    921600,
    1000000,
    1152000,
    2000000,
    2500000,
    3000000,
    3500000,
    4000000,
)  # fmt: skip  (PortHandler.setBaudRate refuses any other rate)
MAX_ID = {2: 252, 1: 253}


class BusFileError(ValueError):
    """A bus file that cannot be used (one line, naming the file and the field)."""


@dataclass(frozen=True)
class JointServo:
    name: str
    servo_id: int
    model: ServoModel
    direction: int
    offset: int

    def raw(self, q: float) -> float:
        """Ticks at joint angle q, unrounded."""
        return self.offset + self.direction * q * self.model.ticks_per_rad

    def angle(self, raw: float) -> float:
        return self.direction * (raw - self.offset) / self.model.ticks_per_rad

    @property
    def label(self) -> str:
        return f"servo {self.servo_id} ({self.name})"


@dataclass(frozen=True)
class BusFile:
    port: str
    baud: int
    protocol: int
    joints: tuple[JointServo, ...]
    path: Path | None = None

    def check_joints(self, names: Sequence[str]) -> None:
        """The bus must drive exactly the model's joints, in its order."""
        mine = tuple(j.name for j in self.joints)
        if mine != tuple(names):
            where = self.path or "bus file"
            raise BusFileError(f"{where}: joints {list(mine)} are not the model's {list(names)}")

    def to_toml(self) -> str:
        lines = [
            "# minarm bus file (written by minarm calibrate; see docs/hardware.md)",
            f"port = {_quote(self.port)}",
            f"baud = {self.baud}",
            f"protocol = {self.protocol}",
        ]
        for j in self.joints:
            lines += [
                "",
                "[[joints]]",
                f"name = {_quote(j.name)}",
                f"id = {j.servo_id}",
                f"model = {_quote(j.model.name)}",
                f"direction = {j.direction}",
                f"offset = {j.offset}",
            ]
        return "\n".join(lines) + "\n"

    def write(self, path: Path) -> None:
        write_atomic(Path(path), self.to_toml().encode())


def _quote(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _int(table: dict[str, Any], key: str, where: str) -> int:
    value = table.get(key)
    if isinstance(value, bool) or not isinstance(value, int):
        raise BusFileError(f"{where}: {key} must be an integer, got {value!r}")
    return value


def parse_bus(doc: dict[str, Any], where: str) -> BusFile:
    port = doc.get("port")
    if not isinstance(port, str) or not port:
        raise BusFileError(f"{where}: port must be a non-empty string, got {port!r}")
    baud = _int(doc, "baud", where)
    if baud not in SDK_BAUDS:
        raise BusFileError(f"{where}: baud {baud} is not a rate the Dynamixel SDK can set")
    protocol = _int(doc, "protocol", where)
    if protocol not in (1, 2):
        raise BusFileError(f"{where}: protocol must be 1 or 2, got {protocol}")
    rows = doc.get("joints")
    if not isinstance(rows, list) or not rows or not all(isinstance(r, dict) for r in rows):
        raise BusFileError(f"{where}: needs one [[joints]] table per joint")
    joints = []
    for k, row in enumerate(rows, start=1):
        at = f"{where}: joints[{k}]"
        name = row.get("name")
        if not isinstance(name, str) or not name:
            raise BusFileError(f"{at}: name must be a non-empty string")
        servo_id = _int(row, "id", at)
        if not 0 <= servo_id <= MAX_ID[protocol]:
            raise BusFileError(f"{at} ({name}): id {servo_id} outside 0..{MAX_ID[protocol]}")
        model = MODELS.get(str(row.get("model")))
        if model is None:
            raise BusFileError(
                f"{at} ({name}): unknown model {row.get('model')!r} (known: {', '.join(MODELS)})"
            )
        if model.protocol != protocol:
            raise BusFileError(f"{at} ({name}): {model.name} does not speak Protocol {protocol}.0")
        direction = _int(row, "direction", at)
        if direction not in (1, -1):
            raise BusFileError(f"{at} ({name}): direction must be 1 or -1, got {direction}")
        offset = _int(row, "offset", at)
        if not -model.ticks <= offset <= 2 * model.ticks:
            raise BusFileError(f"{at} ({name}): offset {offset} is not a plausible tick count")
        joints.append(JointServo(name, servo_id, model, direction, offset))
    ids = [j.servo_id for j in joints]
    if len(set(ids)) != len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        raise BusFileError(f"{where}: servo id {dup} is given to two joints")
    names = [j.name for j in joints]
    if len(set(names)) != len(names):
        raise BusFileError(f"{where}: a joint is listed twice")
    return BusFile(port, baud, protocol, tuple(joints))


def read_bus(path: Path) -> BusFile:
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise BusFileError(f"{path}: no such bus file (make one with minarm calibrate)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise BusFileError(f"{path}: cannot read ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise BusFileError(f"{path}: not TOML ({exc})") from None
    bus = parse_bus(doc, str(path))
    return BusFile(bus.port, bus.baud, bus.protocol, bus.joints, path)


def limit_ticks(joint: JointServo, lower: float, upper: float, slack: int) -> tuple[int, int]:
    """The servo's position limits for a joint's [lower, upper]: the innermost ticks, the
    model's limits allowed `slack` ticks beyond the servo's range (then its end)."""
    a, b = sorted((joint.raw(lower), joint.raw(upper)))
    top = joint.model.max_tick
    if a < -slack or b > top + slack or not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(
            f"{joint.label}: limits [{lower:.4f}, {upper:.4f}] rad need ticks "
            f"[{a:.1f}, {b:.1f}], outside the {joint.model.name}'s 0..{top}: check offset "
            "and direction (minarm calibrate)"
        )
    return max(0, math.ceil(a - 1e-9)), min(top, math.floor(b + 1e-9))
