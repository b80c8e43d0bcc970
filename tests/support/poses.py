"""Gripper poses the tests build by hand."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def top_down(x: float, y: float, z: float, yaw: float = 0.0) -> npt.NDArray[np.float64]:
    """A 4x4 gripper pose at (x, y, z) approaching straight down (+Z of the gripper frame = world -Z),
    turned ``yaw`` radians about the vertical."""
    c, s = np.cos(yaw), np.sin(yaw)
    pose = np.eye(4)
    pose[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([1.0, -1.0, -1.0])
    pose[:3, 3] = [x, y, z]
    return pose
