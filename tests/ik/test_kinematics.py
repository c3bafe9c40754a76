import mujoco
import numpy as np
import pytest

from ik.kinematics import Kinematics


def test_reads_names_limits_speeds_and_home_from_the_model(arm_model, kin):
    assert kin.joint_names == (
        "shoulder_yaw",
        "shoulder_pitch",
        "upper_arm_roll",
        "elbow",
        "forearm_roll",
        "wrist_pitch",
        "pointer_roll",
    )
    np.testing.assert_array_equal(kin.lower, arm_model.jnt_range[:, 0])
    np.testing.assert_array_equal(kin.upper, arm_model.jnt_range[:, 1])
    np.testing.assert_array_equal(kin.home, arm_model.key_qpos[0])
    assert kin.velocity_limit.shape == (7,) and np.all(kin.velocity_limit > 0)
    assert kin.within_limits(kin.home)
    assert kin.tilt_deg(kin.home) < 0.1  # home holds the pointer down


def test_forward_kinematics_agrees_with_mujoco(arm_model, kin):
    data = mujoco.MjData(arm_model)
    rng = np.random.default_rng(7)
    site = mujoco.mj_name2id(arm_model, mujoco.mjtObj.mjOBJ_SITE, "tip")
    for q in [np.zeros(7), kin.home, *(kin.random_q(rng) for _ in range(50))]:
        data.qpos[:] = q
        mujoco.mj_kinematics(arm_model, data)
        pos, rot = kin.fk_pose(q)
        np.testing.assert_allclose(pos, data.site_xpos[site], atol=1e-9)
        np.testing.assert_allclose(rot, data.site_xmat[site].reshape(3, 3), atol=1e-9)
        np.testing.assert_allclose(kin.joint_anchors(q), data.xanchor, atol=1e-9)


def test_model_without_tip_site_or_speeds_is_refused(arm_model):
    with pytest.raises(ValueError, match="no site named 'pointer_end'"):
        Kinematics.from_model(arm_model, tip_site="pointer_end")
    xml = "<mujoco><worldbody><body><joint range='-1 1'/><geom size='.1'/><site name='tip'/>"
    xml += "</body></worldbody></mujoco>"
    with pytest.raises(ValueError, match="velocity_limit"):
        Kinematics.from_model(mujoco.MjModel.from_xml_string(xml))
