"""Joint trajectories and the planned motion of one pick: what a trajectory controller runs.

A :class:`JointTrajectory` has the layout of ``trajectory_msgs/JointTrajectory``: joint names, then
samples of time from start, positions, velocities and accelerations. A :class:`PickMotion` is the
whole pick as timed segments, one or two per phase, planned before anything moves; the grasp and the
release are gripper commands between segments, not trajectories.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np
import numpy.typing as npt

from core.grasp import PickPhase

FloatArray = npt.NDArray[np.float64]

DEFAULT_SPEED_SCALE = 0.5
"""Trajectories are timed for this share of the joint velocity limits (and, squared, of the
acceleration limits) unless told otherwise."""
HARDWARE_SPEED_SCALE = 0.25
"""The default for an arm driven through its own controllers (``--arm ros``): a real arm starts slow."""

SegmentKind = Literal["free", "line"]
"""How a segment was planned: a free motion (sampling planner, any path that keeps clear) or a
straight line of the gripper (approach, lift, place), checked pose by pose."""
SEGMENT_KINDS: tuple[SegmentKind, ...] = get_args(SegmentKind)


class TrajectoryError(ValueError):
    """A trajectory that no controller may run: shapes, non-finite values, time not increasing."""


@dataclass(frozen=True)
class JointTrajectory:
    """Samples of a joint-space motion, time from its start (s), one row per sample.

    Times start at 0 and strictly increase (what ros2_control's trajectory controller demands);
    positions, velocities and accelerations have one column per joint in ``joint_names``.
    """

    joint_names: tuple[str, ...]
    times_s: FloatArray
    positions: FloatArray
    velocities: FloatArray
    accelerations: FloatArray

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        times = np.asarray(self.times_s, dtype=np.float64).reshape(-1)
        if times.size < 1:
            raise TrajectoryError("a trajectory needs at least one sample")
        for name in ("positions", "velocities", "accelerations"):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != (times.size, n):
                raise TrajectoryError(f"{name} must be {times.size} x {n}, got {value.shape}")
            if not np.isfinite(value).all():
                raise TrajectoryError(f"{name} hold non-finite values")
            object.__setattr__(self, name, value)
        if not np.isfinite(times).all() or abs(times[0]) > 1e-9 or np.any(np.diff(times) <= 0.0):
            raise TrajectoryError("times must start at 0 and strictly increase")
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "joint_names", tuple(self.joint_names))

    @staticmethod
    def hold(joint_names: Sequence[str], positions: npt.ArrayLike) -> JointTrajectory:
        """A one-sample trajectory that stays at ``positions``."""
        q = np.asarray(positions, dtype=np.float64).reshape(1, -1)
        zeros = np.zeros_like(q)
        return JointTrajectory(tuple(joint_names), np.zeros(1), q, zeros, zeros)

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1])

    @property
    def start(self) -> FloatArray:
        return self.positions[0].copy()

    @property
    def end(self) -> FloatArray:
        return self.positions[-1].copy()

    def sample(self, t: float) -> tuple[FloatArray, FloatArray]:
        """Position and velocity at time ``t`` (clamped to the trajectory): cubic Hermite between the
        samples, so position and velocity agree with each other as a controller's setpoints must."""
        times = self.times_s
        if t <= 0.0 or times.size == 1:
            return self.positions[0].copy(), (self.velocities[0].copy() if t > 0.0 else np.zeros(len(self.joint_names)))
        if t >= times[-1]:
            return self.positions[-1].copy(), np.zeros(len(self.joint_names))
        k = int(np.searchsorted(times, t, side="right") - 1)
        h = float(times[k + 1] - times[k])
        s = (t - float(times[k])) / h
        q0, q1 = self.positions[k], self.positions[k + 1]
        v0, v1 = self.velocities[k] * h, self.velocities[k + 1] * h
        s2, s3 = s * s, s * s * s
        q = (2 * s3 - 3 * s2 + 1) * q0 + (s3 - 2 * s2 + s) * v0 + (-2 * s3 + 3 * s2) * q1 + (s3 - s2) * v1
        dq = ((6 * s2 - 6 * s) * q0 + (3 * s2 - 4 * s + 1) * v0 + (-6 * s2 + 6 * s) * q1 + (3 * s2 - 2 * s) * v1) / h
        return q, dq

    def to_dict(self) -> dict[str, object]:
        """Plain JSON values, as recordings store a plan."""
        return {
            "joint_names": list(self.joint_names),
            "times_s": self.times_s.tolist(),
            "positions": self.positions.tolist(),
            "velocities": self.velocities.tolist(),
            "accelerations": self.accelerations.tolist(),
        }

    @staticmethod
    def from_dict(data: dict[str, object]) -> JointTrajectory:
        def arr(key: str) -> FloatArray:
            return np.asarray(data[key], dtype=np.float64)

        names = data["joint_names"]
        assert isinstance(names, list)
        n = len(names)
        return JointTrajectory(
            tuple(str(v) for v in names),
            arr("times_s").reshape(-1),
            arr("positions").reshape(-1, n),
            arr("velocities").reshape(-1, n),
            arr("accelerations").reshape(-1, n),
        )


@dataclass(frozen=True)
class MotionSegment:
    """One timed piece of a pick. guarded: the arm stops at the first contact it senses on this
    segment, and the pick goes on from there (the approach's last straight line)."""

    phase: PickPhase
    kind: SegmentKind
    trajectory: JointTrajectory
    guarded: bool = False
    label: str = ""
    """What the segment does, in operator words ("down to the grasp")."""


@dataclass(frozen=True)
class PickMotion:
    """The planned motion of a whole pick, checked and timed before anything moves.

    segments run in order; ``close_after`` is the index of the segment after which the gripper
    closes on the object, ``open_after`` the one after which it releases it. grasp_pose and
    place_pose are the gripper poses (4x4, world) the motion was planned for, the variant of the
    plan's poses that the arm can reach (a parallel gripper may be turned 180 degrees).
    """

    segments: tuple[MotionSegment, ...]
    close_after: int
    open_after: int
    grasp_pose: FloatArray
    place_pose: FloatArray
    speed_scale: float = 1.0
    timings_ms: dict[str, float] = field(default_factory=dict)
    held_width_m: float | None = None
    """The fingers' opening while they hold the object (the grasp's width less the squeeze)."""

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.segments[0].trajectory.joint_names

    @property
    def duration_s(self) -> float:
        return float(sum(s.trajectory.duration_s for s in self.segments))

    def timeline(self, period_s: float = 0.05) -> tuple[FloatArray, FloatArray, list[int]]:
        """The whole motion sampled every ``period_s``: (times from the start, positions, the segment
        index of each sample). What a preview scrubs through."""
        times: list[float] = []
        rows: list[FloatArray] = []
        index: list[int] = []
        offset = 0.0
        for i, segment in enumerate(self.segments):
            traj = segment.trajectory
            n = max(2, int(np.ceil(traj.duration_s / period_s)) + 1)
            for t in np.linspace(0.0, traj.duration_s, n):
                times.append(offset + float(t))
                rows.append(traj.sample(float(t))[0])
                index.append(i)
            offset += traj.duration_s
        return np.asarray(times), np.vstack(rows), index

    def to_dict(self) -> dict[str, object]:
        return {
            "segments": [
                {"phase": s.phase, "kind": s.kind, "guarded": s.guarded, "label": s.label, "trajectory": s.trajectory.to_dict()}
                for s in self.segments
            ],
            "close_after": self.close_after,
            "open_after": self.open_after,
            "grasp_pose": np.asarray(self.grasp_pose).tolist(),
            "place_pose": np.asarray(self.place_pose).tolist(),
            "speed_scale": self.speed_scale,
            "timings_ms": dict(self.timings_ms),
            "held_width_m": self.held_width_m,
        }
