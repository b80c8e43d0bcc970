"""Hand-made pick motions and checks: what the motion-preview tests feed a session, a recorder or a
preview instead of planning one."""

from __future__ import annotations

import numpy as np

from core.cell import FailureKind
from core.grasp import PickPhase
from core.trajectory import JointTrajectory, MotionSegment, PickMotion
from pipeline.motion import MotionCheck

PANDA_ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
HOME = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
SEGMENT_PHASES: tuple[PickPhase, ...] = ("approach", "approach", "lift", "carry", "place", "retreat")
CLOSE_AFTER = 1
OPEN_AFTER = 4
REFUSAL = "the forearm would hit the tray wall during the carry"


def line(start: np.ndarray, end: np.ndarray, duration_s: float, samples: int = 5) -> JointTrajectory:
    """A straight joint-space line from ``start`` to ``end`` at constant speed (zero at neither end:
    a test trajectory, not a controller's)."""
    times = np.linspace(0.0, duration_s, samples)
    s = (times / duration_s)[:, None]
    positions = start[None, :] + s * (end - start)[None, :]
    velocities = np.broadcast_to((end - start) / duration_s, positions.shape).copy()
    return JointTrajectory(PANDA_ARM_JOINTS, times, positions, velocities, np.zeros_like(positions))


def hand_motion(duration_per_segment_s: float = 0.5) -> PickMotion:
    """A whole pick as six joint-space lines: two for the approach, then lift, carry, place and
    retreat; the gripper closes after segment 1 and opens after segment 4. Each segment moves the
    first joint by 0.1 rad, so every sample's joints tell where in the motion it is."""
    segments = []
    q = HOME.copy()
    for phase in SEGMENT_PHASES:
        nxt = q.copy()
        nxt[0] += 0.1
        segments.append(MotionSegment(phase=phase, kind="line", trajectory=line(q, nxt, duration_per_segment_s),
                                      label=f"test {phase}"))
        q = nxt
    return PickMotion(
        segments=tuple(segments), close_after=CLOSE_AFTER, open_after=OPEN_AFTER,
        grasp_pose=np.eye(4), place_pose=np.eye(4), timings_ms={"plan": 1.0},
    )


def clear_check(motion: PickMotion | None = None) -> MotionCheck:
    motion = motion if motion is not None else hand_motion()
    return MotionCheck(motion, True, f"planned and checked: {motion.duration_s:.1f} s, clear",
                       timings_ms={"plan": 1.0, "check": 2.0, "total": 3.0})


def refused_check(motion: PickMotion | None = None, *, reason: str = REFUSAL,
                  kind: FailureKind = "refused_by_check", phase: PickPhase = "carry") -> MotionCheck:
    return MotionCheck(motion if motion is not None else hand_motion(), False, reason, kind=kind, phase=phase,
                       timings_ms={"total": 3.0})
