"""The simulated Franka Panda: a joint trajectory controller, the gripper, IK and reachability.

Joint layout of ``franka_panda/panda.urdf`` in pybullet_data: revolute arm joints 0-6, fixed
joints 7 and 8 (flange, hand), prismatic finger joints 9 and 10 (0..0.04 m each, so 8 cm max
opening), fixed joint 11 whose child link ``panda_grasptarget`` is the gripper frame of
``core.geometry``: origin between the finger tips, +Z approach, +Y closing axis.

Every pybullet call names the physics client this arm was given; nothing here is global.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pybullet as p

from core.arm import ArmDescription
from core.geometry import pose_from_xyzw, pose_to_xyzw
from core.trajectory import JointTrajectory

FloatArray = npt.NDArray[np.float64]

ARM_JOINTS: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6)
FINGER_JOINTS: tuple[int, int] = (9, 10)
EE_LINK = 11
HOME_CONFIGURATION: tuple[float, ...] = (0.0, -0.6, 0.0, -2.3, 0.0, 1.7, 0.785)
MAX_FINGER_WIDTH_M = 0.08
PANDA_MAX_ACCELERATION: tuple[float, ...] = (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0)
"""Joint acceleration limits (rad/s^2) from Franka's FCI specification for the Panda; its URDF has none."""
GRIPPER_FRAME = "panda_grasptarget"
SIM_HZ = 240.0
DT = 1.0 / SIM_HZ

# Reachability tolerances.
POSITION_TOLERANCE_M = 0.005
ORIENTATION_TOLERANCE_RAD = 0.035
# A callback run after every physics step; returning False aborts the motion in progress.
Tick = Callable[[], bool]


@dataclass(frozen=True)
class IKResult:
    """Result of :meth:`PandaArm.solve_ik`, verified by forward kinematics.

    joint_positions: the 7 arm joint angles (rad). ok: the pose is reached within tolerance
    (5 mm, 2 degrees) and every joint is inside its limits.
    """

    joint_positions: FloatArray
    position_error_m: float
    orientation_error_rad: float
    within_limits: bool
    ok: bool

    @property
    def reason(self) -> str:
        if self.ok:
            return "reachable"
        if not self.within_limits:
            return "IK solution violates joint limits"
        return (
            f"IK residual too large (position {self.position_error_m * 100:.1f} cm, "
            f"orientation {np.rad2deg(self.orientation_error_rad):.1f} deg)"
        )


def rotation_angle_between(r_a: FloatArray, r_b: FloatArray) -> float:
    """Geodesic angle (rad) between two rotation matrices."""
    c = (np.trace(r_a.T @ r_b) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def panda_description(urdf: Path | None = None) -> ArmDescription:
    """The sim's Panda for motion planning: pybullet_data's URDF, base at the world origin."""
    from sim.scene import panda_urdf_path

    return ArmDescription(
        urdf=urdf or panda_urdf_path(),
        joint_names=tuple(f"panda_joint{i}" for i in range(1, 8)),
        gripper_frame=GRIPPER_FRAME,
        base_pose=np.eye(4),
        max_acceleration=PANDA_MAX_ACCELERATION,
        home=HOME_CONFIGURATION,
        gripper_max_opening_m=MAX_FINGER_WIDTH_M,
    )


class PandaArm:
    """A Panda already loaded in a pybullet client (``body_id`` in client ``client``)."""

    def __init__(self, client: int, body_id: int) -> None:
        self.client = client
        self.body_id = body_id
        infos = [p.getJointInfo(body_id, j, physicsClientId=client) for j in range(p.getNumJoints(body_id, physicsClientId=client))]
        self._movable = [j for j, i in enumerate(infos) if i[2] != p.JOINT_FIXED]  # 0..6, 9, 10
        self.lower = np.array([infos[j][8] for j in self._movable])
        self.upper = np.array([infos[j][9] for j in self._movable])
        self.max_force = np.array([infos[j][10] for j in ARM_JOINTS])
        self._names = [infos[j][1].decode() for j in ARM_JOINTS + FINGER_JOINTS]
        self.home = np.array(HOME_CONFIGURATION)
        self.sim_time_s = 0.0
        self._finger_force = 20.0
        for j in FINGER_JOINTS:
            p.changeDynamics(body_id, j, lateralFriction=1.5, spinningFriction=0.01, physicsClientId=client)
        self.reset_home()

    # ----------------------------------------------------------------------------- state
    def joint_names(self) -> list[str]:
        """Names of the 7 arm joints then the 2 finger joints."""
        return list(self._names)

    def joint_positions(self) -> FloatArray:
        """Positions of the 7 arm joints then the 2 finger joints."""
        states = p.getJointStates(self.body_id, list(ARM_JOINTS + FINGER_JOINTS), physicsClientId=self.client)
        return np.array([s[0] for s in states])

    def joint_velocities(self) -> FloatArray:
        """Velocities (rad/s, m/s), in the order of :meth:`joint_positions`."""
        states = p.getJointStates(self.body_id, list(ARM_JOINTS + FINGER_JOINTS), physicsClientId=self.client)
        return np.array([s[1] for s in states])

    def arm_positions(self) -> FloatArray:
        return self.joint_positions()[:7]

    def finger_width(self) -> float:
        """Current opening between the fingers (m): sum of both prismatic joints."""
        q = self.joint_positions()
        return float(q[7] + q[8])

    def ee_pose(self) -> FloatArray:
        """4x4 world pose of ``panda_grasptarget`` (link 11)."""
        st = p.getLinkState(self.body_id, EE_LINK, computeForwardKinematics=True, physicsClientId=self.client)
        return pose_from_xyzw(st[4], st[5])

    def reset_home(self) -> None:
        """Teleport to the home configuration with the gripper open and hold it there."""
        self._reset_arm(self.home)
        for j in FINGER_JOINTS:
            p.resetJointState(self.body_id, j, MAX_FINGER_WIDTH_M / 2, 0.0, physicsClientId=self.client)
        self._command_arm(self.home)
        self._command_fingers(MAX_FINGER_WIDTH_M, self._finger_force)

    def _reset_arm(self, q: npt.ArrayLike) -> None:
        for j, v in zip(ARM_JOINTS, np.asarray(q, dtype=np.float64)[:7], strict=False):
            p.resetJointState(self.body_id, j, float(v), 0.0, physicsClientId=self.client)

    def _save(self) -> list[tuple[float, float]]:
        states = p.getJointStates(self.body_id, self._movable, physicsClientId=self.client)
        return [(s[0], s[1]) for s in states]

    def _restore(self, saved: list[tuple[float, float]]) -> None:
        for j, (q, v) in zip(self._movable, saved, strict=True):
            p.resetJointState(self.body_id, j, q, v, physicsClientId=self.client)

    # ----------------------------------------------------------------------------- IK
    def solve_ik(
        self, pose: npt.ArrayLike, seed: npt.ArrayLike | None = None, iterations: int = 6, *, first_ok: bool = False
    ) -> IKResult:
        """IK for link 11 to reach ``pose`` (4x4 world), verified by FK; the sim state is untouched.

        Uses pybullet's null-space IK (limits, rest pose = seed or home), refined by re-seeding
        from its own answer a few times; the best FK-verified answer is returned. ``first_ok``:
        return the first answer within the tolerances instead of refining it further (a yes/no
        question such as :meth:`reachability_check` needs no more).
        """
        pose = np.asarray(pose, dtype=np.float64)
        pos, quat = pose_to_xyzw(pose)
        saved = self._save()
        rest = np.array(seed if seed is not None else self.home, dtype=np.float64)
        rest_full = [*rest, 0.02, 0.02]
        ranges = list(self.upper - self.lower)
        best: IKResult | None = None
        try:
            self._reset_arm(rest)
            for it in range(iterations):
                if it == 0:
                    # Null-space IK: joint limits and a rest pose pick a sensible branch...
                    sol = p.calculateInverseKinematics(
                        self.body_id,
                        EE_LINK,
                        list(pos),
                        list(quat),
                        lowerLimits=list(self.lower),
                        upperLimits=list(self.upper),
                        jointRanges=ranges,
                        restPoses=rest_full,
                        maxNumIterations=100,
                        residualThreshold=1e-6,
                        physicsClientId=self.client,
                    )
                else:
                    # ...then plain damped-least-squares steps from it sharpen the residual.
                    sol = p.calculateInverseKinematics(
                        self.body_id,
                        EE_LINK,
                        list(pos),
                        list(quat),
                        maxNumIterations=100,
                        residualThreshold=1e-7,
                        physicsClientId=self.client,
                    )
                q = np.array(sol[:7])
                within = bool(np.all(q >= self.lower[:7] - 1e-4) and np.all(q <= self.upper[:7] + 1e-4))
                q_eval = np.clip(q, self.lower[:7], self.upper[:7])
                self._reset_arm(q_eval)
                fk = self.ee_pose()
                pe = float(np.linalg.norm(fk[:3, 3] - pose[:3, 3]))
                oe = rotation_angle_between(fk[:3, :3], pose[:3, :3])
                res = IKResult(
                    joint_positions=q_eval,
                    position_error_m=pe,
                    orientation_error_rad=oe,
                    within_limits=within,
                    ok=within and pe < POSITION_TOLERANCE_M and oe < ORIENTATION_TOLERANCE_RAD,
                )
                if best is None or (res.ok, -(pe + 0.05 * oe)) > (best.ok, -(best.position_error_m + 0.05 * best.orientation_error_rad)):
                    best = res
                if (pe < 1e-4 and oe < 1e-3) or (first_ok and res.ok):
                    break
        finally:
            self._restore(saved)
        assert best is not None
        return best

    # ----------------------------------------------------------------------------- motion
    def _command_arm(self, q: npt.ArrayLike, qd: npt.ArrayLike | None = None) -> None:
        velocities = np.zeros(7) if qd is None else np.asarray(qd, dtype=np.float64)
        p.setJointMotorControlArray(
            self.body_id,
            list(ARM_JOINTS),
            p.POSITION_CONTROL,
            targetPositions=[float(v) for v in np.asarray(q, dtype=np.float64)],
            targetVelocities=[float(v) for v in velocities],
            forces=list(self.max_force * 2.0),
            positionGains=[0.3] * 7,
            velocityGains=[1.0] * 7,
            physicsClientId=self.client,
        )

    def _command_fingers(self, width: float, force: float) -> None:
        half = float(np.clip(width / 2.0, 0.0, MAX_FINGER_WIDTH_M / 2))
        p.setJointMotorControlArray(
            self.body_id,
            list(FINGER_JOINTS),
            p.POSITION_CONTROL,
            targetPositions=[half, half],
            forces=[force, force],
            positionGains=[0.05, 0.05],
            physicsClientId=self.client,
        )

    def step(self, tick: Tick | None = None) -> bool:
        """One physics step (1/240 s). Returns False when ``tick`` asks to abort."""
        p.stepSimulation(physicsClientId=self.client)
        self.sim_time_s += DT
        return True if tick is None else bool(tick())

    def run_trajectory(self, trajectory: JointTrajectory, tick: Tick | None = None, settle_s: float = 0.25) -> bool:
        """Run a joint trajectory as ros2_control's trajectory controller does: at every control
        step the setpoint is the trajectory's position and velocity at that time; at the end the
        arm holds the last sample until it has settled there (at most ``settle_s``). The
        trajectory names the 7 arm joints. False if aborted by ``tick``."""
        if tuple(trajectory.joint_names) != tuple(self._names[:7]):
            raise ValueError(f"the trajectory names {trajectory.joint_names}, the arm {tuple(self._names[:7])}")
        n = int(np.ceil(trajectory.duration_s * SIM_HZ))
        for i in range(1, n + 1):
            q, qd = trajectory.sample(i * DT)
            self._command_arm(q, qd)
            if not self.step(tick):
                return False
        end = trajectory.end
        self._command_arm(end)
        for _ in range(int(settle_s * SIM_HZ)):
            if not self.step(tick):
                return False
            if np.max(np.abs(self.arm_positions() - end)) < 2e-3:
                break
        return True

    def hold_here(self) -> None:
        """Command the arm to stay where it is now (after a motion was cut short)."""
        self._command_arm(self.arm_positions())

    def hold(self, duration_s: float, tick: Tick | None = None) -> bool:
        """Step for ``duration_s`` with the current commands; False if aborted by ``tick``."""
        return all(self.step(tick) for _ in range(int(duration_s * SIM_HZ)))

    def open_gripper(self, width: float = MAX_FINGER_WIDTH_M, tick: Tick | None = None, max_s: float = 0.8) -> bool:
        """Open to ``width`` (m); returns False if aborted."""
        self._command_fingers(width, self._finger_force)
        for _ in range(int(max_s * SIM_HZ)):
            if not self.step(tick):
                return False
            if abs(self.finger_width() - width) < 1e-3:
                break
        return True

    def move_fingers(self, width: float, force_n: float, tick: Tick | None = None, max_s: float = 1.2
                     ) -> tuple[float, bool, bool] | None:
        """Drive the fingers to opening ``width`` with at most ``force_n`` squeeze, as GripperCommand
        does: returns (opening reached, stalled before the goal, goal reached), None if aborted.
        Stalled: the opening stopped changing short of the goal (an object between the fingers)."""
        goal = float(np.clip(width, 0.0, MAX_FINGER_WIDTH_M))
        self._finger_force = max(float(force_n), 1.0) / 2.0
        self._command_fingers(goal, self._finger_force)
        history: list[float] = []
        for i in range(int(max_s * SIM_HZ)):
            if not self.step(tick):
                return None
            history.append(self.finger_width())
            if abs(history[-1] - goal) < 1e-3:
                return history[-1], False, True
            if i > 30 and abs(history[-13] - history[-1]) < 1e-4:
                return history[-1], True, False
        return self.finger_width(), False, abs(self.finger_width() - goal) < 1e-3

    def close_gripper(self, force_n: float = 40.0, tick: Tick | None = None, max_s: float = 1.2) -> bool:
        """Close with ``force_n`` total squeeze until the width stops decreasing (contact) or closed.

        The close command stays active afterwards, so the object stays squeezed while the arm moves.
        """
        self._finger_force = force_n / 2.0
        self._command_fingers(0.0, self._finger_force)
        history: list[float] = []
        for i in range(int(max_s * SIM_HZ)):
            if not self.step(tick):
                return False
            history.append(self.finger_width())
            if history[-1] < 1e-3:
                break
            if i > 30 and history[-13] - history[-1] < 1e-4:
                break
        return self.hold(0.1, tick)
