"""Message layouts and the shared limit/velocity rules."""

from __future__ import annotations

import numpy as np
import pytest

from hw_bridge import messages as m
from hw_bridge.bridge import AckStatus, ArmConfig, arm_config_from_kinematics, move_ack, plan_move


def _sample(layout: m.Layout) -> tuple:
    fields = layout.cls._fields
    n = 7
    count = len(layout.fmt)
    values = [n if i == count - 1 and layout.cols else (i * 37) % 200 + 1 for i in range(count)]
    if layout.cols:
        shape = (n, layout.cols) if layout.cols > 1 else (n,)
        values.append(np.arange(np.prod(shape), dtype=np.int32).reshape(shape) - 3)
    assert len(values) == len(fields)
    return tuple(values)


@pytest.mark.parametrize(
    "layout", [*m.REQUESTS.values(), *m.REPLIES.values(), *m.UNSOLICITED.values()]
)
def test_every_layout_round_trips_and_rejects_bad_lengths(layout: m.Layout) -> None:
    msg = _sample(layout)
    payload = layout.pack(msg)
    back = layout.unpack(payload)
    for a, b in zip(msg, back, strict=True):
        assert np.array_equal(a, b)
    with pytest.raises(m.MessageError):
        layout.unpack(payload + b"\x00")
    if payload:
        with pytest.raises(m.MessageError):
            layout.unpack(payload[:-1])


def test_schema_hash_depends_on_every_layout() -> None:
    before = m._schema_text()
    layout = m.REPLIES[m.MsgType.PING]
    layout.fmt = "BI"
    try:
        assert m._schema_text() != before
    finally:
        layout.fmt = "BQ"


def test_urad_round_trip_and_range() -> None:
    q = np.array([0.1234567, -2.5, 3.14159265])
    assert np.array_equal(m.to_urad(m.from_urad(m.to_urad(q))), m.to_urad(q))
    with pytest.raises(ValueError):
        m.to_urad(np.array([np.nan]))


def _cfg() -> ArmConfig:
    return ArmConfig(("a", "b"), [-1.0, -1.0], [1.0, 1.0], [2.0, 4.0], [0.0, 0.0])


def test_limits_reject_by_default_and_clamp_on_request() -> None:
    cfg = _cfg()
    q0 = m.to_urad([0.0, 0.0])
    plan = plan_move(cfg, q0, m.to_urad([1.2, 0.0]), 2000)
    assert plan.result == m.Result.REJECTED_LIMIT and "a target 1.200000" in plan.reason
    plan = plan_move(cfg, q0, m.to_urad([1.2, 0.0]), 2000, clamp=True)
    assert plan.accepted and plan.adjust == m.Adjust.CLAMPED
    assert list(plan.q_urad) == [1_000_000, 0]
    assert plan_move(cfg, q0, m.to_urad([1.0, -1.0]), 2000).accepted  # limits are inclusive


def test_velocity_stretching_is_reported_and_rounded_up() -> None:
    cfg = _cfg()
    plan = plan_move(cfg, m.to_urad([0.0, 0.0]), m.to_urad([0.5, 0.5]), 100)
    # joint a needs 1.875 * 0.5 / 2.0 = 0.46875 s -> 469 ms
    assert plan.accepted and plan.adjust == m.Adjust.STRETCHED and plan.duration_ms == 469
    ack = move_ack(3, plan.result, plan.adjust, plan.q_urad, plan.duration_ms)
    assert ack.status == AckStatus.STRETCHED and ack.stretched and ack.duration == 0.469
    slow = plan_move(cfg, m.to_urad([0.0, 0.0]), m.to_urad([0.5, 0.5]), 1000)
    assert slow.adjust == m.Adjust.NONE and slow.duration_ms == 1000


def test_model_config_comes_from_the_mjcf() -> None:
    from ik.kinematics import Kinematics
    from minarm_mj.assets import ARM_XML

    kin = Kinematics.from_xml(ARM_XML)
    cfg = arm_config_from_kinematics(kin)
    assert cfg.joint_names == kin.joint_names and cfg.n == 7
    assert np.array_equal(cfg.wire[:, 0], m.to_urad(kin.lower))
    assert np.array_equal(cfg.wire[:, 2], m.to_urad(kin.velocity_limit))
    assert cfg.limits_hash == arm_config_from_kinematics(kin).limits_hash
