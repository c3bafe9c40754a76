"""The Bridge contract, asserted only through the Bridge interface so that every
implementation runs the same suite (SerialBridge + emulator over a real pty here)."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import pytest

from hw_bridge.bridge import AckStatus, Bridge
from hw_bridge.messages import DoneResult, EventKind, Fault
from tests.hw_bridge.conftest import collect_events, make_config

BridgeFactory = Callable[..., Bridge]


@pytest.fixture(params=["serial"])
def open_bridge(request: pytest.FixtureRequest, make_emulator, make_bridge) -> BridgeFactory:
    def factory(heartbeat: float | None = 0.1, **emu_kwargs: object) -> Bridge:
        emu = make_emulator(**emu_kwargs)
        return make_bridge(emu, heartbeat=heartbeat)

    return factory


def test_connect_reports_device_and_model_limits(open_bridge: BridgeFactory) -> None:
    bridge = open_bridge()
    assert isinstance(bridge, Bridge)
    assert bridge.config.limits_hash == make_config().limits_hash
    st = bridge.status()
    assert st.faults == Fault.NONE and st.last_target == 0
    assert np.allclose(bridge.measured_joints(), make_config().home)


def test_move_reaches_absolute_target(open_bridge: BridgeFactory) -> None:
    bridge = open_bridge()
    q = np.linspace(-0.3, 0.3, 7)
    ack = bridge.move(1, q, 0.05)
    assert ack.status == AckStatus.OK and ack.accepted and ack.duration == 0.05
    done = bridge.wait_done(1)
    assert done.result == DoneResult.REACHED and done.target_id == 1
    assert np.allclose(done.q_measured, q, atol=1e-6)
    st = bridge.status()
    assert (st.last_target, st.done_target) == (1, 1)


def test_out_of_limit_rejected_or_clamped(open_bridge: BridgeFactory) -> None:
    bridge = open_bridge()
    q = np.zeros(7)
    q[3] = 2.5  # upper limit 2.0
    ack = bridge.move(1, q, 0.05)
    assert ack.status == AckStatus.REJECTED_LIMIT and not ack.accepted
    assert bridge.status().last_target == 0
    ack = bridge.move(2, q, 0.05, clamp=True)
    assert ack.status == AckStatus.CLAMPED and ack.clamped and ack.q_exec[3] == 2.0
    assert bridge.wait_done(2).result == DoneResult.REACHED


def test_too_fast_is_stretched_and_reported(open_bridge: BridgeFactory) -> None:
    bridge = open_bridge()
    q = np.full(7, 1.0)  # 1.875 * 1 rad / 100 rad/s = 18.75 ms -> 19 ms
    ack = bridge.move(1, q, 0.005)
    assert ack.status == AckStatus.STRETCHED and ack.duration == 0.019
    assert bridge.wait_done(1).result == DoneResult.REACHED


def test_old_target_id_is_duplicate_and_not_executed(open_bridge: BridgeFactory) -> None:
    bridge = open_bridge()
    bridge.move(5, np.full(7, 0.1), 0.01)
    bridge.wait_done(5)
    ack = bridge.move(5, np.full(7, -0.1), 0.01)
    assert ack.status == AckStatus.DUPLICATE
    ack = bridge.move(3, np.full(7, -0.1), 0.01)
    assert ack.status == AckStatus.DUPLICATE
    assert np.allclose(bridge.measured_joints(), 0.1)


def test_estop_during_move_aborts_and_latches(open_bridge: BridgeFactory) -> None:
    bridge = open_bridge()
    bridge.move(1, np.full(7, 0.5), 0.4)
    time.sleep(0.1)
    bridge.estop()
    done = bridge.wait_done(1)
    assert done.result == DoneResult.ABORTED
    assert not np.allclose(done.q_measured, 0.5)  # held where it was
    assert bridge.status().faults & Fault.ESTOP
    assert bridge.move(2, np.zeros(7), 0.05).status == AckStatus.ESTOPPED
    bridge.clear_estop()
    assert bridge.move(3, np.zeros(7), 0.05).accepted
    assert bridge.wait_done(3).result == DoneResult.REACHED


def test_stop_aborts_without_latch(open_bridge: BridgeFactory) -> None:
    bridge = open_bridge()
    bridge.move(1, np.full(7, 0.5), 0.4)
    time.sleep(0.05)
    bridge.stop()
    assert bridge.wait_done(1).result == DoneResult.ABORTED
    assert bridge.status().faults == Fault.NONE
    assert bridge.move(2, np.zeros(7), 0.05).accepted


def test_touch_events_exactly_once(open_bridge: BridgeFactory) -> None:
    bridge = open_bridge()
    down = np.zeros(7)
    down[1] = 1.2  # the test arm's tip reaches the board past 1 rad
    bridge.move(1, down, 0.05)
    bridge.wait_done(1)
    bridge.move(2, np.zeros(7), 0.05)
    bridge.wait_done(2)
    kinds = [e.kind for e in collect_events(bridge, 2)]
    assert kinds == [EventKind.TOUCH_DOWN, EventKind.TOUCH_UP]
    assert bridge.events() == []


def test_watchdog_expiry_holds_and_latches(open_bridge: BridgeFactory) -> None:
    bridge = open_bridge(heartbeat=None)
    bridge.move(1, np.full(7, 0.5), 2.0)
    time.sleep(0.8)  # > 500 ms without a frame from the host
    done = bridge.wait_done(1)
    assert done.result == DoneResult.ABORTED
    assert bridge.status().faults & Fault.WATCHDOG
    assert EventKind.WATCHDOG in [e.kind for e in bridge.events()]
    assert bridge.move(2, np.zeros(7), 0.05).status == AckStatus.FAULTED
    bridge.clear_fault()
    assert bridge.move(3, np.zeros(7), 0.05).accepted


def test_heartbeat_keeps_an_idle_session_alive(open_bridge: BridgeFactory) -> None:
    bridge = open_bridge()
    time.sleep(0.8)
    assert bridge.status().faults == Fault.NONE


def test_measured_joints_with_lag_and_noise(open_bridge: BridgeFactory) -> None:
    bridge = open_bridge(lag_s=0.01, noise_urad=20.0)
    q = np.full(7, 0.2)
    bridge.move(1, q, 0.05)
    done = bridge.wait_done(1)
    assert done.result == DoneResult.REACHED
    assert np.allclose(done.q_measured, q, atol=1e-3)
    assert not np.array_equal(bridge.measured_joints(), bridge.measured_joints())  # noisy
