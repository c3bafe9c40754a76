"""The Bridge contract, asserted only through the Bridge interface, against every
implementation: SerialBridge + board emulator over a real pty (7-joint test arm), SimBridge
over the MuJoCo scene (the model arm), and DynamixelBridge + bus emulator over a real pty
(the model arm on seven X-series or RX-series servos). A rig supplies each arm's safe poses
and how exact its readings are; the assertions are the same. Link-only behaviour
(watchdog, heartbeat, emulated lag and noise) is at the end."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest

from hw_bridge.bridge import AckStatus, ArmConfig, Bridge
from hw_bridge.messages import DoneResult, EventKind, Fault, from_urad
from minarm_mj.physics_arm import scene_arm_config
from minarm_mj.sim_bridge import SimBridge
from tests.hw_bridge.conftest import FIRMWARE_WATCHDOG_S, collect_events, make_config


@dataclass
class Rig:
    """One Bridge and the poses its arm may safely be sent to."""

    bridge: Bridge
    config: ArmConfig  # what the model says (the bridge must agree)
    poses: np.ndarray  # free poses, pairwise distinct, clear of the board
    far: np.ndarray  # far enough from home that 5 ms is too fast
    above: np.ndarray  # clear of the board, right above `down`
    down: np.ndarray  # the tip on the board
    limit_joint: int  # pushing it past its upper limit from poses[0] keeps the tip clear
    atol: float  # how close REACHED brings the measured joints
    quantum: float = 1e-6  # the device's angle quantum (a servo bus: one encoder tick)

    def duration(self, q0: np.ndarray, q1: np.ndarray) -> float:
        """Twice the velocity-limited time, at least 50 ms, whole ms: never stretched."""
        needed = 1.875 * np.max(np.abs(np.asarray(q1) - q0) / self.config.velocity_limit)
        return max(0.05, math.ceil(2e3 * needed) / 1e3)


RigFactory = Callable[..., Rig]


@pytest.fixture
def serial_rig(make_emulator, make_bridge) -> RigFactory:
    def factory(heartbeat: float | None = 0.1, **emu_kwargs: object) -> Rig:
        bridge = make_bridge(make_emulator(**emu_kwargs), heartbeat=heartbeat)
        free = np.array([np.linspace(-0.3, 0.3, 7), np.full(7, 0.1), np.full(7, -0.1)])
        down = np.zeros(7)
        down[1] = 1.2  # the test arm's tip reaches the board past 1 rad
        return Rig(bridge, make_config(), free, np.full(7, 1.0), np.zeros(7), down, 3, atol=1e-6)

    return factory


@pytest.fixture
def sim_rig(scene) -> RigFactory:
    def factory() -> Rig:
        bridge = SimBridge(scene, realtime=False, seed=1)
        bridge.connect()
        table = scene.cell_table
        home = scene.kin.home
        far = int(np.argmax(np.abs(table.hover - home).max(axis=1)))
        return Rig(
            bridge,
            scene_arm_config(scene),
            table.hover[[0, 3, 5]],
            table.hover[far],
            table.hover[2],
            table.touch[2],
            limit_joint=0,  # shoulder yaw: turning keeps the tip at hover height
            atol=500e-6,  # the protocol's REACHED: measured within 500 urad
        )

    return factory


@pytest.fixture
def bus_rig(sim_rig, make_bus, make_dxl) -> Callable[[str], Rig]:
    def factory(protocol: str) -> Rig:
        bridge = make_dxl(make_bus(protocol))
        rig = sim_rig()
        rig.bridge.close()
        quantum = bridge.resolution
        rig.bridge, rig.quantum, rig.atol = bridge, quantum, 500e-6 + quantum / 2
        return rig

    return factory


@pytest.fixture(params=["serial", "sim", "dynamixel", "dynamixel-1"])
def open_rig(request: pytest.FixtureRequest) -> RigFactory:
    if request.param.startswith("dynamixel"):
        bus = request.getfixturevalue("bus_rig")
        return lambda: bus(request.param)
    return request.getfixturevalue(f"{request.param}_rig")


def test_connect_reports_device_and_model_limits(open_rig: RigFactory) -> None:
    rig = open_rig()
    bridge = rig.bridge
    assert isinstance(bridge, Bridge)
    assert bridge.config.limits_hash == rig.config.limits_hash
    st = bridge.status()
    assert st.faults == Fault.NONE and st.last_target == 0
    assert np.allclose(bridge.measured_joints(), rig.config.home, atol=rig.quantum)


def test_move_reaches_absolute_target(open_rig: RigFactory) -> None:
    rig = open_rig()
    bridge, q = rig.bridge, rig.poses[0]
    duration = rig.duration(rig.config.home, q)
    ack = bridge.move(1, q, duration)
    assert ack.status == AckStatus.OK and ack.accepted and ack.duration == duration
    done = bridge.wait_done(1)
    assert done.result == DoneResult.REACHED and done.target_id == 1
    assert np.allclose(done.q_measured, q, atol=rig.atol)
    st = bridge.status()
    assert (st.last_target, st.done_target) == (1, 1)


def test_out_of_limit_rejected_or_clamped(open_rig: RigFactory) -> None:
    rig = open_rig()
    bridge, j = rig.bridge, rig.limit_joint
    upper = from_urad(rig.config.wire[:, 1])
    q = rig.poses[0].copy()
    q[j] = upper[j] + 0.5
    clipped = q.copy()
    clipped[j] = upper[j]
    duration = rig.duration(rig.config.home, clipped)
    ack = bridge.move(1, q, duration)
    assert ack.status == AckStatus.REJECTED_LIMIT and not ack.accepted
    assert bridge.status().last_target == 0
    ack = bridge.move(2, q, duration, clamp=True)
    assert ack.status == AckStatus.CLAMPED and ack.clamped
    assert abs(ack.q_exec[j] - upper[j]) <= rig.quantum  # a servo: the last tick inside
    assert bridge.wait_done(2).result == DoneResult.REACHED


def test_too_fast_is_stretched_and_reported(open_rig: RigFactory) -> None:
    rig = open_rig()
    start = rig.bridge.measured_joints()  # home, as exactly as the device reads it
    needed = 1.875 * np.max(np.abs(rig.far - start) / rig.config.velocity_limit)
    ack = rig.bridge.move(1, rig.far, 0.005)
    assert ack.status == AckStatus.STRETCHED and ack.stretched
    assert ack.duration == math.ceil(needed * 1e3) / 1e3  # rounded up to whole ms
    assert rig.bridge.wait_done(1).result == DoneResult.REACHED


def test_old_target_id_is_duplicate_and_not_executed(open_rig: RigFactory) -> None:
    rig = open_rig()
    bridge, a, b = rig.bridge, rig.poses[1], rig.poses[2]
    bridge.move(5, a, rig.duration(rig.config.home, a))
    bridge.wait_done(5)
    assert bridge.move(5, b, rig.duration(a, b)).status == AckStatus.DUPLICATE
    assert bridge.move(3, b, rig.duration(a, b)).status == AckStatus.DUPLICATE
    assert np.allclose(bridge.measured_joints(), a, atol=rig.atol)


def _long_move(rig: Rig) -> np.ndarray:
    q = rig.poses[0]
    assert rig.bridge.move(1, q, 0.4).status == AckStatus.OK  # OK: not stretched
    return q


def test_a_move_while_one_runs_is_busy_and_not_executed(open_rig: RigFactory) -> None:
    rig = open_rig()
    bridge = rig.bridge
    q = _long_move(rig)
    assert bridge.move(2, rig.poses[1], 0.4).status == AckStatus.BUSY
    assert bridge.wait_done(1).result == DoneResult.REACHED
    assert np.allclose(bridge.measured_joints(), q, atol=rig.atol)
    assert bridge.status().last_target == 1


def test_estop_during_move_aborts_and_latches(open_rig: RigFactory) -> None:
    rig = open_rig()
    bridge, home = rig.bridge, rig.config.home
    q = _long_move(rig)
    time.sleep(0.1)
    bridge.estop()
    done = bridge.wait_done(1)
    assert done.result == DoneResult.ABORTED
    assert not np.allclose(done.q_measured, q, atol=rig.atol)  # held where it was
    assert bridge.status().faults & Fault.ESTOP
    assert bridge.move(2, home, 0.05).status == AckStatus.ESTOPPED
    bridge.clear_estop()
    assert bridge.move(3, home, rig.duration(done.q_measured, home)).accepted
    assert bridge.wait_done(3).result == DoneResult.REACHED


def test_stop_aborts_without_latch(open_rig: RigFactory) -> None:
    rig = open_rig()
    bridge = rig.bridge
    _long_move(rig)
    time.sleep(0.05)
    bridge.stop()
    assert bridge.wait_done(1).result == DoneResult.ABORTED
    assert bridge.status().faults == Fault.NONE
    assert bridge.move(2, rig.config.home, 0.05).accepted


def test_touch_events_exactly_once(open_rig: RigFactory) -> None:
    rig = open_rig()
    bridge = rig.bridge
    q = rig.config.home
    for target_id, pose in enumerate((rig.above, rig.down, rig.above), start=1):
        bridge.move(target_id, pose, rig.duration(q, pose))
        q = bridge.wait_done(target_id).q_measured
    kinds = [e.kind for e in collect_events(bridge, 2)]
    assert kinds == [EventKind.TOUCH_DOWN, EventKind.TOUCH_UP]
    assert bridge.events() == []


# ---- the serial link only: the simulator has no link to watch, no emulated lag or noise ------


def test_watchdog_expiry_holds_and_latches(serial_rig: RigFactory) -> None:
    bridge = serial_rig(heartbeat=None, watchdog_s=FIRMWARE_WATCHDOG_S).bridge
    bridge.move(1, np.full(7, 0.5), 2.0)
    time.sleep(0.8)  # > 500 ms without a frame from the host
    done = bridge.wait_done(1)
    assert done.result == DoneResult.ABORTED
    assert bridge.status().faults & Fault.WATCHDOG
    assert EventKind.WATCHDOG in [e.kind for e in bridge.events()]
    assert bridge.move(2, np.zeros(7), 0.05).status == AckStatus.FAULTED
    bridge.clear_fault()
    assert bridge.move(3, np.zeros(7), 0.05).accepted


def test_heartbeat_keeps_an_idle_session_alive(serial_rig: RigFactory) -> None:
    bridge = serial_rig(watchdog_s=FIRMWARE_WATCHDOG_S).bridge
    time.sleep(0.8)
    assert bridge.status().faults == Fault.NONE


def test_measured_joints_with_lag_and_noise(serial_rig: RigFactory) -> None:
    bridge = serial_rig(lag_s=0.01, noise_urad=20.0).bridge
    q = np.full(7, 0.2)
    bridge.move(1, q, 0.05)
    done = bridge.wait_done(1)
    assert done.result == DoneResult.REACHED
    assert np.allclose(done.q_measured, q, atol=1e-3)
    assert not np.array_equal(bridge.measured_joints(), bridge.measured_joints())  # noisy
