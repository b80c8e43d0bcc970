"""The arm as motion planning sees it: kinematics, limits and link geometry from its URDF.

Pinocchio builds the kinematic model and the collision geometry (coal meshes) from the URDF the arm
reports; the planning group is the arm's named joints, every other joint (the fingers) is set from
the gripper opening. Inverse kinematics is damped least squares on the gripper frame's SE(3) error,
clamped to the joint limits, from a seed: seeding from the previous waypoint keeps a straight line
on one branch of the arm's solutions.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pinocchio as pin  # pyright: ignore[reportMissingImports]  (under cmeel's prefix, found through a .pth pyright does not run)

from core.arm import ArmDescription

FloatArray = npt.NDArray[np.float64]

IK_POSITION_TOLERANCE_M = 0.001
IK_ORIENTATION_TOLERANCE_RAD = 0.005
"""A pose counts as reached within these: tighter than any grasp check downstream."""
LIMIT_MARGIN_RAD = 0.02
"""Planning keeps this far inside each joint's URDF limits: the timed spline through the waypoints
may bulge a little past them, and a controller refuses a setpoint beyond a limit."""
IK_DAMPING = 1e-4
IK_MAX_STEP_RAD = 0.3
"""One IK step moves no joint further than this, so a far seed walks rather than jumps branches."""


@dataclass(frozen=True)
class IKSolution:
    """An IK answer, verified by forward kinematics: ok within the tolerances and the joint limits."""

    positions: FloatArray
    position_error_m: float
    orientation_error_rad: float
    ok: bool

    @property
    def reason(self) -> str:
        if self.ok:
            return "reachable"
        return (
            f"out of reach (closest {self.position_error_m * 100:.1f} cm and "
            f"{np.degrees(self.orientation_error_rad):.1f} deg away)"
        )


class RobotModel:
    """Kinematics and geometry of one arm (its :class:`core.arm.ArmDescription`).

    Not thread-safe: its Pinocchio data is scratch space; give each thread its own model.
    """

    def __init__(self, arm: ArmDescription) -> None:
        self.arm = arm
        urdf = Path(arm.urdf)
        self.model = pin.buildModelFromUrdf(str(urdf))
        self.data = self.model.createData()
        self.geometry = pin.buildGeomFromUrdf(self.model, str(urdf), pin.GeometryType.COLLISION, package_dirs=[str(urdf.parent)])
        names = list(self.model.names)
        missing = [n for n in arm.joint_names if n not in names]
        if missing:
            raise ValueError(f"the URDF {urdf.name} has no joints named {missing}")
        self.joint_ids = [self.model.getJointId(n) for n in arm.joint_names]
        self.q_index = np.array([self.model.joints[j].idx_q for j in self.joint_ids])
        self.v_index = np.array([self.model.joints[j].idx_v for j in self.joint_ids])
        self.other_q = np.array([i for i in range(self.model.nq) if i not in set(self.q_index.tolist())], dtype=np.int64)
        if not self.model.existFrame(arm.gripper_frame):
            raise ValueError(f"the URDF {urdf.name} has no frame {arm.gripper_frame!r}")
        self.gripper_frame_id = self.model.getFrameId(arm.gripper_frame)
        self.urdf_lower = np.asarray(self.model.lowerPositionLimit, dtype=np.float64)[self.q_index]
        self.urdf_upper = np.asarray(self.model.upperPositionLimit, dtype=np.float64)[self.q_index]
        self.lower = self.urdf_lower + LIMIT_MARGIN_RAD
        self.upper = self.urdf_upper - LIMIT_MARGIN_RAD
        self.max_velocity = np.asarray(self.model.velocityLimit, dtype=np.float64)[self.v_index]
        self.max_acceleration = np.asarray(arm.max_acceleration, dtype=np.float64)
        if self.max_acceleration.shape != self.lower.shape:
            raise ValueError(f"max_acceleration needs {len(self.lower)} values, got {len(self.max_acceleration)}")
        self.home = np.asarray(arm.home, dtype=np.float64)
        base = np.asarray(arm.base_pose, dtype=np.float64)
        self.base = pin.SE3(base[:3, :3].copy(), base[:3, 3].copy())
        self.base_inverse = self.base.inverse()
        self._finger_upper = np.asarray(self.model.upperPositionLimit, dtype=np.float64)[self.other_q]
        self._restart_seeds: list[FloatArray] | None = None

    # ------------------------------------------------------------------ configurations
    def full_configuration(self, q: npt.ArrayLike, gripper_width_m: float | None = None) -> FloatArray:
        """The URDF's whole configuration: the group's joints from ``q``, every other joint (the
        fingers, each half the opening) from ``gripper_width_m`` (default: fully open)."""
        full = pin.neutral(self.model)
        full[self.q_index] = np.asarray(q, dtype=np.float64)
        if self.other_q.size:
            width = self.arm.gripper_max_opening_m if gripper_width_m is None else float(gripper_width_m)
            full[self.other_q] = np.clip(width / 2.0, 0.0, self._finger_upper)
        return full

    def within_limits(self, q: npt.ArrayLike, tolerance: float = 1e-9) -> bool:
        q = np.asarray(q, dtype=np.float64)
        return bool(np.all(q >= self.lower - tolerance) and np.all(q <= self.upper + tolerance))

    # ------------------------------------------------------------------ kinematics
    def gripper_pose(self, q: npt.ArrayLike) -> FloatArray:
        """4x4 world pose of the gripper frame at group configuration ``q``."""
        full = self.full_configuration(q)
        pin.framesForwardKinematics(self.model, self.data, full)
        return (self.base * self.data.oMf[self.gripper_frame_id]).homogeneous

    def solve_ik(self, pose: npt.ArrayLike, seed: npt.ArrayLike, *, max_iterations: int = 200) -> IKSolution:
        """Group joints that put the gripper frame at ``pose`` (4x4 world), from ``seed``."""
        target = np.asarray(pose, dtype=np.float64)
        goal = self.base_inverse * pin.SE3(target[:3, :3].copy(), target[:3, 3].copy())
        q = np.clip(np.asarray(seed, dtype=np.float64).copy(), self.lower, self.upper)
        full = self.full_configuration(q)
        fid = self.gripper_frame_id
        best: tuple[float, FloatArray, float, float] | None = None
        for _ in range(max_iterations):
            full[self.q_index] = q
            pin.forwardKinematics(self.model, self.data, full)
            pin.updateFramePlacement(self.model, self.data, fid)
            current = self.data.oMf[fid]
            pos_err = float(np.linalg.norm(current.translation - goal.translation))
            rot_err = float(np.linalg.norm(pin.log3(current.rotation.T @ goal.rotation)))
            cost = pos_err + 0.1 * rot_err
            if best is None or cost < best[0]:
                best = (cost, q.copy(), pos_err, rot_err)
            if pos_err < IK_POSITION_TOLERANCE_M * 0.1 and rot_err < IK_ORIENTATION_TOLERANCE_RAD * 0.1:
                break
            err = pin.log6(current.actInv(goal)).vector
            jac = pin.computeFrameJacobian(self.model, self.data, full, fid, pin.ReferenceFrame.LOCAL)[:, self.v_index]
            dq = jac.T @ np.linalg.solve(jac @ jac.T + IK_DAMPING * np.eye(6), err)
            step = float(np.max(np.abs(dq)))
            if step > IK_MAX_STEP_RAD:
                dq *= IK_MAX_STEP_RAD / step
            q = np.clip(q + dq, self.lower, self.upper)
        assert best is not None
        _, q_best, pos_err, rot_err = best
        ok = pos_err < IK_POSITION_TOLERANCE_M and rot_err < IK_ORIENTATION_TOLERANCE_RAD
        return IKSolution(q_best, pos_err, rot_err, ok)

    def restart_seeds(self) -> list[FloatArray]:
        """Seeds tried after the caller's: home with the last joint (the wrist's turn) moved a
        quarter and a half turn either way, then a fixed set of spread configurations. Damped least
        squares stalls against a joint limit; a seed on the other side of it does not."""
        if self._restart_seeds is not None:
            return self._restart_seeds
        seeds = []
        for turn in (np.pi / 2, -np.pi / 2, np.pi, -np.pi):
            seed = self.home.copy()
            seed[-1] = np.clip(seed[-1] + turn, self.lower[-1], self.upper[-1])
            seeds.append(seed)
        rng = np.random.default_rng(0)
        half = (self.upper - self.lower) / 2.0
        seeds.extend(np.clip(self.home + rng.uniform(-0.5, 0.5, (4, len(self.home))) * half, self.lower, self.upper))
        self._restart_seeds = seeds
        return seeds

    def solve_ik_any(self, pose: npt.ArrayLike, seeds: list[FloatArray]) -> IKSolution:
        """The first seed's answer that reaches ``pose`` (the caller's seeds first, then
        :meth:`restart_seeds`), else the closest miss."""
        best: IKSolution | None = None
        for seed in [*seeds, *self.restart_seeds()]:
            sol = self.solve_ik(pose, seed)
            if sol.ok:
                return sol
            if best is None or sol.position_error_m + 0.1 * sol.orientation_error_rad < best.position_error_m + 0.1 * best.orientation_error_rad:
                best = sol
        assert best is not None
        return best
