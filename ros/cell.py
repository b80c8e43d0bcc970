"""A work cell that is another process: ``pick-console --camera ros --arm ros``.

:class:`RosCell` is :class:`pipeline.ComposedCell` over three ROS 2 faces on one node of its own:
the camera from the camera topics (:class:`ros.camera_cell.RosCameraStream`, the camera's pose from
``camera/pose`` or ``/tf``), the layout from ``cell/fixtures`` (:class:`ros.detect_node.TopicFixtures`)
and the arm through its controllers (:class:`ros.arm_client.RosArm`). Picks are judged from the
sensors (``pipeline.sensed``): nothing here can see the objects' true state.

Safety rules, because the arm may be real:

- every waypoint of a motion keeps the gripper inside the workspace box (the configuration's, else
  the layout's table and tray grown by :data:`WORKSPACE_MARGIN_M`, up to :data:`WORKSPACE_HEIGHT_M`
  above the table); a motion that leaves it is refused before the arm moves;
- a pick is not started while the arm or the camera is gone (:meth:`RosCell.status` says which), and
  a cell that vanishes mid-pick ends it with the arm's own timeouts (``ros.arm_client``);
- Stop cancels the arm's goals (``stop`` set, or :meth:`RosCell.stop_motion`).
"""

from __future__ import annotations

import threading
from dataclasses import replace
from typing import Any

import numpy as np
import numpy.typing as npt
import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from visualization_msgs.msg import MarkerArray

from core.arm import ArmDescription
from core.cell import CellStatus, LiftPlanner, PhaseCallback, PickOutcome, PickTarget, StepCallback
from core.grasp import PickPlan
from core.trajectory import PickMotion
from pipeline.sensed import ComposedCell
from ros.arm_client import ArmUnavailable, RosArm
from ros.arm_config import ArmConfig
from ros.camera_cell import CameraStreamError, RosCameraStream
from ros.detect_node import TopicFixtures
from ros.names import FIXTURES_TOPIC
from ros.sync import LATCHED_QOS

FloatArray = npt.NDArray[np.float64]

WORKSPACE_MARGIN_M = 0.10
WORKSPACE_HEIGHT_M = 0.80
STALE_FRAME_S = 3.0
"""A camera whose latest frame is older than this counts as gone."""

__all__ = ["ArmUnavailable", "CameraStreamError", "CellStatus", "RosCell", "arm_description"]


def arm_description(config: ArmConfig) -> ArmDescription:
    """The arm as motion planning needs it: the Panda's description with the configuration's URDF
    and joint names (the base pose then comes from ``/tf_static``)."""
    from pathlib import Path

    from sim.robot import panda_description

    description = panda_description()
    urdf = Path(config.urdf) if config.urdf else description.urdf
    return replace(description, urdf=urdf, joint_names=tuple(config.joints))


class RosCell(ComposedCell):
    """The cell on the ROS 2 graph (see the module docstring). ``wait_s``: how long the constructor
    waits for the arm, a frame and the layout; :class:`ArmUnavailable` / :class:`CameraStreamError`
    when they do not come."""

    def __init__(
        self,
        config: ArmConfig | None = None,
        *,
        wait_s: float = 15.0,
        node_name: str = "pick_console_cell",
        namespace: str = "",
        camera_timeout_s: float = 10.0,
    ) -> None:
        self.arm_config = config or ArmConfig()
        self._context = Context()
        rclpy.init(context=self._context, signal_handler_options=SignalHandlerOptions.NO)
        try:
            self._node = rclpy.create_node(node_name, namespace=namespace or None, context=self._context)
            self.log = self._node.get_logger()
            stream = RosCameraStream(self._node, timeout_s=camera_timeout_s)
            layout = TopicFixtures()
            self._node.create_subscription(MarkerArray, FIXTURES_TOPIC, layout.update, LATCHED_QOS)
            arm = RosArm(self._node, self.arm_config, arm_description(self.arm_config))
            # One thread, rclpy's plain executor: its multi-threaded one falls behind a 50 Hz joint-state
            # stream, and nothing here waits inside a callback.
            self._executor = SingleThreadedExecutor(context=self._context)
            self._executor.add_node(self._node)
        except BaseException:
            self._context.try_shutdown()
            raise
        super().__init__(stream, layout, arm)
        self.stream, self.topic_layout, self.ros_arm = stream, layout, arm
        self._robot: Any = None
        self._robot_lock = threading.Lock()
        self._thread = threading.Thread(target=self._spin, name="ros-cell", daemon=True)
        self._thread.start()
        try:
            arm.wait_until_available(wait_s)
            if not layout.updated.wait(wait_s):
                raise CameraStreamError(f"no cell layout on /{FIXTURES_TOPIC} within {wait_s:.0f} s")
            self.capture()
        except BaseException:
            self.close()
            raise

    def _spin(self) -> None:
        try:
            while self._context.ok():
                self._executor.spin_once(timeout_sec=0.1)
        except ExternalShutdownException:
            pass
        except Exception as exc:  # keep the console alive; status() and capture() report the cell as gone
            self.stream.fail(f"ROS executor stopped: {type(exc).__name__}: {exc}")

    # ------------------------------------------------------------------ health
    def status(self) -> CellStatus:
        """Whether the arm and the camera answer now."""
        ok, why = self.ros_arm.available()
        if not ok:
            return CellStatus(False, f"the arm is gone: {why}")
        age = self.stream.frame_age_s()
        if age > STALE_FRAME_S:
            return CellStatus(False, "the camera is gone: " + ("no frame yet" if age == float("inf") else f"last frame {age:.0f} s ago"))
        return CellStatus(True)

    # ------------------------------------------------------------------ safety
    def workspace(self) -> tuple[FloatArray, FloatArray]:
        """The box (lo, hi) the gripper must stay inside (see the module docstring)."""
        cfg = self.arm_config
        if cfg.workspace_lo is not None and cfg.workspace_hi is not None:
            return np.asarray(cfg.workspace_lo, dtype=np.float64), np.asarray(cfg.workspace_hi, dtype=np.float64)
        fixtures = self.fixtures()
        if not fixtures:
            raise ArmUnavailable("the cell's layout has no table or tray yet: cannot bound the workspace")
        lo = np.min([f.lo for f in fixtures], axis=0) - WORKSPACE_MARGIN_M
        hi = np.max([f.hi for f in fixtures], axis=0) + WORKSPACE_MARGIN_M
        table = self.table_height
        if np.isfinite(table):
            lo[2], hi[2] = table - 0.01, table + WORKSPACE_HEIGHT_M
        return lo, hi

    def workspace_violation(self, motion: PickMotion) -> str | None:
        """The first waypoint of ``motion`` whose gripper leaves :meth:`workspace`, in words; None when none does."""
        from manipulation.motion import RobotModel

        lo, hi = self.workspace()
        with self._robot_lock:  # Pinocchio's data is scratch space: one question at a time
            if self._robot is None:
                self._robot = RobotModel(self.describe_arm())
            return self._first_outside(self._robot, motion, lo, hi)

    @staticmethod
    def _first_outside(robot: Any, motion: PickMotion, lo: FloatArray, hi: FloatArray) -> str | None:
        for segment in motion.segments:
            trajectory = segment.trajectory
            for t, q in zip(trajectory.times_s, trajectory.positions, strict=True):
                xyz = robot.gripper_pose(q)[:3, 3]
                if np.any(xyz < lo) or np.any(xyz > hi):
                    return (f"the {segment.phase} would take the gripper to {np.round(xyz, 3).tolist()} at {t:.2f} s, "
                            f"outside the workspace box {np.round(lo, 3).tolist()} .. {np.round(hi, 3).tolist()}")
        return None

    # ------------------------------------------------------------------ arm
    def execute(
        self,
        plan: PickPlan,
        target: PickTarget,
        motion: PickMotion,
        *,
        on_step: StepCallback | None = None,
        on_phase: PhaseCallback | None = None,
        stop: threading.Event | None = None,
        lift_from: LiftPlanner | None = None,
    ) -> PickOutcome:
        """Refuse a motion that leaves the workspace or a cell that is gone; then run it (sensors judge)."""
        outside = self.workspace_violation(motion)
        if outside is not None:
            return PickOutcome(success=False, grasped=False, held_after_carry=False, in_tray=False,
                               failed_phase="approach", reason=outside, failure="refused_by_check",
                               target_label=target.label)
        status = self.status()
        if not status.ok:
            raise ArmUnavailable(status.reason)
        return super().execute(plan, target, motion, on_step=on_step, on_phase=on_phase, stop=stop, lift_from=lift_from)

    def stop_motion(self) -> None:
        self.ros_arm.stop_motion()

    def close(self) -> None:
        """Stop the ROS side (idempotent)."""
        if self._context.ok():
            self._context.try_shutdown()
        thread = getattr(self, "_thread", None)
        if thread is not None:
            thread.join(timeout=5.0)
        try:
            self._executor.shutdown(timeout_sec=1.0)
            self._node.destroy_node()
        except Exception:  # already torn down with the context
            pass
