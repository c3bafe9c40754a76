"""A 7-joint test arm independent of the MJCF (so link tests do not move when the model
does), an emulator on a real pty and a SerialBridge connected to it; and the model's scene
(built once per session) for SimBridge and replay tests."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from hw_bridge.bridge import ArmConfig, Bridge, BridgeEvent
from hw_bridge.emulator.board import BoardEmulator, Executed
from hw_bridge.serial_bridge import SerialBridge
from minarm_mj.physics_arm import PhysicsArm
from minarm_mj.scene import Scene, build_scene

N = 7


def _tip(q: np.ndarray) -> np.ndarray:
    """Test double of the FK: the tip reaches the board (z <= 0) once joint 2 passes 1 rad."""
    return np.array([0.0, 0.0, 0.1 * (1.0 - q[1])])


def make_config() -> ArmConfig:
    names = tuple(f"j{i + 1}" for i in range(N))
    return ArmConfig(
        names,
        lower=np.full(N, -2.0),
        upper=np.full(N, 2.0),
        velocity_limit=np.full(N, 100.0),
        home=np.zeros(N),
        fk=_tip,
    )


@pytest.fixture
def config() -> ArmConfig:
    return make_config()


@pytest.fixture(scope="session")
def scene() -> Scene:
    """The default 4x2 board scene with its cell table (shared: SimBridge resets it)."""
    return build_scene()


def physics_arm() -> PhysicsArm:
    """The simulator's arm for an emulator (its own scene: the emulator steps it in a thread)."""
    return PhysicsArm(build_scene(check_reach=False))


@pytest.fixture
def make_emulator(tmp_path: Path) -> Iterator[Callable[..., BoardEmulator]]:
    """The board; `arm=physics_arm()` puts the simulator's arm behind it, else (or with
    `config=`) the kinematic link-test arm."""
    started: list[BoardEmulator] = []

    def factory(**kwargs: object) -> BoardEmulator:
        kwargs.setdefault("link", str(tmp_path / f"ttyEMU{len(started)}"))
        arm = kwargs.pop("arm", None) or kwargs.pop("config", None) or make_config()
        emu = BoardEmulator(arm, **kwargs).start()  # type: ignore[arg-type]
        started.append(emu)
        return emu

    yield factory
    for emu in started:
        emu.stop()


@pytest.fixture
def make_bridge() -> Iterator[Callable[..., SerialBridge]]:
    opened: list[SerialBridge] = []

    def factory(emu: BoardEmulator, **kwargs: object) -> SerialBridge:
        kwargs.setdefault("config", make_config())
        kwargs.setdefault("seed", 1)
        bridge = SerialBridge(emu.port, emu.baud, **kwargs)  # type: ignore[arg-type]
        bridge.connect()
        opened.append(bridge)
        return bridge

    yield factory
    for bridge in opened:
        bridge.close()


def poses(n: int, seed: int = 0) -> np.ndarray:
    """n reachable absolute targets, each different from the last."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-0.5, 0.5, size=(n, N))


def assert_exactly_once(record: list[Executed], targets: np.ndarray, first_id: int = 1) -> int:
    """Every target executed once, in order, with its pose; a flagged re-issue after a cold
    reset may repeat the previous target's identical pose. Returns the number of re-issues."""
    expected = {
        first_id + i: tuple(int(v) for v in np.round(q * 1e6)) for i, q in enumerate(targets)
    }
    seen: list[int] = []
    reissues = 0
    for entry in record:
        assert entry.q_urad == expected[entry.target_id], f"target {entry.target_id}: wrong pose"
        if seen and entry.target_id == seen[-1]:
            assert entry.reissue, f"target {entry.target_id} executed twice without the flag"
            reissues += 1
            continue
        assert entry.target_id not in seen, f"target {entry.target_id} executed twice"
        seen.append(entry.target_id)
    assert seen == sorted(expected), f"skipped or reordered: {sorted(set(expected) - set(seen))}"
    return reissues


def collect_events(bridge: Bridge, count: int, timeout: float = 2.0) -> list[BridgeEvent]:
    """Events arrive one at a time (each waits for the previous one's ack): poll for them."""
    events: list[BridgeEvent] = []
    deadline = time.monotonic() + timeout
    while len(events) < count and time.monotonic() < deadline:
        events += bridge.events()
        time.sleep(0.01)
    return events
