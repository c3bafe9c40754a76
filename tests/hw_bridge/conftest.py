"""A 7-joint test arm independent of the MJCF (so link tests do not move when the model
does), an emulator on a real pty and a SerialBridge connected to it; and the model's scene
(built once per session) for SimBridge and replay tests."""

from __future__ import annotations

import contextlib
import io
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hw_bridge.bridge import ArmConfig, Bridge, BridgeEvent
from hw_bridge.dynamixel.bridge import DynamixelBridge
from hw_bridge.dynamixel.bus_file import BusFile, JointServo
from hw_bridge.emulator.board import BoardEmulator, Executed
from hw_bridge.emulator.bus import BusEmulator
from hw_bridge.replay import ReplayLog, ReplayTask, replay
from hw_bridge.serial_bridge import SerialBridge
from minarm_mj.cli import main
from minarm_mj.commands.replay import connect, load_source, make_task, open_bridge
from minarm_mj.physics_arm import PhysicsArm, scene_arm_config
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


FIRMWARE_WATCHDOG_S = 0.5  # docs/protocol.md: a frame from the host at least this often
# A loaded 2-core machine's kernel can hold a pty's bytes back for a few hundred ms; on top
# of a fault's own silence (a vanished port, a blackout) that starves a 0.5 s watchdog. The
# tests of the watchdog and the heartbeat give FIRMWARE_WATCHDOG_S; the others this.
TEST_WATCHDOG_S = 2.0


@pytest.fixture
def make_emulator(tmp_path: Path) -> Iterator[Callable[..., BoardEmulator]]:
    """The board; `arm=physics_arm()` puts the simulator's arm behind it, else (or with
    `config=`) the kinematic link-test arm."""
    started: list[BoardEmulator] = []

    def factory(**kwargs: object) -> BoardEmulator:
        kwargs.setdefault("link", str(tmp_path / f"ttyEMU{len(started)}"))
        kwargs.setdefault("watchdog_s", TEST_WATCHDOG_S)
        arm = kwargs.pop("arm", None) or kwargs.pop("config", None) or make_config()
        emu = BoardEmulator(arm, **kwargs).start()  # type: ignore[arg-type]
        started.append(emu)
        return emu

    yield factory
    for emu in started:
        emu.stop()


@pytest.fixture
def opened() -> Iterator[list[Any]]:
    """Bridges a test connected: closed after it."""
    bridges: list[Any] = []
    yield bridges
    for bridge in bridges:
        bridge.close()


@pytest.fixture
def make_bridge(opened: list[Any]) -> Callable[..., SerialBridge]:
    def factory(emu: BoardEmulator, **kwargs: object) -> SerialBridge:
        kwargs.setdefault("config", make_config())
        kwargs.setdefault("seed", 1)
        bridge = SerialBridge(emu.port, emu.baud, **kwargs)  # type: ignore[arg-type]
        opened.append(bridge)
        bridge.connect()
        return bridge

    return factory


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


def true_bus(emu: BusEmulator, port: str | None = None) -> BusFile:
    """The bus file a perfect calibration writes: the emulator's own mounting."""
    joints = tuple(
        JointServo(name, s.id, s.model, s.direction, s.zero)
        for name, s in zip(emu.config.joint_names, emu.servos, strict=True)
    )
    return BusFile(port or emu.port, emu.baud, emu.bus.protocol, joints)


@pytest.fixture
def make_bus(tmp_path: Path) -> Iterator[Callable[..., BusEmulator]]:
    """A Dynamixel bus emulator ("dynamixel" or "dynamixel-1") over the simulator's arm."""
    started: list[BusEmulator] = []

    def factory(protocol: str = "dynamixel", **kwargs: object) -> BusEmulator:
        kwargs.setdefault("link", str(tmp_path / f"ttyBUS{len(started)}"))
        emu = BusEmulator(kwargs.pop("arm", None) or physics_arm(), protocol, **kwargs)  # type: ignore[arg-type]
        started.append(emu.start())
        return emu

    yield factory
    for emu in started:
        emu.stop()


@pytest.fixture
def make_dxl(scene: Scene, opened: list[Any]) -> Callable[..., DynamixelBridge]:
    """A connected DynamixelBridge on an emulator's bus, calibrated by the emulator's truth."""

    def factory(emu: BusEmulator, **kwargs: object) -> DynamixelBridge:
        bridge = DynamixelBridge(true_bus(emu), scene_arm_config(scene), seed=1, **kwargs)  # type: ignore[arg-type]
        opened.append(bridge)
        bridge.connect()
        return bridge

    return factory


MOVE_TIME = 0.3  # s per cell move in replay tests (the legs: 60, 180, 60 ms)


def cli(*argv: str) -> tuple[int, str]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(list(argv))
    return code, out.getvalue()


@pytest.fixture(scope="session")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny trained run (4x2 board, factored learner) to replay."""
    folder = tmp_path_factory.mktemp("run") / "tiny"
    code, _ = cli(
        "train", "--backend", "logic", "--agent", "factored", "--actions", "30",
        "--out", str(folder), "--no-plots", "--json",
    )  # fmt: skip
    assert code == 0
    return folder


@pytest.fixture(scope="session")
def short_run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run on the same 4x2 board with two black cells at opposite corners: 8 legs (two
    presses, a transfer across the board) where the tiny run has 14. For the replays that
    run in real time through an emulator: each leg costs about half a second of physics
    settling, and a longer sequence adds nothing that scripts/bench_replay.py's 200 targets
    do not cover."""
    folder = tmp_path_factory.mktemp("run") / "short"
    code, _ = cli(
        "train", "--backend", "logic", "--agent", "factored", "--actions", "30",
        "--board", "BW/WW/WW/WB", "--start", "2,0", "--out", str(folder), "--no-plots", "--json",
    )  # fmt: skip
    assert code == 0
    return folder


def _task(run_dir: Path, scene: Scene) -> ReplayTask:
    source = load_source(run_dir)
    return make_task(
        scene, source.board, source.start, source.cells, source.v_b, MOVE_TIME, source.header
    )


@pytest.fixture
def task(run_dir: Path, scene: Scene) -> ReplayTask:
    return _task(run_dir, scene)


@pytest.fixture
def short_task(short_run_dir: Path, scene: Scene) -> ReplayTask:
    return _task(short_run_dir, scene)


def replay_to(
    port: str, scene: Scene, task: ReplayTask, log: Path, bus: BusFile | None = None
) -> None:
    """One replay through the CLI's own bridge choice and connect checks, logged to `log`."""
    bridge = open_bridge(port, None, scene, bus=bus)
    info = connect(bridge, task)
    try:
        with ReplayLog(log) as writer:
            replay(bridge, info, task, writer)
    finally:
        bridge.close()
