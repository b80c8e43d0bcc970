"""A box model of the Franka Panda hand, for collision checks and for drawing grasp glyphs.

Gripper frame (see ``core.geometry``): origin between the finger tips, +Z is the approach
direction (from the palm into the object), +Y is the closing axis, +X = Y x Z runs across the
finger pads. In that frame every box of the model is axis-aligned:

- two fingers, at y = -/+(width/2 + finger_thickness/2), spanning z in
  [tip_offset - finger_depth, tip_offset]: the finger tips stick out ``tip_offset`` beyond the grasp
  frame's origin (pybullet's ``panda_grasptarget``: the finger links' AABBs end past it, so
  fingertips commanded to just above the table press into it);
- the palm (hand body), spanning z in [tip_offset - finger_depth - palm_depth, tip_offset - finger_depth]
  (the hand link's AABB, from pybullet's Panda, sets where it starts behind the grasp frame origin).

The arm beyond the hand (flange, wrist) is not modelled; ``sweep`` extends every box backwards
along -Z to cover the straight approach from the pre-grasp pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from core.geometry import clamp, transform_points

FloatArray = npt.NDArray[np.float64]

#: Names of the boxes returned by :meth:`PandaGripper.finger_boxes`, in order.
BOX_NAMES: tuple[str, ...] = ("left finger", "right finger", "palm")


@dataclass(frozen=True)
class PandaGripper:
    """Dimensions of the Panda hand (metres), rounded from the franka_description meshes.

    max_width: largest finger opening. finger_width: pad size across the pads (gripper X).
    finger_thickness: finger size along the closing axis (Y). finger_depth: pad length from the
    tip toward the palm (Z). tip_offset: how far the fingertips reach past the frame origin (+Z). palm_width / palm_thickness / palm_depth: hand body extent along
    Y / X / Z.
    """

    max_width: float = 0.08
    finger_width: float = 0.02
    finger_thickness: float = 0.012
    finger_depth: float = 0.045
    palm_width: float = 0.20
    palm_thickness: float = 0.06
    palm_depth: float = 0.06
    tip_offset: float = 0.009

    def pad_z_range(self) -> tuple[float, float]:
        """(low, high) z of the finger pads in the gripper frame (high = the fingertips)."""
        return self.tip_offset - self.finger_depth, self.tip_offset

    def clamp_width(self, width: float) -> float:
        return clamp(width, 0.0, self.max_width)

    def local_boxes(self, width: float, sweep: float = 0.0) -> list[tuple[FloatArray, FloatArray]]:
        """(center, extents) of the finger and palm boxes in the gripper frame, in BOX_NAMES order.

        sweep > 0 lengthens each box backwards (-Z) by that distance: the volume swept while
        moving in along the approach axis from ``sweep`` metres back.
        """
        w = self.clamp_width(width)
        fd, ft, fw, tip = self.finger_depth, self.finger_thickness, self.finger_width, self.tip_offset
        y_finger = w / 2.0 + ft / 2.0
        boxes = [
            (np.array([0.0, -y_finger, tip - fd / 2.0]), np.array([fw, ft, fd])),
            (np.array([0.0, y_finger, tip - fd / 2.0]), np.array([fw, ft, fd])),
            (
                np.array([0.0, 0.0, tip - fd - self.palm_depth / 2.0]),
                np.array([self.palm_thickness, self.palm_width, self.palm_depth]),
            ),
        ]
        if sweep > 0.0:
            boxes = [(c - np.array([0.0, 0.0, sweep / 2.0]), e + np.array([0.0, 0.0, sweep])) for c, e in boxes]
        return boxes

    def finger_boxes(
        self, pose: npt.ArrayLike, width: float, sweep: float = 0.0
    ) -> list[tuple[FloatArray, FloatArray, FloatArray]]:
        """World-frame oriented boxes (center (3,), rotation (3,3), full extents (3,)).

        Order: left finger (-Y), right finger (+Y), palm — see ``BOX_NAMES``.
        """
        pose = np.asarray(pose, dtype=np.float64)
        rotation = pose[:3, :3].copy()
        return [
            (transform_points(pose, c)[0], rotation.copy(), e.copy()) for c, e in self.local_boxes(width, sweep)
        ]

    def glyph_lines(self, pose: npt.ArrayLike, width: float) -> FloatArray:
        """(4, 2, 3) world-frame line segments: two fingers, the palm bar, the approach stem."""
        w = self.clamp_width(width) / 2.0
        lo, hi = self.pad_z_range()
        local = np.array(
            [
                [[0.0, -w, hi], [0.0, -w, lo]],
                [[0.0, w, hi], [0.0, w, lo]],
                [[0.0, -w, lo], [0.0, w, lo]],
                [[0.0, 0.0, lo], [0.0, 0.0, lo - self.palm_depth]],
            ]
        )
        return transform_points(pose, local.reshape(-1, 3)).reshape(-1, 2, 3)

    def bounding_radius(self, width: float, sweep: float = 0.0) -> float:
        """Radius around the gripper origin that contains every box (with sweep)."""
        radius = 0.0
        for c, e in self.local_boxes(width, sweep):
            radius = max(radius, float(np.linalg.norm(np.abs(c) + e / 2.0)))
        return radius


def lowest_corner_z(pose: npt.ArrayLike, centres: npt.ArrayLike, halves: npt.ArrayLike) -> FloatArray:
    """World z of the lowest corner of each box (gripper-frame ``centres`` and half extents, both
    (B, 3)) at a 4x4 ``pose`` -> (B,), or at each of (P, 4, 4) poses -> (P, B): a box's centre
    height less its half extents along the world's up."""
    pose = np.asarray(pose, dtype=np.float64)
    up = pose[..., 2, :3]  # the world z of the gripper frame's axes
    centres, halves = np.asarray(centres, dtype=np.float64), np.asarray(halves, dtype=np.float64)
    lowest: FloatArray = up @ centres.T + pose[..., 2, 3:4] - np.abs(up) @ halves.T
    return lowest


def box_corners(center: npt.ArrayLike, rotation: npt.ArrayLike, extents: npt.ArrayLike) -> FloatArray:
    """(8, 3) corners of an oriented box."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    half = np.asarray(extents, dtype=np.float64) / 2.0
    return (signs * half) @ np.asarray(rotation, dtype=np.float64).T + np.asarray(center, dtype=np.float64)
