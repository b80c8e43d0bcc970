"""SimWorld: the one object the console uses to own a pybullet scene.

It owns a private ``p.DIRECT`` client (EGL plugin loaded first when available), builds the seeded
scene, renders RGB-D frames, answers ground-truth and reachability questions, and executes pick
plans. All pybullet access runs on one thread that the world owns: the EGL renderer's context is
bound to the thread that created it, and a render from any other thread returns the stale image of
an earlier frame (segmentation and RGB both stale after a pick). Methods may be called from
any thread; they are marshalled to the world's thread and so never run concurrently.
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any, TypeVar, cast

import numpy as np
import numpy.typing as npt
import pybullet as p

from core.arm import ArmDescription, GripperResult, TrajectoryResult
from core.cell import Box, Fixture, LiftPlanner, PhaseCallback, PickOutcome, PickTarget, StepCallback, TargetError
from core.frames import RGBDFrame
from core.grasp import PickPlan
from core.trajectory import JointTrajectory, PickMotion
from manipulation.motion import ArmReach
from sim.camera import (
    EGL_GUARD,
    CameraConfig,
    camera_pose,
    in_frame_shares,
    quiet_native_stdout,
    render,
    render_body_mask,
    try_load_egl,
)
from sim.executor import START_TOLERANCE_RAD, arm_contacts, execute_pick, first_arm_contact
from sim.robot import DT, IKResult, PandaArm, panda_description
from sim.scene import (
    TABLE_HEIGHT,
    BuiltScene,
    SceneObject,
    SceneSpec,
    TrayRegion,
    body_pose,
    build_scene,
    panda_urdf_path,
    snapshot_objects,
)

FloatArray = npt.NDArray[np.float64]

__all__ = ["SimWorld", "panda_urdf_path"]

_Method = TypeVar("_Method", bound=Callable[..., Any])
_Result = TypeVar("_Result")


def _on_sim_thread(method: _Method) -> _Method:
    """Run the method on the world's own thread (directly when already there)."""

    @functools.wraps(method)
    def wrapper(self: SimWorld, *args: Any, **kwargs: Any) -> Any:
        if threading.get_ident() == self._thread_ident:
            return method(self, *args, **kwargs)
        if self._executor is None:
            raise RuntimeError("SimWorld is closed")
        return self._executor.submit(method, self, *args, **kwargs).result()

    return cast("_Method", wrapper)  # functools.wraps keeps the signature; the type checker cannot see it


PLACE_DROP_HEIGHT_M = 0.10
PLACE_SLOT_SPACING_M = 0.065


class SimWorld:
    """A seeded tabletop world with a Panda, a tray and catalog objects: the sim's :class:`core.cell.WorkCell`.

    use_egl: None tries the EGL plugin and falls back to the tiny renderer; False forces the tiny
    renderer. Only one live world per process gets EGL (see ``sim.camera.EglGuard``); the
    renderer used is in ``use_egl`` and in every frame's ``meta['renderer']``.
    """

    def __init__(self, spec: SceneSpec, camera: CameraConfig | None = None, use_egl: bool | None = None,
                 reported_camera_pose: npt.ArrayLike | None = None) -> None:
        self.spec = spec
        self.camera = camera or CameraConfig()
        self._reported_camera_pose: FloatArray | None = None
        self.report_camera_pose(reported_camera_pose)
        self._want_egl = use_egl
        self._lock = threading.RLock()
        self._client = -1
        self._scene: BuiltScene | None = None
        self._arm: PandaArm | None = None
        self.objects: list[SceneObject] = []
        self._captures = 0
        self._reach: ArmReach | None = None
        self.use_egl = False
        self._executor: ThreadPoolExecutor | None = ThreadPoolExecutor(1, thread_name_prefix="sim-world")
        self._thread_ident = self._executor.submit(threading.get_ident).result()
        try:
            self._executor.submit(self._build).result()
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ lifecycle
    def _build(self) -> None:
        client = p.connect(p.DIRECT)
        if client < 0:
            raise RuntimeError("could not connect to pybullet")
        self._client = client
        self.use_egl = False
        if self._want_egl is not False and EGL_GUARD.acquire(self):
            self.use_egl = try_load_egl(client)
            if not self.use_egl:
                EGL_GUARD.release(self)
        p.setGravity(0.0, 0.0, -9.81, physicsClientId=client)
        p.setTimeStep(DT, physicsClientId=client)
        scene = build_scene(client, self.spec)
        self._scene = scene
        self._arm = PandaArm(client, scene.robot_body)
        for _ in range(self.spec.settle_steps):
            self._arm.step()
        self._arm.sim_time_s = 0.0
        self.objects = snapshot_objects(scene)
        self._captures = 0
        if self.use_egl:
            # The EGL plugin's first frames differ from every later one in a few pixels (the
            # robot's materials land a frame late). Warm it up so that
            # renders are bitwise repeatable from the first one the caller sees.
            with quiet_native_stdout():
                for _ in range(3):
                    render(client, self.camera, scene.body_to_object, True)

    @_on_sim_thread
    def reset(self) -> None:
        """Tear down and rebuild the same spec (same seed -> same scene)."""
        with self._lock:
            self._disconnect()
            self._build()

    def _disconnect(self) -> None:
        if self._client >= 0:
            try:
                with quiet_native_stdout():
                    p.disconnect(physicsClientId=self._client)
            except p.error:
                pass
            if self.use_egl:
                EGL_GUARD.release(self)
        self._client = -1
        self._scene = None
        self._arm = None

    def close(self) -> None:
        """Disconnect and stop the world's thread (idempotent)."""
        executor, self._executor = self._executor, None
        if executor is None:
            return
        if threading.get_ident() == self._thread_ident:
            self._disconnect()
            executor.shutdown(wait=False)
            return
        executor.submit(self._disconnect).result()
        executor.shutdown(wait=True)

    def __enter__(self) -> SimWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def client(self) -> int:
        """The pybullet client id this world owns (for sim-internal tools only)."""
        return self._client

    def _require(self) -> tuple[BuiltScene, PandaArm]:
        if self._scene is None or self._arm is None:
            raise RuntimeError("SimWorld is closed")
        return self._scene, self._arm

    # ------------------------------------------------------------------ ground truth
    @property
    def sim_time_s(self) -> float:
        return self._require()[1].sim_time_s

    @property
    def table_height(self) -> float:
        return TABLE_HEIGHT

    @property
    def tray(self) -> TrayRegion:
        return self._require()[0].tray

    @_on_sim_thread
    def fixtures(self) -> tuple[Fixture, ...]:
        """The table top and the tray's floor and four walls as solid world boxes."""
        scene, _ = self._require()
        (lx, ly, _), (hx, hy, _) = p.getAABB(scene.table_body, -1, physicsClientId=self._client)
        out = [Fixture("table", "table", (lx, ly, TABLE_HEIGHT - 0.05), (hx, hy, TABLE_HEIGHT))]
        tray = scene.tray
        cx, cy = float(tray.center[0]), float(tray.center[1])
        ix, iy = (float(v) for v in tray.inner_half_extents)
        ox, oy = (float(v) for v in tray.outer_half_extents)
        floor, top = float(tray.floor_z), float(tray.top_z)
        out.append(Fixture("tray/floor", "tray", (cx - ox, cy - oy, TABLE_HEIGHT), (cx + ox, cy + oy, floor)))
        for name, lo_xy, hi_xy in (
            ("tray/wall-x", (cx - ox, cy - oy), (cx - ix, cy + oy)),
            ("tray/wall+x", (cx + ix, cy - oy), (cx + ox, cy + oy)),
            ("tray/wall-y", (cx - ox, cy - oy), (cx + ox, cy - iy)),
            ("tray/wall+y", (cx - ox, cy + iy), (cx + ox, cy + oy)),
        ):
            out.append(Fixture(name, "tray", (lo_xy[0], lo_xy[1], TABLE_HEIGHT), (hi_xy[0], hi_xy[1], top)))
        return tuple(out)

    def describe_arm(self) -> ArmDescription:
        """The Panda as motion planning needs it (its base stands at the world origin)."""
        return panda_description()

    def named_regions(self) -> dict[str, Box]:
        """World-frame boxes (lo, hi) that queries can name ("in the tray"), for the detector."""
        tray = self.tray
        half = np.asarray(tray.outer_half_extents, dtype=np.float64)
        (x0, y0), (x1, y1) = (float(v) for v in tray.center[:2] - half), (float(v) for v in tray.center[:2] + half)
        return {"tray": ((x0, y0, 0.0), (x1, y1, float(tray.top_z)))}

    @property
    def tray_center(self) -> FloatArray:
        """Centre of the tray floor (world, z = floor top)."""
        return self.tray.center.copy()

    @property
    def tray_inner_extents(self) -> tuple[float, float]:
        """Full x, y size of the tray's usable floor (m)."""
        hx, hy = self.tray.inner_half_extents
        return (2 * hx, 2 * hy)

    def body_id(self, object_id: int) -> int:
        """pybullet body of a project object id (sim-internal)."""
        return self._require()[0].object_bodies[object_id]

    @_on_sim_thread
    def object_pose(self, object_id: int) -> FloatArray:
        """Current 4x4 world pose of an object's body frame (live physics state)."""
        with self._lock:
            return body_pose(self._client, self.body_id(object_id))

    @_on_sim_thread
    def object_aabb(self, object_id: int) -> tuple[FloatArray, FloatArray]:
        """Current world AABB (lo, hi) of an object."""
        with self._lock:
            lo, hi = p.getAABB(self.body_id(object_id), -1, physicsClientId=self._client)
            return np.array(lo), np.array(hi)

    def object_center(self, object_id: int) -> FloatArray:
        lo, hi = self.object_aabb(object_id)
        return (lo + hi) / 2.0

    @_on_sim_thread
    def refresh_objects(self) -> list[SceneObject]:
        """Update ``objects`` poses from the physics state and return them."""
        with self._lock:
            self.objects = snapshot_objects(self._require()[0])
            return self.objects

    @_on_sim_thread
    def fixture_boxes(self, margin: float = 0.01) -> tuple[Box, ...]:
        """World-frame AABBs (lo, hi) of the fixtures a camera sees besides the objects: every robot
        link at its current joint state and the tray's floor and four walls, each grown by
        ``margin``. Perception masks these out (robot self-filtering); objects inside the tray
        stay visible because only the tray's floor slab and wall ring are listed."""
        scene, _ = self._require()
        boxes: list[Box] = []
        robot = scene.robot_body
        for link in range(-1, p.getNumJoints(robot, physicsClientId=self._client)):
            (lx, ly, lz), (hx, hy, hz) = p.getAABB(robot, link, physicsClientId=self._client)
            boxes.append(
                ((lx - margin, ly - margin, lz - margin), (hx + margin, hy + margin, hz + margin))
            )
        tray = scene.tray
        cx, cy = float(tray.center[0]), float(tray.center[1])
        ix, iy = tray.inner_half_extents
        ox, oy = (float(v) + margin for v in tray.outer_half_extents)
        floor_top = float(tray.floor_z) + 0.004
        top = float(tray.top_z) + margin
        boxes.append(((cx - ox, cy - oy, TABLE_HEIGHT - margin), (cx + ox, cy + oy, floor_top)))
        for lo_xy, hi_xy in (
            ((cx - ox, cy - oy), (cx - ix, cy + oy)),
            ((cx + ix, cy - oy), (cx + ox, cy + oy)),
            ((cx - ox, cy - oy), (cx + ox, cy - iy)),
            ((cx - ox, cy + iy), (cx + ox, cy + oy)),
        ):
            boxes.append(((lo_xy[0], lo_xy[1], TABLE_HEIGHT - margin), (hi_xy[0], hi_xy[1], top)))
        return tuple(boxes)

    # ------------------------------------------------------------------ camera
    @property
    def true_camera_pose(self) -> FloatArray:
        """Where the sim renders from (``cam_to_world``): the ground truth a calibration is judged against."""
        return camera_pose(self.camera)

    @property
    def reported_camera_pose(self) -> FloatArray | None:
        """The pose frames carry instead of the truth, or None when they carry the truth."""
        return None if self._reported_camera_pose is None else self._reported_camera_pose.copy()

    def report_camera_pose(self, cam_to_world: npt.ArrayLike | None) -> None:
        """Stamp every frame from now on with ``cam_to_world`` (a calibration's answer, or a believed
        pose) while still rendering from :attr:`true_camera_pose`, as a real camera driver reports the
        extrinsic it was given; None goes back to the truth. Only frames change: physics, and the
        outcome judged from it, never see this pose."""
        if cam_to_world is None:
            self._reported_camera_pose = None
            return
        pose = np.asarray(cam_to_world, dtype=np.float64)
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise ValueError("a reported camera pose must be a finite 4x4 cam_to_world")
        self._reported_camera_pose = pose.copy()

    def _as_reported(self, frame: RGBDFrame) -> RGBDFrame:
        if self._reported_camera_pose is None:
            return frame
        return replace(frame, cam_to_world=self._reported_camera_pose.copy(),
                       meta={**frame.meta, "camera_pose": "reported"})

    def capture(self) -> RGBDFrame:
        """A fresh RGB-D frame (the WorkCell name for :meth:`render`)."""
        return self.render()

    @_on_sim_thread
    def render(self) -> RGBDFrame:
        with self._lock:
            scene, arm = self._require()
            # Noise is keyed on the capture count, so every capture of a round draws new noise and the
            # same seed replays the same sequence.
            self._captures += 1
            return self._as_reported(render(self._client, self.camera, scene.body_to_object, self.use_egl,
                                            arm.sim_time_s, capture_index=self._captures))

    @_on_sim_thread
    def capture_preview(self, scale: float) -> RGBDFrame:
        """The camera's view at ``scale`` times its resolution, noise-free, for watching
        (:class:`core.cell.PreviewCamera`). The renderer's cost follows the pixel count, and a preview
        runs on this thread between control steps of a pick; it does not count as a capture, so the
        depth noise of the captures that perception sees is the same with or without previews."""
        if not 0.0 < float(scale) <= 1.0:
            raise ValueError(f"preview scale must be in (0, 1], got {scale}")
        camera = replace(
            self.camera,
            width=max(1, round(self.camera.width * scale)),
            height=max(1, round(self.camera.height * scale)),
            depth_noise="none",
        )
        with self._lock:
            scene, arm = self._require()
            return self._as_reported(render(self._client, camera, scene.body_to_object, self.use_egl, arm.sim_time_s))

    @_on_sim_thread
    def true_arm_mask(self) -> npt.NDArray[np.bool_]:
        """The arm's pixels as the camera sees it now (H, W bool), from :attr:`true_camera_pose`: the
        ground truth an overlay of the arm (``pipeline.silhouette``) is judged against. A render of its
        own, not a capture: the captures' depth noise and what frames carry are unchanged."""
        with self._lock:
            scene, _ = self._require()
            return render_body_mask(self._client, self.camera, scene.robot_body, self.use_egl)

    @_on_sim_thread
    def in_frame_shares(self) -> dict[int, float]:
        """Per scene object id, the share of the object's projection that the camera's image holds (1: wholly
        in view, 0: out of it; ``sim.camera.in_frame_shares``): how much of an object the image's edge cuts
        off. A render of its own, not a capture."""
        with self._lock:
            scene, _ = self._require()
            return in_frame_shares(self._client, self.camera, scene.body_to_object, self.use_egl)

    # ------------------------------------------------------------------ tray
    @_on_sim_thread
    def place_position(self, slot: int | np.random.Generator | None = None) -> FloatArray:
        """A free release point for the gripper centre over the tray: PLACE_DROP_HEIGHT_M above the
        floor, on a 3x3 slot grid, skipping slots where an object already rests.

        slot: an int picks that slot (mod 9) among the free ones, a Generator picks a random free
        slot, None the first free one (the centre first).
        """
        with self._lock:
            scene, _ = self._require()
            tray = scene.tray
            offsets = [(0, 0), (-1, -1), (1, 1), (-1, 1), (1, -1), (0, -1), (0, 1), (-1, 0), (1, 0)]
            slots = [tray.center[:2] + PLACE_SLOT_SPACING_M * np.array(o, dtype=np.float64) for o in offsets]
            occupied = []
            for b in scene.object_bodies:
                lo, hi = p.getAABB(b, -1, physicsClientId=self._client)
                c = (np.array(lo) + np.array(hi)) / 2.0
                if tray.contains_xy(c) and lo[2] < tray.top_z:
                    occupied.append(c[:2])
            free = [s for s in slots if all(np.linalg.norm(s - o) > 0.05 for o in occupied)] or slots
            if isinstance(slot, np.random.Generator):
                xy = free[int(slot.integers(len(free)))]
            elif slot is None:
                xy = free[0]
            else:
                xy = free[int(slot) % len(free)]
            return np.array([xy[0], xy[1], tray.floor_z + PLACE_DROP_HEIGHT_M])

    # ------------------------------------------------------------------ robot
    @_on_sim_thread
    def joint_names(self) -> list[str]:
        with self._lock:
            return self._require()[1].joint_names()

    @_on_sim_thread
    def joint_positions(self) -> FloatArray:
        with self._lock:
            return self._require()[1].joint_positions()

    @_on_sim_thread
    def joint_velocities(self) -> FloatArray:
        with self._lock:
            return self._require()[1].joint_velocities()

    @_on_sim_thread
    def ee_pose(self) -> FloatArray:
        with self._lock:
            return self._require()[1].ee_pose()

    @_on_sim_thread
    def solve_ik(self, pose: npt.ArrayLike, *, first_ok: bool = False) -> IKResult:
        """IK for the gripper to reach this 4x4 pose (see :meth:`sim.robot.PandaArm.solve_ik`)."""
        with self._lock:
            return self._require()[1].solve_ik(pose, first_ok=first_ok)

    def reachability_check(self, pose: npt.ArrayLike) -> tuple[bool, str]:
        """Can the arm reach this grasp pose and its pre-grasp pose, clear of the fixtures? Answered
        by the motion stack from the arm's URDF (``manipulation.motion.ArmReach``), as for any arm."""
        if self._reach is None:
            self._reach = ArmReach(self.describe_arm(), self.fixtures(), self.table_height)
        return self._reach(pose)

    @_on_sim_thread
    def step(self, n: int = 1) -> None:
        with self._lock:
            arm = self._require()[1]
            for _ in range(n):
                arm.step()

    def robot_description(self) -> Path:
        return panda_urdf_path()

    @_on_sim_thread
    def run_in_sim(self, fn: Callable[[int, int], _Result]) -> _Result:
        """``fn(client, robot_body)`` run on the world's thread under its lock, its result returned: for
        sim-side tools that add bodies to the scene or read link states (``calibration.sim``'s board on
        the hand). What ``fn`` adds is not an object of the scene (no ground-truth id, no segmentation
        label); :meth:`reset` removes it."""
        with self._lock:
            scene, _ = self._require()
            return fn(self._client, scene.robot_body)

    # ------------------------------------------------------------------ the controller face (core.arm.Arm)
    @_on_sim_thread
    def follow_trajectory(
        self,
        trajectory: JointTrajectory,
        *,
        guarded: bool = False,
        stop: threading.Event | None = None,
        on_tick: Callable[[float], None] | None = None,
        while_holding: bool = False,
    ) -> TrajectoryResult:
        """Run a joint trajectory as a trajectory controller does (``PandaArm.run_trajectory``).
        Rejected, before anything moves, when it names other joints or does not start where the arm
        is. guarded: stop at the first contact of the forearm, wrist, hand or fingers with anything
        (but the contacts it started in), and hold there. while_holding: a guarded move ignores the fingers' contacts while they hold
        something (``sim.executor.first_arm_contact``). on_tick: called on the world's thread after
        every physics step with the time into the trajectory (a controller's update loop: publish
        state, check tolerances, pace to the wall clock); it may set ``stop``."""
        with self._lock:
            scene, arm = self._require()
            names = tuple(arm.joint_names()[:7])
            if tuple(trajectory.joint_names) != names:
                return TrajectoryResult("rejected", arm.arm_positions(), f"the trajectory names {trajectory.joint_names}, "
                                        f"the arm's joints are {names}")
            offset = float(np.max(np.abs(trajectory.start - arm.arm_positions())))
            if offset > START_TOLERANCE_RAD:
                return TrajectoryResult("rejected", arm.arm_positions(),
                                        f"the trajectory starts {offset:.3f} rad from where the arm is")
            others = [b for b in (scene.table_body, scene.tray_body, *scene.object_bodies)]
            contact: list[str] = []
            started = arm.sim_time_s
            # A guarded move that starts in contact (the lift after a guarded stop) must be able to leave it.
            started_in = arm_contacts(arm, others) if guarded else set()

            def tick() -> bool:
                if on_tick is not None:
                    on_tick(arm.sim_time_s - started)
                if stop is not None and stop.is_set():
                    return False
                if guarded:
                    hit = first_arm_contact(arm, others, holdable=scene.object_bodies if while_holding else (),
                                            ignore=started_in)
                    if hit is not None:
                        contact.append(hit)
                        return False
                return True

            done = arm.run_trajectory(trajectory, tick=tick)
            elapsed = arm.sim_time_s - started
            if done:
                return TrajectoryResult("succeeded", arm.arm_positions(), "", elapsed)
            arm.hold_here()
            if contact:
                return TrajectoryResult("contact", arm.arm_positions(), contact[0], elapsed)
            return TrajectoryResult("stopped", arm.arm_positions(), "stopped", elapsed)

    @_on_sim_thread
    def command_gripper(
        self,
        width_m: float,
        max_effort_n: float,
        *,
        stop: threading.Event | None = None,
        on_tick: Callable[[float], None] | None = None,
    ) -> GripperResult:
        """Drive the fingers to ``width_m`` with at most ``max_effort_n`` (GripperCommand's goal).
        on_tick: as for :meth:`follow_trajectory`."""
        with self._lock:
            _, arm = self._require()
            started = arm.sim_time_s

            def tick() -> bool:
                if on_tick is not None:
                    on_tick(arm.sim_time_s - started)
                return not (stop is not None and stop.is_set())

            result = arm.move_fingers(width_m, max_effort_n, tick=tick)
            if result is None:
                return GripperResult(arm.finger_width(), False, False)
            return GripperResult(*result)

    @_on_sim_thread
    def stop_motion(self) -> None:
        """Hold the arm where it is now."""
        with self._lock:
            self._require()[1].hold_here()

    def target_object(self, target: PickTarget) -> int:
        """The sim object under the target's mask (the most common ground-truth id there).

        The outcome is judged on this object on purpose: success must come from physics, not from
        perception's belief about what it was looking at.
        """
        segmentation = target.frame.segmentation
        if segmentation is None:
            raise TargetError("the frame has no segmentation: cannot identify the object to judge")
        if segmentation.shape != target.mask.shape:
            raise TargetError(f"mask shape {target.mask.shape} does not match the frame {segmentation.shape}")
        ids = segmentation[target.mask]
        ids = ids[ids >= 0]
        if ids.size == 0:
            raise TargetError("the target's mask covers no object (is it the table?)")
        return int(np.bincount(ids).argmax())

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
        """WorkCell: run the motion on the object under the target's mask (or, ``target.any_object``, on
        whichever object the fingers close on); see :meth:`execute_on_object`."""
        return self.execute_on_object(plan, self.target_object(target), motion, on_step=on_step, on_phase=on_phase,
                                      stop=stop, any_object=target.any_object, lift_from=lift_from)

    @_on_sim_thread
    def execute_on_object(
        self,
        plan: PickPlan,
        target_object_id: int,
        motion: PickMotion,
        on_step: StepCallback | None = None,
        on_phase: PhaseCallback | None = None,
        stop: threading.Event | None = None,
        any_object: bool = False,
        lift_from: LiftPlanner | None = None,
    ) -> PickOutcome:
        """Run ``motion`` (planned for ``plan``) on object ``target_object_id``; the outcome comes from physics.
        ``any_object``: the pick may take another object instead, when the fingers close on it and
        not on the target (``PickOutcome.picked_object`` says which was taken).
        Callbacks run on the world's thread: they may call this world's methods, but must not wait
        on another thread that does."""
        with self._lock:
            scene, arm = self._require()
            if not 0 <= target_object_id < len(scene.object_bodies):
                raise IndexError(f"no object {target_object_id}")
            out = execute_pick(
                arm,
                scene.object_bodies[target_object_id],
                scene.tray,
                plan,
                target_object_id,
                motion,
                on_step=on_step,
                lift_from=lift_from,
                on_phase=on_phase,
                stop=stop,
                other_objects=(
                    {b: i for i, b in enumerate(scene.object_bodies) if i != target_object_id} if any_object else None
                ),
            )
            self.objects = snapshot_objects(scene)
            picked = out.picked_object if out.picked_object is not None else target_object_id
            return replace(out, target_label=f"sim: {self.objects[picked].entry.name}")

