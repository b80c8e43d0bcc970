"""The arm configuration file (``--arm-config``): defaults are MoveIt's Panda names, a file names what
differs, and a bad file is refused with the file and key in the message."""

from __future__ import annotations

from pathlib import Path

import pytest

from ros.arm_config import PANDA_JOINTS, ArmConfig, ArmConfigError, load_arm_config


def test_the_defaults_are_moveits_panda_configuration() -> None:
    config = load_arm_config(None)
    assert config.trajectory_action == "panda_arm_controller/follow_joint_trajectory"
    assert config.gripper_action == "panda_hand_controller/gripper_cmd"
    assert config.joints == PANDA_JOINTS and config.gripper_joint == "panda_finger_joint1"


def test_a_file_names_only_what_differs(tmp_path: Path) -> None:
    path = tmp_path / "fr3.yaml"
    path.write_text(
        "arm_controller: fr3_arm_controller\n"
        "joints: [fr3_joint1, fr3_joint2, fr3_joint3, fr3_joint4, fr3_joint5, fr3_joint6, fr3_joint7]\n"
        "workspace_lo: [-0.2, -0.6, 0.0]\nworkspace_hi: [0.9, 0.6, 0.8]\n"
    )
    config = load_arm_config(path)
    assert config.trajectory_action == "fr3_arm_controller/follow_joint_trajectory"
    assert config.gripper_action == "panda_hand_controller/gripper_cmd", "unnamed keys keep their defaults"
    assert config.joints[0] == "fr3_joint1" and config.workspace_hi == (0.9, 0.6, 0.8)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("arm_controler: x\n", "unknown key"),
        ("joints: panda_joint1\n", "must be a list"),
        ("joints: [a, a]\n", "distinct"),
        ("workspace_lo: [0, 0, 0]\n", "go together"),
        ("workspace_lo: [0, 0, 1]\nworkspace_hi: [1, 1, 0.5]\n", "empty"),
        ("[1, 2]\n", "mapping"),
        ("arm_controller: [unclosed\n", "not valid YAML"),
        ("gripper_position_per_opening: 0\n", "positive"),
    ],
)
def test_a_bad_file_is_refused_with_its_name_and_why(tmp_path: Path, text: str, needle: str) -> None:
    path = tmp_path / "arm.yaml"
    path.write_text(text)
    with pytest.raises(ArmConfigError) as error:
        load_arm_config(path)
    assert needle in str(error.value) and str(path) in str(error.value)


def test_a_missing_file_is_refused() -> None:
    with pytest.raises(ArmConfigError, match="cannot read"):
        load_arm_config("/nonexistent/arm.yaml")


def test_a_configuration_checks_itself() -> None:
    with pytest.raises(ArmConfigError):
        ArmConfig(joints=())
