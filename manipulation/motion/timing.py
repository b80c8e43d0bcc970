"""Time parameterisation: a joint path becomes a trajectory within the arm's limits.

TOPP-RA finds the fastest timing along the path (a spline through the waypoints) under per-joint
velocity limits (the URDF's) and acceleration limits (the maker's specification, a URDF has none),
both scaled by the speed scale. A straight line of the gripper may also be capped in Cartesian speed:
near objects the hand moves slowly whatever the joints could do, so a guarded stop or a grip on a
light object is not jolted. The capped trajectory is the same timing stretched uniformly, which keeps
every limit.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt
import toppra
import toppra.algorithm as toppra_algorithm
import toppra.constraint as toppra_constraint

from core.trajectory import JointTrajectory
from manipulation.motion.planner import densify

FloatArray = npt.NDArray[np.float64]

SAMPLE_PERIOD_S = 0.01
"""Trajectories are sampled this often: a controller interpolates between samples."""
MIN_SEGMENT_S = 0.2
"""No motion is timed shorter than this (a tiny move still eases in and out)."""


class TimingError(RuntimeError):
    """TOPP-RA found no timing for a path (it should for any path within the limits)."""


DENSIFY_STEP_RAD = 0.05


def _dedupe(waypoints: FloatArray) -> FloatArray:
    keep = [0]
    for i in range(1, len(waypoints)):
        if np.max(np.abs(waypoints[i] - waypoints[keep[-1]])) > 1e-6:
            keep.append(i)
    return waypoints[keep]


def _stretch(times: FloatArray, positions: FloatArray, velocities: FloatArray, accelerations: FloatArray, k: float):
    return times * k, positions, velocities / k, accelerations / (k * k)


def time_path(
    joint_names: Sequence[str],
    waypoints: npt.ArrayLike,
    max_velocity: npt.ArrayLike,
    max_acceleration: npt.ArrayLike,
    *,
    speed_scale: float = 1.0,
    max_cartesian_speed: float | None = None,
    gripper_position: Callable[[FloatArray], FloatArray] | None = None,
    position_limits: tuple[npt.ArrayLike, npt.ArrayLike] | None = None,
    max_cartesian_acceleration: float | None = None,
) -> JointTrajectory:
    """A trajectory through ``waypoints`` (rows of joint positions), at rest at both ends.

    speed_scale in (0, 1] scales the velocity limits and (squared) the acceleration limits.
    max_cartesian_speed (m/s) and max_cartesian_acceleration (m/s^2), with ``gripper_position``
    (joints -> gripper position), cap the gripper's speed and acceleration along the path: what
    keeps a held object in the fingers. position_limits (lower, upper): a cubic spline through sparse,
    unevenly spaced waypoints can bulge past them, and past a joint limit a waypoint sits near; when
    it does, the path is timed again through the polyline's dense samples, which it then follows.
    """
    path = np.asarray(waypoints, dtype=np.float64)
    trajectory = _time_once(joint_names, path, max_velocity, max_acceleration, speed_scale, max_cartesian_speed,
                            gripper_position, max_cartesian_acceleration)
    if position_limits is None:
        return trajectory
    lower, upper = (np.asarray(v, dtype=np.float64) for v in position_limits)
    if np.all(trajectory.positions >= lower) and np.all(trajectory.positions <= upper):
        return trajectory
    dense = densify(_dedupe(path), DENSIFY_STEP_RAD)
    return _time_once(joint_names, dense, max_velocity, max_acceleration, speed_scale, max_cartesian_speed,
                      gripper_position, max_cartesian_acceleration)


def _time_once(
    joint_names: Sequence[str],
    waypoints: FloatArray,
    max_velocity: npt.ArrayLike,
    max_acceleration: npt.ArrayLike,
    speed_scale: float,
    max_cartesian_speed: float | None,
    gripper_position: Callable[[FloatArray], FloatArray] | None,
    max_cartesian_acceleration: float | None = None,
) -> JointTrajectory:
    if not 0.0 < speed_scale <= 1.0:
        raise ValueError(f"speed scale must be in (0, 1], got {speed_scale}")
    path_q = _dedupe(np.asarray(waypoints, dtype=np.float64))
    names = tuple(joint_names)
    if len(path_q) == 1:
        return JointTrajectory.hold(names, path_q[0])
    vmax = np.asarray(max_velocity, dtype=np.float64) * speed_scale
    amax = np.asarray(max_acceleration, dtype=np.float64) * speed_scale * speed_scale
    lengths = np.linalg.norm(np.diff(path_q, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(lengths)])
    s /= s[-1]
    # Two waypoints make a straight joint line: a spline through just two would still be a line.
    path = toppra.SplineInterpolator(s, path_q, bc_type="clamped")
    constraints = [
        toppra_constraint.JointVelocityConstraint(np.column_stack([-vmax, vmax])),
        toppra_constraint.JointAccelerationConstraint(np.column_stack([-amax, amax])),
    ]
    gridpoints = np.linspace(0.0, 1.0, int(np.clip(8 * len(path_q), 50, 400)))
    instance = toppra_algorithm.TOPPRA(constraints, path, gridpoints=gridpoints, parametrizer="ParametrizeSpline")
    result = instance.compute_trajectory(0.0, 0.0)
    if result is None:
        raise TimingError("TOPP-RA found no timing within the joint limits for this path")
    duration = float(result.duration)  # pyright: ignore[reportAttributeAccessIssue]
    n = max(2, int(np.ceil(duration / SAMPLE_PERIOD_S)) + 1)
    times = np.linspace(0.0, duration, n)
    positions = np.asarray(result(times), dtype=np.float64)
    velocities = np.asarray(result(times, 1), dtype=np.float64)
    accelerations = np.asarray(result(times, 2), dtype=np.float64)
    positions[0], positions[-1] = path_q[0], path_q[-1]
    velocities[0] = velocities[-1] = 0.0
    # TOPP-RA holds the limits at its grid points; between them the spline may overshoot a little.
    # Stretching time by k divides velocities by k and accelerations by k squared.
    with np.errstate(divide="ignore", invalid="ignore"):
        over_v = float(np.max(np.abs(velocities) / vmax))
        over_a = float(np.max(np.abs(accelerations) / amax))
    k = max(1.0, over_v, float(np.sqrt(over_a)))
    if duration < MIN_SEGMENT_S:
        k = max(k, MIN_SEGMENT_S / max(duration, 1e-6))
    if gripper_position is not None and (max_cartesian_speed is not None or max_cartesian_acceleration is not None):
        xyz = np.array([gripper_position(q) for q in positions])
        dt = np.diff(times)
        velocity = np.diff(xyz, axis=0) / dt[:, None]
        if max_cartesian_speed is not None and len(velocity):
            k = max(k, float(np.linalg.norm(velocity, axis=1).max()) / max_cartesian_speed)
        if max_cartesian_acceleration is not None and len(velocity) > 1:
            accel = np.diff(velocity, axis=0) / ((dt[1:] + dt[:-1]) / 2.0)[:, None]
            k = max(k, float(np.sqrt(np.linalg.norm(accel, axis=1).max() / max_cartesian_acceleration)))
    if k > 1.0:
        times, positions, velocities, accelerations = _stretch(times, positions, velocities, accelerations, k)
    return JointTrajectory(names, times, positions, velocities, accelerations)
