"""Arm model fixtures for the IK tests: kinematics come from the packaged MJCF only."""

from pathlib import Path

import mujoco
import pytest

from ik.kinematics import Kinematics

ARM_XML = Path(__file__).resolve().parents[2] / "models" / "miniarm.xml"


@pytest.fixture(scope="session")
def arm_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(ARM_XML))


@pytest.fixture(scope="session")
def kin(arm_model: mujoco.MjModel) -> Kinematics:
    return Kinematics.from_model(arm_model)
