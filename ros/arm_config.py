"""Which controllers, joints and frames an arm's ROS 2 interfaces use: ``--arm-config FILE`` (YAML).

Every ros2_control arm exposes a ``joint_trajectory_controller`` (FollowJointTrajectory at
``/<arm_controller>/follow_joint_trajectory``), a ``gripper_action_controller`` (GripperCommand at
``/<gripper_controller>/gripper_cmd``) and ``joint_state_broadcaster`` (``/joint_states``); only the
names differ between arms. The defaults are MoveIt's Panda configuration, which ``pick-console
ros-sim`` serves; a file names only what differs, for example::

    arm_controller: fr3_arm_controller
    gripper_controller: fr3_gripper
    joints: [fr3_joint1, fr3_joint2, fr3_joint3, fr3_joint4, fr3_joint5, fr3_joint6, fr3_joint7]
    gripper_joint: fr3_finger_joint1
    base_frame: fr3_link0

Unknown keys are refused (a misspelt key would otherwise be silently ignored).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

PANDA_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))


class ArmConfigError(ValueError):
    """An arm configuration file that cannot be used (the message names the file and the key)."""


@dataclass(frozen=True)
class ArmConfig:
    """The names of an arm's ROS 2 control interfaces, and the limits this console keeps to on it.

    gripper_position_per_opening: GripperCommand's ``position`` per metre of finger opening. The
    Panda's ``panda_finger_joint1`` is one of two mirrored fingers, so its position is half the
    opening (0.5). workspace_lo / workspace_hi: the world box (m) the gripper must stay inside at
    every waypoint of a motion; None: the arm's reach is the only bound.
    """

    arm_controller: str = "panda_arm_controller"
    gripper_controller: str = "panda_hand_controller"
    joints: tuple[str, ...] = PANDA_JOINTS
    gripper_joint: str = "panda_finger_joint1"
    gripper_position_per_opening: float = 0.5
    opening_joints: tuple[str, ...] = ("panda_finger_joint1", "panda_finger_joint2")
    """Joints whose positions add up to the fingers' opening when ``/joint_states`` has them all (each
    Panda finger joint is one finger's travel); otherwise the opening is ``gripper_joint`` over
    ``gripper_position_per_opening``."""
    gripper_max_effort_n: float = 70.0
    world_frame: str = "world"
    base_frame: str = "panda_link0"
    camera_frame: str = "camera_color_optical_frame"
    joint_states_topic: str = "joint_states"
    urdf: str | None = None
    """The arm's URDF file; None: the Panda that ships with pybullet (what ros-sim runs)."""
    goal_timeout_margin_s: float = 5.0
    """How long past a trajectory's own duration the console waits for its result before cancelling it."""
    server_timeout_s: float = 5.0
    """How long the console waits for a controller's action server to answer."""
    workspace_lo: tuple[float, float, float] | None = None
    workspace_hi: tuple[float, float, float] | None = None

    @property
    def trajectory_action(self) -> str:
        return f"{self.arm_controller}/follow_joint_trajectory"

    @property
    def gripper_action(self) -> str:
        return f"{self.gripper_controller}/gripper_cmd"

    def __post_init__(self) -> None:
        if not self.joints or len(set(self.joints)) != len(self.joints):
            raise ArmConfigError(f"joints must be distinct names, got {list(self.joints)}")
        if self.gripper_position_per_opening <= 0:
            raise ArmConfigError("gripper_position_per_opening must be positive")
        if self.goal_timeout_margin_s <= 0 or self.server_timeout_s <= 0:
            raise ArmConfigError("timeouts must be positive")
        if (self.workspace_lo is None) != (self.workspace_hi is None):
            raise ArmConfigError("workspace_lo and workspace_hi go together")
        if self.workspace_lo is not None and self.workspace_hi is not None:
            if len(self.workspace_lo) != 3 or len(self.workspace_hi) != 3:
                raise ArmConfigError("workspace_lo and workspace_hi are [x, y, z] in metres")
            if any(lo >= hi for lo, hi in zip(self.workspace_lo, self.workspace_hi, strict=True)):
                raise ArmConfigError(f"the workspace box is empty: {self.workspace_lo} .. {self.workspace_hi}")

    def with_workspace(self, lo: tuple[float, float, float], hi: tuple[float, float, float]) -> ArmConfig:
        return replace(self, workspace_lo=tuple(lo), workspace_hi=tuple(hi))  # type: ignore[arg-type]


def load_arm_config(path: str | Path | None) -> ArmConfig:
    """The configuration in ``path`` over the defaults (None: the defaults)."""
    if path is None:
        return ArmConfig()
    import yaml

    path = Path(path)
    try:
        data: Any = yaml.safe_load(path.read_text()) or {}
    except OSError as exc:
        raise ArmConfigError(f"cannot read the arm configuration {path}: {exc.strerror or exc}") from exc
    except yaml.YAMLError as exc:
        raise ArmConfigError(f"{path} is not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise ArmConfigError(f"{path} must be a mapping of keys to values")
    known = {f.name: f for f in fields(ArmConfig)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ArmConfigError(f"{path}: unknown key(s) {unknown}; known: {sorted(known)}")
    values: dict[str, Any] = {}
    for key, value in data.items():
        if key in ("joints", "opening_joints", "workspace_lo", "workspace_hi"):
            if value is not None and not isinstance(value, list | tuple):
                raise ArmConfigError(f"{path}: {key} must be a list")
            named = key in ("joints", "opening_joints")
            value = None if value is None else tuple(str(v) if named else float(v) for v in value)
        values[key] = value
    try:
        return ArmConfig(**values)
    except (TypeError, ArmConfigError) as exc:
        raise ArmConfigError(f"{path}: {exc}") from exc
