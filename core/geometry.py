"""Frame and rotation conventions, in one place.

Conventions used across the project:

- World frame: +Z up, metres.
- Camera frame: OpenCV (x right, y down, z forward). ``cam_to_world`` is a 4x4 matrix taking
  camera-frame points to world-frame points.
- Quaternions: this project stores them as **xyzw** (pybullet's and Rerun's ``Quaternion(xyzw=)``
  order). viser wants **wxyz**; convert with :func:`xyzw_to_wxyz` at the viser border only.
- Gripper (grasp) frame: origin between the finger tips, +Z is the approach direction (pointing from
  the palm into the object), +Y is the closing axis along which the fingers move.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import overload

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

# OpenGL camera (x right, y up, z backward) -> OpenCV camera (x right, y down, z forward).
GL_TO_CV: FloatArray = np.diag([1.0, -1.0, -1.0, 1.0])


def xyzw_to_wxyz(q: npt.ArrayLike) -> FloatArray:
    q = np.asarray(q, dtype=np.float64)
    return np.array([q[3], q[0], q[1], q[2]])


def wxyz_to_xyzw(q: npt.ArrayLike) -> FloatArray:
    q = np.asarray(q, dtype=np.float64)
    return np.array([q[1], q[2], q[3], q[0]])


def quat_xyzw_to_matrix(q: npt.ArrayLike) -> FloatArray:
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat_xyzw(rotation: npt.ArrayLike) -> FloatArray:
    """Rotation matrix -> unit quaternion (xyzw), numerically stable branch selection."""
    m = np.asarray(rotation, dtype=np.float64)[:3, :3]
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        w = 0.25 * s
        x = (m[2, 1] - m[1, 2]) / s
        y = (m[0, 2] - m[2, 0]) / s
        z = (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        w = (m[2, 1] - m[1, 2]) / s
        x = 0.25 * s
        y = (m[0, 1] + m[1, 0]) / s
        z = (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        w = (m[0, 2] - m[2, 0]) / s
        x = (m[0, 1] + m[1, 0]) / s
        y = 0.25 * s
        z = (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        w = (m[1, 0] - m[0, 1]) / s
        x = (m[0, 2] + m[2, 0]) / s
        y = (m[1, 2] + m[2, 1]) / s
        z = 0.25 * s
    q = np.array([x, y, z, w])
    q /= np.linalg.norm(q)
    return q if q[3] >= 0 else -q


def pose_matrix(position: npt.ArrayLike, rotation: npt.ArrayLike | None = None) -> FloatArray:
    """4x4 homogeneous transform from a position and a 3x3 rotation (identity if None)."""
    t = np.eye(4)
    if rotation is not None:
        t[:3, :3] = np.asarray(rotation, dtype=np.float64)[:3, :3]
    t[:3, 3] = np.asarray(position, dtype=np.float64)
    return t


def pose_from_xyzw(position: npt.ArrayLike, quat_xyzw: npt.ArrayLike) -> FloatArray:
    return pose_matrix(position, quat_xyzw_to_matrix(quat_xyzw))


def pose_to_xyzw(pose: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """4x4 transform -> (position, quaternion xyzw)."""
    pose = np.asarray(pose, dtype=np.float64)
    return pose[:3, 3].copy(), matrix_to_quat_xyzw(pose[:3, :3])


def clamp(value: float | np.floating | npt.NDArray[np.floating], lo: float, hi: float) -> float:
    """``value`` limited to Python-float bounds [lo, hi], bit for bit as ``float(np.clip(value, lo,
    hi))`` (NaN stays NaN; a numpy float32 is clipped to the bounds rounded to float32); for scalars,
    where ``np.clip`` costs far more than the comparison."""
    dtype = getattr(value, "dtype", None)
    if dtype is not None and np.issubdtype(dtype, np.floating):
        return float(min(max(value, dtype.type(lo)), dtype.type(hi)))
    return float(min(max(value, lo), hi))


@overload
def cross3(a: FloatArray | Sequence[float], b: FloatArray | Sequence[float]) -> FloatArray: ...
@overload
def cross3(a: npt.NDArray[np.float32], b: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]: ...
@overload
def cross3(a: npt.ArrayLike, b: npt.ArrayLike) -> npt.NDArray[np.floating]: ...
def cross3(a: npt.ArrayLike, b: npt.ArrayLike) -> npt.NDArray[np.floating]:
    """The cross product of two 3-vectors: ``np.cross``'s arithmetic without its general-shape
    machinery, which costs more than the product itself on the planner's per-candidate path."""
    a_arr, b_arr = np.asarray(a), np.asarray(b)
    dtype = np.result_type(a_arr, b_arr)  # np.cross's: float32 inputs round as float32, bit for bit
    a0, a1, a2 = a_arr.astype(dtype, copy=False).reshape(3)
    b0, b1, b2 = b_arr.astype(dtype, copy=False).reshape(3)
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], dtype=dtype)


def rotation_about_z(angle_rad: float) -> FloatArray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def opengl_view_to_cam_to_world(view_matrix_column_major: npt.ArrayLike) -> FloatArray:
    """pybullet/OpenGL view matrix (16 floats, column-major, world->GL camera) -> OpenCV cam_to_world."""
    world_to_gl = np.asarray(view_matrix_column_major, dtype=np.float64).reshape(4, 4, order="F")
    gl_to_world = np.linalg.inv(world_to_gl)
    return gl_to_world @ GL_TO_CV


def cam_to_world_to_opengl_view(cam_to_world: npt.ArrayLike) -> list[float]:
    """OpenCV ``cam_to_world`` -> the pybullet/OpenGL view matrix (16 floats, column-major, world->GL
    camera): the inverse of :func:`opengl_view_to_cam_to_world`."""
    gl_to_world = np.asarray(cam_to_world, dtype=np.float64) @ GL_TO_CV
    return [float(v) for v in np.linalg.inv(gl_to_world).reshape(-1, order="F")]


def opengl_projection_from_intrinsics(
    width: int, height: int, fx: float, fy: float, cx: float, cy: float, near: float, far: float
) -> list[float]:
    """Pinhole intrinsics (OpenCV: pixel centres at integer coordinates) -> an OpenGL projection matrix
    (16 floats, column-major) for a ``width`` x ``height`` image, clipping at ``near`` and ``far`` (m).

    The exact inverse of ``sim.camera.intrinsics_from_projection``, so a renderer given this matrix
    draws a point where the pinhole model puts it, principal point off the centre included.
    """
    if not (width > 0 and height > 0 and fx > 0.0 and fy > 0.0 and 0.0 < near < far):
        raise ValueError(f"bad camera: {width}x{height}, fx {fx}, fy {fy}, near {near}, far {far}")
    proj = np.zeros((4, 4), dtype=np.float64)
    proj[0, 0] = 2.0 * fx / width
    proj[1, 1] = 2.0 * fy / height
    proj[0, 2] = 1.0 - 2.0 * (cx + 0.5) / width
    proj[1, 2] = 2.0 * (cy + 0.5) / height - 1.0
    proj[2, 2] = -(far + near) / (far - near)
    proj[2, 3] = -2.0 * far * near / (far - near)
    proj[3, 2] = -1.0
    return [float(v) for v in proj.reshape(-1, order="F")]


def transform_points(transform: npt.ArrayLike, points: npt.ArrayLike) -> FloatArray:
    transform = np.asarray(transform, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return points @ transform[:3, :3].T + transform[:3, 3]
