"""How ``ros-sim``'s trajectory controller reads a FollowJointTrajectory goal (``ros.controllers``): the
rules of joint_trajectory_controller, checked on goals built here, with no graph."""

from __future__ import annotations

import numpy as np
import pytest

from ros.testing import require_or_skip

require_or_skip()

from builtin_interfaces.msg import Duration  # noqa: E402
from control_msgs.action import FollowJointTrajectory  # noqa: E402
from control_msgs.msg import JointTolerance  # noqa: E402
from trajectory_msgs.msg import JointTrajectoryPoint  # noqa: E402

from ros.controllers import GoalError, duration_msg, duration_s, tolerances, trajectory_from_goal  # noqa: E402

JOINTS = ("a", "b", "c")
LOWER, UPPER = np.full(3, -1.0), np.full(3, 1.0)
HERE = np.array([0.1, 0.2, 0.3])
Codes = FollowJointTrajectory.Result


def goal(points: list[tuple[float, list[float]]], names: tuple[str, ...] = JOINTS, velocities: bool = False) -> object:
    g = FollowJointTrajectory.Goal()
    g.trajectory.joint_names = list(names)
    g.trajectory.points = [
        JointTrajectoryPoint(positions=q, velocities=[0.0] * len(q) if velocities else [], time_from_start=duration_msg(t))
        for t, q in points
    ]
    return g


def test_a_first_point_after_time_zero_starts_from_where_the_arm_is() -> None:
    trajectory = trajectory_from_goal(goal([(1.0, [0.5, 0.5, 0.5]), (2.0, [0.6, 0.6, 0.6])]), JOINTS, HERE, LOWER, UPPER)
    assert trajectory.times_s.tolist() == [0.0, 1.0, 2.0]
    assert np.allclose(trajectory.start, HERE) and np.allclose(trajectory.end, 0.6)
    assert np.all(trajectory.velocities[1] > 0), "positions only: the middle point is passed through, not stopped at"
    assert np.allclose(trajectory.velocities[[0, -1]], 0.0)


def test_the_goals_joint_order_is_mapped_to_the_controllers() -> None:
    trajectory = trajectory_from_goal(goal([(1.0, [0.3, 0.2, 0.1])], names=("c", "b", "a")), JOINTS, HERE, LOWER, UPPER)
    assert np.allclose(trajectory.end, [0.1, 0.2, 0.3])


@pytest.mark.parametrize(
    ("g", "code", "needle"),
    [
        (goal([(1.0, [0.0, 0.0, 0.0])], names=("a", "b", "x")), Codes.INVALID_JOINTS, "joints"),
        (goal([(1.0, [0.0, 0.0])], names=("a", "b")), Codes.INVALID_JOINTS, "joints"),
        (goal([]), Codes.INVALID_GOAL, "no points"),
        (goal([(1.0, [0.0, 0.0, 0.0]), (1.0, [0.1, 0.1, 0.1])]), Codes.INVALID_GOAL, "increase"),
        (goal([(0.0, [0.9, 0.9, 0.9]), (1.0, [0.1, 0.1, 0.1])]), Codes.INVALID_GOAL, "where the arm is"),
        (goal([(1.0, [0.0, 1.5, 0.0])]), Codes.INVALID_GOAL, "limits"),
    ],
)
def test_an_invalid_goal_is_refused_with_the_standard_code(g: object, code: int, needle: str) -> None:
    with pytest.raises(GoalError) as error:
        trajectory_from_goal(g, JOINTS, HERE, LOWER, UPPER)
    assert error.value.code == code and needle in str(error.value)


def test_a_first_point_at_zero_where_the_arm_is_is_kept() -> None:
    trajectory = trajectory_from_goal(goal([(0.0, HERE.tolist()), (1.0, [0.0, 0.0, 0.0])], velocities=True),
                                      JOINTS, HERE, LOWER, UPPER)
    assert trajectory.times_s.tolist() == [0.0, 1.0]


def test_tolerances_read_as_joint_trajectory_controller_reads_them() -> None:
    entries = [JointTolerance(name="a", position=0.05), JointTolerance(name="b", position=-1.0),
               JointTolerance(name="z", position=0.01)]
    assert tolerances(entries, JOINTS, 0.02).tolist() == [0.05, np.inf, 0.02]


def test_durations_round_trip_without_a_nanosecond_overflow() -> None:
    assert duration_s(duration_msg(1.9999999999)) == pytest.approx(2.0)
    d = duration_msg(2.5)
    assert (d.sec, d.nanosec) == (2, 500_000_000) and isinstance(d, Duration)
