"""Write every step of a pick session to one Rerun recording (``.rrd``).

The recorder owns its own ``rr.RecordingStream`` (no global rerun state), so several recorders (or a
test and a console) can live in one process.

Timelines
    ``step`` (sequence): advanced by one for every logged operator step — each ``log_frame``,
    ``log_query``, ``log_detections``, ``log_grasps``, ``log_chosen_grasp``, ``log_motion``,
    ``log_event`` and ``log_outcome`` call gets its own step, so the file holds a total order of what
    happened.
    ``sim_time`` (duration, seconds): joint states, the arm's joint transforms and the live camera
    frames during execution carry the simulator's clock on this second timeline; they share the
    current ``step`` value (the Execute step) rather than advancing it. Play them back on ``sim_time``
    to watch a pick (the arm moving, the object carried into the tray in the camera). The motion
    that was planned for the pick is on it too (``log_planned_joints``), from the pick's first step,
    beside the executed joints.

Object ids and colours: boxes, 2D boxes and segments are keyed by the console's persistent object
(track) id; their class id is ``track id + CLASS_ID_OFFSET`` (0 is the background) and one
annotation context at ``world`` gives each class the console's colour and an ``object <id>`` label.

Entity paths: :mod:`recordings.paths` (one module that the recorder and every reader share).

The arm's silhouette (the operator's calibration check) is a segmentation image under the camera's
image with one class of its own, ``ARM_SILHOUETTE_CLASS_ID``, in the same annotation context; it
belongs to the frame it was drawn on, so a new frame clears it until one is drawn on that frame.

Segments, boxes and grasps take their colours from :mod:`core.palette`, as the console's GUI does.
Nothing here imports pybullet or viser; outcomes arrive as plain dicts.
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import hashlib
import json
import os
import tempfile
import threading
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import rerun as rr
import rerun.blueprint as rrb

from core.detection import DetectionResult, QueryParse
from core.frames import RGBDFrame
from core.geometry import matrix_to_quat_xyzw
from core.grasp import GraspCandidate
from core.palette import (
    ARM_SILHOUETTE_COLOUR,
    BACKGROUND_COLOUR,
    CHOSEN_GRASP_COLOUR,
    RGB,
    colour_for_object,
    colours_for_objects,
    grasp_score_colour,
)
from manipulation.gripper import PandaGripper
from recordings import paths

CLASS_ID_OFFSET = 1
"""Rerun class id of an object = its track id + this (class 0 is the background)."""
ANNOTATED_OBJECTS = 64
"""Object ids the annotation context names and colours (more reuse the palette's colours anyway)."""
LIVE_JPEG_QUALITY = 80
ARM_SILHOUETTE_CLASS_ID = 65535
"""The arm silhouette's class id: the top of the uint16 class ids, far above any track id + 1 (tracks
are numbered from 0 in a session), so it never takes an object's colour or label."""


def robot_display_urdf(urdf_path: Path) -> Path:
    """A copy of the arm's URDF that Rerun's URDF importer can draw: ``package://`` mesh paths made
    absolute (the importer cannot resolve a package without a ROS environment) and the collision
    geometry dropped (it would double the file for nothing shown). Cached by content."""
    text = Path(urdf_path).read_text()
    key = hashlib.sha1(f"{Path(urdf_path).resolve()}\n{text}".encode()).hexdigest()[:12]
    out = Path(tempfile.gettempdir()) / "pick-console-urdf" / f"{Path(urdf_path).stem}-{key}.urdf"
    if out.exists():
        return out
    root = ET.fromstring(text)
    base = str(Path(urdf_path).resolve().parent)
    for link in root.iter("link"):
        for collision in list(link.findall("collision")):
            link.remove(collision)
    for mesh in root.iter("mesh"):
        name = mesh.get("filename", "")
        if name.startswith("package://"):
            mesh.set("filename", os.path.join(base, name[len("package://"):]))
        elif name and not os.path.isabs(name):
            mesh.set("filename", os.path.join(base, name))
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_suffix(f".{os.getpid()}.tmp")
    partial.write_text(ET.tostring(root, encoding="unicode"))
    partial.replace(out)
    return out


def object_class_ids(object_ids: npt.ArrayLike) -> npt.NDArray[np.uint16]:
    """Track ids (-1: background) -> Rerun class ids (0: background)."""
    ids = np.asarray(object_ids, dtype=np.int64)
    return np.where(ids < 0, 0, ids + CLASS_ID_OFFSET).astype(np.uint16)

FILE_FLUSH_TIMEOUT_S = 10.0
"""A flush to the file that takes longer than this counts as a write failure (a dead file writer
never answers; rerun's own default would wait forever)."""
FILE_BATCH_TICK_S = 30.0
"""Rerun's batcher cuts a chunk per entity every tick (a fraction of a second by default). A file
recorder flushes at every step itself, so its batcher ticks rarely: every chunk costs memory for the
whole session (the file footer's manifest keeps one entry per chunk until close), and a pick's joint
states cut at the default tick made several times more chunks per episode (``benchmarks.session_soak``
measures the memory per episode)."""
_ABANDONED_STREAMS: list[object] = []
"""Streams whose file writer failed, kept referenced (see ``SessionRecorder._record_failure``)."""


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.asdict(value)
    if isinstance(value, (set, tuple)):
        return list(value)
    return repr(value)


def _quaternion(rotation: npt.ArrayLike) -> rr.Quaternion:
    return rr.Quaternion(xyzw=matrix_to_quat_xyzw(rotation))


class SessionRecorder:
    """One Rerun recording per console session, written to ``path`` as it goes.

    live=True also streams to a Rerun viewer listening on ``live_url`` (default: the viewer's default
    gRPC address; start ``rerun`` separately); the file is written either way. If no viewer answers,
    ``flush``/``close`` warn once (RuntimeWarning) after ``live_flush_timeout_s`` and carry on.

    A write failure (disk full, file size limit, the disk gone) does not stop the caller: the
    recorder notes it in ``failure``, drops everything logged from then on, and tells each
    :meth:`on_failure` listener once (on a thread of its own, never under the recorder's lock).
    A finished episode (:meth:`log_episode`) is flushed and synced to the disk at once, so a crash
    right after it (kill -9, power cut) still keeps it.
    """

    def __init__(
        self,
        path: str | Path,
        application_id: str = "pick_console",
        live: bool = False,
        *,
        live_url: str | None = None,
        live_flush_timeout_s: float = 2.0,
        recording_id: str | None = None,
        gripper: PandaGripper | None = None,
    ) -> None:
        self.path = Path(path)
        self.application_id = application_id
        self.live = live
        self.gripper = gripper or PandaGripper()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        self._step = -1
        self._closed = False
        self._object_ids: set[int] = set()
        self._live_warned = False
        self.live_flush_timeout_s = float(live_flush_timeout_s)
        self.file_flush_timeout_s = FILE_FLUSH_TIMEOUT_S
        self.failure: str | None = None
        """Why recording stopped (a write failure), or None while it works."""
        self._failure_listeners: list[Callable[[str], None]] = []
        batching = None if live else rr.ChunkBatcherConfig(flush_tick=FILE_BATCH_TICK_S)
        self.stream = rr.RecordingStream(application_id, recording_id=recording_id, batcher_config=batching)
        if live:
            grpc = rr.GrpcSink(live_url) if live_url else rr.GrpcSink()
            self.stream.set_sinks(grpc, rr.FileSink(str(self.path)))
        else:
            self.stream.save(self.path)
        self.stream.log(paths.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.stream.log(paths.WORLD, self.annotation_context(), static=True)
        self._planned_series: set[str] = set()
        """Planned joints whose series name is logged (once, static)."""
        self._robot_joints: dict[str, Any] = {}
        """Joint name -> rerun.urdf.UrdfJoint for the moving joints of the logged arm (log_robot)."""
        self._live_logged = False
        self._silhouette_logged = False

    # -- bookkeeping ---------------------------------------------------------------------------

    @property
    def step(self) -> int:
        """The current value of the ``step`` timeline (-1 before anything was logged)."""
        return self._step

    def _next_step(self) -> None:
        if self._closed:
            raise RuntimeError(f"recorder for {self.path} is closed")
        if self._step >= 0 and not self.live:
            # Everything up to the previous step reaches the disk now: a crash loses at most the
            # step in flight (a file without its footer reads back with allow_incomplete=True).
            self._flush_stream()
        self._step += 1
        self.stream.set_time("step", sequence=self._step)
        self.stream.disable_timeline("sim_time")

    def __enter__(self) -> SessionRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- blueprint -----------------------------------------------------------------------------

    @staticmethod
    def blueprint() -> rrb.Blueprint:
        return rrb.Blueprint(
            rrb.Horizontal(
                # The depth image would also be drawn in 3D (as a colour-mapped cloud) over the scene
                # cloud in the camera's colours: the 3D view leaves it out.
                rrb.Spatial3DView(origin=paths.WORLD, name="Scene", contents=[f"+ /{paths.WORLD}/**", f"- /{paths.CAMERA_DEPTH}"]),
                rrb.Vertical(
                    rrb.Spatial2DView(origin=paths.CAMERA_IMAGE, name="Camera"),
                    # Executed and planned joints in one plot: where the arm left the plan shows.
                    rrb.TimeSeriesView(
                        origin="/", name="Joints (executed, planned)",
                        contents=[f"+ /{paths.JOINTS}/**", f"+ /{paths.PLANNED_JOINTS}/**"],
                    ),
                    rrb.TimeSeriesView(origin=paths.SCORES, name="Scores"),
                    rrb.TextLogView(
                        origin="/", name="Events", contents=[f"+ /{paths.EVENTS}", f"+ /{paths.MOTION_VERDICT}"],
                    ),
                ),
                column_shares=[3, 2],
            ),
            collapse_panels=False,
        )

    @staticmethod
    def annotation_context() -> rr.AnnotationContext:
        """One colour and label per object id, the console's (:func:`core.palette.colour_for_object`)."""
        infos = [rr.AnnotationInfo(id=0, label="background", color=(0, 0, 0, 0))]
        infos += [
            rr.AnnotationInfo(id=i + CLASS_ID_OFFSET, label=f"object {i}", color=colour_for_object(i))
            for i in range(ANNOTATED_OBJECTS)
        ]
        infos.append(rr.AnnotationInfo(id=ARM_SILHOUETTE_CLASS_ID, label="arm silhouette", color=ARM_SILHOUETTE_COLOUR))
        return rr.AnnotationContext(infos)

    def send_blueprint(self) -> None:
        with self._lock:
            self.stream.send_blueprint(self.blueprint())

    # -- operator steps ------------------------------------------------------------------------

    def log_frame(self, frame: RGBDFrame) -> None:
        k = frame.intrinsics
        with self._lock:
            self._next_step()
            pose = np.asarray(frame.cam_to_world, dtype=np.float64)
            self.stream.log(
                paths.CAMERA,
                rr.Transform3D(translation=pose[:3, 3], quaternion=_quaternion(pose[:3, :3])),
                rr.Pinhole(
                    image_from_camera=k.matrix,
                    resolution=[k.width, k.height],
                    camera_xyz=rr.ViewCoordinates.RDF,
                    image_plane_distance=0.2,
                ),
            )
            self.stream.log(paths.CAMERA_IMAGE, rr.Image(np.ascontiguousarray(frame.rgb)))
            if self._live_logged:  # the pick's live feed ends where a new frame begins
                self._live_logged = False
                self.stream.log(paths.LIVE_IMAGE, rr.Clear(recursive=False))
            if self._silhouette_logged:  # drawn on the last frame: it does not fit this one
                self._silhouette_logged = False
                self.stream.log(paths.ARM_SILHOUETTE, rr.Clear(recursive=False))
            depth = np.nan_to_num(np.asarray(frame.depth, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
            self.stream.log(paths.CAMERA_DEPTH, rr.DepthImage(depth, meter=1.0))

    def log_arm_silhouette(self, mask: npt.ArrayLike | None) -> None:
        """The arm's silhouette drawn on the last logged frame (H, W bool), on that frame's step; None
        clears it (the operator turned it off)."""
        with self._lock:
            if self._closed:
                raise RuntimeError(f"recorder for {self.path} is closed")
            if mask is None:
                if self._silhouette_logged:
                    self._silhouette_logged = False
                    self.stream.log(paths.ARM_SILHOUETTE, rr.Clear(recursive=False))
                return
            classes = np.where(np.asarray(mask, dtype=bool), ARM_SILHOUETTE_CLASS_ID, 0).astype(np.uint16)
            self.stream.log(paths.ARM_SILHOUETTE, rr.SegmentationImage(classes, opacity=0.35))
            self._silhouette_logged = True

    def log_calibration(self, summary: str, camera_pose: dict[str, Any] | None = None) -> None:
        """The camera pose the session works with, once at its start (static): the operator's line
        (``summary``) and, when it was calibrated, the camera-pose file's document (residuals, date)."""
        document: dict[str, Any] = {"summary": summary, "camera_pose": camera_pose}
        payload = json.dumps(document, default=_json_default, indent=2, sort_keys=True)
        with self._lock:
            if self._closed:
                raise RuntimeError(f"recorder for {self.path} is closed")
            self.stream.log(paths.CALIBRATION, rr.TextDocument(payload, media_type="text/plain"), static=True)

    def log_query(self, text: str, parse: QueryParse | None = None) -> None:
        with self._lock:
            self._next_step()
            self.stream.log(paths.QUERY, rr.TextDocument(str(text)))
            if parse is not None:
                self.stream.log(paths.QUERY_PARSE, rr.TextDocument(parse.describe()))

    def log_detections(self, result: DetectionResult, *, object_ids: dict[int, int] | None = None) -> None:
        """One Detect's result. object_ids: proposal id -> persistent object (track) id, the id the
        console colours each object by (default: the proposal ids)."""
        ids_of = dict(object_ids or {})

        def oid(proposal_id: int) -> int:
            return int(ids_of.get(int(proposal_id), int(proposal_id)))

        with self._lock:
            self._next_step()
            detected = {d.proposal.proposal_id: d for d in result.detections}
            if result.detections:
                boxes = np.array([d.proposal.box_xyxy for d in result.detections], dtype=np.float32)
                ids = [oid(d.proposal.proposal_id) for d in result.detections]
                self.stream.log(
                    paths.DETECTIONS_2D,
                    rr.Boxes2D(
                        array=boxes,
                        array_format=rr.Box2DFormat.XYXY,
                        labels=[d.label for d in result.detections],
                        class_ids=object_class_ids(ids),
                        colors=colours_for_objects(ids),
                    ),
                )
            else:
                self.stream.log(paths.DETECTIONS_2D, rr.Clear(recursive=False))
            if result.proposals:
                height, width = result.proposals[0].mask.shape
                segmentation = np.zeros((height, width), np.uint16)
                for proposal in result.proposals:
                    segmentation[proposal.mask] = object_class_ids([oid(proposal.proposal_id)])[0]
                self.stream.log(paths.OBJECT_SEGMENTS, rr.SegmentationImage(segmentation, opacity=0.35))
            else:
                self.stream.log(paths.OBJECT_SEGMENTS, rr.Clear(recursive=False))
            points = np.asarray(result.scene_points, dtype=np.float32).reshape(-1, 3)
            if len(points):
                segment = np.asarray(result.scene_segment).reshape(-1)
                colours = np.asarray(result.scene_colors, dtype=np.uint8).reshape(-1, 3)
                if len(segment) == len(points):
                    tracks = np.array([oid(s) if s >= 0 else -1 for s in segment.tolist()], dtype=np.int64)
                    class_ids: npt.NDArray[np.uint16] | None = object_class_ids(tracks)
                else:
                    class_ids = None
                if len(colours) != len(points):  # no camera colours: the segment colours stand in
                    colours = colours_for_objects(tracks) if class_ids is not None else np.array([BACKGROUND_COLOUR])
                self.stream.log(paths.SCENE_CLOUD, rr.Points3D(points, colors=colours, class_ids=class_ids, radii=0.002))
            # objects from an earlier Detect disappear from here on
            if self._object_ids:
                self.stream.log(paths.OBJECTS, rr.Clear(recursive=True))
            self._object_ids = set()
            for proposal in result.proposals:
                pid = oid(proposal.proposal_id)
                self._object_ids.add(pid)
                detection = detected.get(proposal.proposal_id)
                label = detection.label if detection else f"object {pid}"
                color = colour_for_object(pid)
                if len(proposal.points):
                    self.stream.log(
                        paths.object_part(pid, "cloud"),
                        rr.Points3D(np.asarray(proposal.points, np.float32), colors=proposal.colors, radii=0.002),
                    )
                self.stream.log(
                    paths.object_part(pid, "box"),
                    rr.Boxes3D(
                        centers=[proposal.center],
                        half_sizes=[np.asarray(proposal.extents) / 2.0],
                        quaternions=[_quaternion(proposal.rotation)],
                        labels=[label],
                        colors=[color],
                        class_ids=object_class_ids([pid]),
                    ),
                )

    def _glyph_strips(self, candidates: Sequence[GraspCandidate]) -> tuple[list[npt.NDArray[np.float32]], list[RGB]]:
        strips: list[npt.NDArray[np.float32]] = []
        colors: list[RGB] = []
        for candidate in candidates:
            color = grasp_score_colour(candidate.score, valid=candidate.valid)
            for segment in self.gripper.glyph_lines(candidate.pose, candidate.width):
                strips.append(segment.astype(np.float32))
                colors.append(color)
        return strips, colors

    def log_grasps(self, candidates: Sequence[GraspCandidate]) -> None:
        with self._lock:
            self._next_step()
            self.stream.log(paths.CHOSEN_GRASP, rr.Clear(recursive=False))
            if not candidates:
                self.stream.log(paths.GRASP_CANDIDATES, rr.Clear(recursive=False))
                return
            strips, colors = self._glyph_strips(candidates)
            self.stream.log(paths.GRASP_CANDIDATES, rr.LineStrips3D(strips, colors=colors, radii=0.0015))

    def log_chosen_grasp(self, candidate: GraspCandidate) -> None:
        with self._lock:
            self._next_step()
            strips, _ = self._glyph_strips([candidate])
            # A short label in the view; the full summary (score parts, verdict) shows on selection.
            short = f"{candidate.approach} {candidate.score:.2f}" + ("" if candidate.valid else " refused")
            labels = [short] + [""] * (len(strips) - 1)
            self.stream.log(
                paths.CHOSEN_GRASP,
                rr.LineStrips3D(strips, colors=[CHOSEN_GRASP_COLOUR] * len(strips), radii=0.003, labels=labels,
                                show_labels=True),
                rr.AnyValues(summary=candidate.summary()),
            )

    def log_motion(self, motion: dict[str, Any], verdict: str, *, ok: bool) -> None:
        """A planned and checked motion (``pipeline.motion.MotionCheck.to_dict()``, plus what it was
        for, e.g. its grasp index) as JSON at ``plan/motion``, and its verdict in words at
        ``plan/verdict`` (level WARN when the motion was refused): each check its own step."""
        payload = json.dumps(motion, default=_json_default, sort_keys=True)
        with self._lock:
            self._next_step()
            self.stream.log(paths.PLANNED_MOTION, rr.TextDocument(payload, media_type="text/plain"))
            self.stream.log(paths.MOTION_VERDICT, rr.TextLog(str(verdict), level="INFO" if ok else "WARN"))

    def log_planned_joints(
        self,
        names: Sequence[str],
        times_s: npt.ArrayLike,
        positions: npt.ArrayLike,
        *,
        start_sim_time_s: float,
    ) -> None:
        """The planned joints (``positions`` (N, J) of ``names`` at ``times_s`` (N,) from the motion's
        start) under ``plan/joints/<name>`` on ``sim_time`` from ``start_sim_time_s`` (the executed
        pick's first step), all at the current ``step``: a replay plots them beside the executed
        joints. The plan's times leave out the gripper's closing and opening, so later phases of
        the executed pick lag the plan by that much."""
        times = np.asarray(times_s, dtype=np.float64).reshape(-1)
        q = np.asarray(positions, dtype=np.float64).reshape(len(times), -1)
        if q.shape[1] != len(names):
            raise ValueError(f"{len(names)} joint names but {q.shape[1]} planned columns")
        if not len(times):
            return
        with self._lock:
            if self._closed:
                raise RuntimeError(f"recorder for {self.path} is closed")
            sim = rr.TimeColumn("sim_time", duration=float(start_sim_time_s) + times)
            step = rr.TimeColumn("step", sequence=np.full(len(times), max(self._step, 0), dtype=np.int64))
            for column, name in enumerate(names):
                entity = paths.planned_joint_entity(name)
                if entity not in self._planned_series:
                    self._planned_series.add(entity)
                    self.stream.log(entity, rr.SeriesLines(names=f"{name} (planned)", widths=1.0), static=True)
                self.stream.send_columns(entity, indexes=[step, sim], columns=rr.Scalars.columns(scalars=q[:, column]))

    def log_joint_state(
        self,
        names: Sequence[str],
        positions: Sequence[float] | npt.NDArray[np.float64],
        sim_time_s: float,
        gripper_width: float | None = None,
        *,
        ee_position: npt.ArrayLike | None = None,
    ) -> None:
        """Joint positions at ``sim_time_s`` (timeline ``sim_time``; the ``step`` stays put).

        ee_position: end-effector position (3,) or pose (4, 4), world frame, when the caller has it.
        """
        if len(names) != len(positions):
            raise ValueError(f"{len(names)} joint names but {len(positions)} positions")
        with self._lock:
            if self._closed:
                raise RuntimeError(f"recorder for {self.path} is closed")
            self.stream.set_time("step", sequence=max(self._step, 0))
            self.stream.set_time("sim_time", duration=float(sim_time_s))
            for name, value in zip(names, positions, strict=True):
                self.stream.log(paths.joint_entity(name), rr.Scalars(float(value)))
            if gripper_width is not None:
                self.stream.log(paths.GRIPPER_WIDTH, rr.Scalars(float(gripper_width)))
            self._log_joint_transforms(names, positions)
            if ee_position is not None:
                ee = np.asarray(ee_position, dtype=np.float64)
                ee = ee[:3, 3] if ee.shape == (4, 4) else ee.reshape(3)
                self.stream.log(paths.END_EFFECTOR, rr.Points3D([ee], radii=0.01, colors=[CHOSEN_GRASP_COLOUR]))
            self.stream.disable_timeline("sim_time")

    # -- the arm, the live camera, pick results ------------------------------------------------

    def log_robot(self, urdf_path: str | Path, names: Sequence[str] = (), positions: npt.ArrayLike = ()) -> None:
        """Draw the arm in the recording from its URDF (static meshes under ``world/robot/<robot>``,
        placed at the world origin like the cell's base), then pose it at ``positions``; later
        joint states move it. Best effort: a URDF that cannot be read leaves the arm out with a
        warning, the recording goes on."""
        try:
            from rerun.urdf import UrdfTree

            display = robot_display_urdf(Path(urdf_path))
            tree = UrdfTree.from_file_path(display, entity_path_prefix=paths.ROBOT)
        except Exception as exc:  # the recording works without the arm
            warnings.warn(f"the arm is not drawn in the recording: {exc}", RuntimeWarning, stacklevel=2)
            return
        with self._lock:
            if self._closed or self.failure is not None:
                return
            self.stream.log_file_from_path(display, entity_path_prefix=paths.ROBOT, static=True)
            # The URDF's root link hangs off the entity tree at world/robot (the base is at the origin).
            self.stream.log(
                f"{paths.ROBOT}/base",
                rr.Transform3D(parent_frame=f"tf#/{paths.ROBOT}", child_frame=tree.root_link().name),
                static=True,
            )
            self._robot_joints = {j.name: j for j in tree.joints() if j.joint_type in ("revolute", "continuous", "prismatic")}
            self.stream.set_time("step", sequence=max(self._step, 0))
            self._log_joint_transforms(names, positions)

    def log_robot_pose(self, names: Sequence[str], positions: npt.ArrayLike) -> None:
        """Pose the recorded arm at the current step (e.g. back home after a new scene)."""
        with self._lock:
            if self._closed:
                raise RuntimeError(f"recorder for {self.path} is closed")
            self.stream.set_time("step", sequence=max(self._step, 0))
            self._log_joint_transforms(names, positions)

    def _log_joint_transforms(self, names: Sequence[str], positions: npt.ArrayLike) -> None:
        values = np.asarray(positions, dtype=np.float64).reshape(-1)
        for name, value in zip(names, values.tolist(), strict=False):
            joint = self._robot_joints.get(name)
            if joint is not None:
                self.stream.log(paths.ROBOT_TRANSFORMS, joint.compute_transform(float(value), clamp=False))

    def log_live_image(self, rgb: npt.ArrayLike, sim_time_s: float, resolution: tuple[int, int] | None = None) -> None:
        """A live camera frame during a pick (JPEG) at ``sim_time_s``; the ``step`` stays put.

        resolution: the camera's (width, height). A smaller preview frame is scaled up to it, so that
        it covers the camera's image (whose pinhole has that resolution) in the replay."""
        import cv2

        image = np.ascontiguousarray(np.asarray(rgb, dtype=np.uint8))
        if resolution is not None and (image.shape[1], image.shape[0]) != tuple(resolution):
            image = np.ascontiguousarray(cv2.resize(image, tuple(int(v) for v in resolution), interpolation=cv2.INTER_LINEAR))
        ok, jpeg = cv2.imencode(".jpg", image[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, LIVE_JPEG_QUALITY])
        if not ok:
            return
        with self._lock:
            if self._closed:
                raise RuntimeError(f"recorder for {self.path} is closed")
            self.stream.set_time("step", sequence=max(self._step, 0))
            self.stream.set_time("sim_time", duration=float(sim_time_s))
            self.stream.log(
                paths.LIVE_IMAGE,
                rr.EncodedImage(contents=jpeg.tobytes(), media_type="image/jpeg", draw_order=5.0),
            )
            self.stream.disable_timeline("sim_time")
            self._live_logged = True

    def log_pick_result(self, episode: int, success: bool, text: str) -> None:
        """The end of a pick, marked so a replay finds it: an event (ERROR level when it failed), a
        ``session/failures`` entry for a failed one, and ``session/scores/pick_success`` 1 / 0."""
        with self._lock:
            self._next_step()
            self.stream.log(paths.EVENTS, rr.TextLog(str(text), level="INFO" if success else "ERROR"))
            if not success:
                self.stream.log(paths.FAILURES, rr.TextLog(f"episode {episode}: {text}", level="ERROR"))
            self.stream.log(paths.PICK_SUCCESS, rr.Scalars(1.0 if success else 0.0))
            if not self.live:  # the pick's last record: on the disk now, not at the next step
                self._flush_stream()

    def log_event(self, text: str, level: str = "INFO") -> None:
        with self._lock:
            self._next_step()
            self.stream.log(paths.EVENTS, rr.TextLog(str(text), level=level))

    def log_scores(self, scores: dict[str, float]) -> None:
        """Scalars under ``session/scores/<name>`` on the current step (detection and grasp scores)."""
        with self._lock:
            if self._closed:
                raise RuntimeError(f"recorder for {self.path} is closed")
            for name, value in scores.items():
                self.stream.log(paths.score_entity(name), rr.Scalars(float(value)))

    def log_episode(self, episode: dict[str, Any]) -> None:
        """One executed pick, as JSON at ``session/episode``: what ``pick-console replay --summary``
        and :func:`recordings.read_episodes` read back."""
        payload = json.dumps(episode, default=_json_default, sort_keys=True)
        with self._lock:
            self._next_step()
            self.stream.log(paths.EPISODE, rr.TextDocument(payload, media_type="text/plain"))
            self._make_durable()

    def log_outcome(self, outcome: dict[str, Any]) -> None:
        """The outcome as JSON (numpy values and dataclasses converted) at ``session/outcome``."""
        payload = json.dumps(outcome, default=_json_default, indent=2, sort_keys=True)
        with self._lock:
            self._next_step()
            self.stream.log(paths.OUTCOME, rr.TextDocument(payload, media_type="text/plain"))

    # -- lifetime ------------------------------------------------------------------------------

    def on_failure(self, listener: Callable[[str], None]) -> None:
        """Call ``listener(reason)`` once if writing the file fails (at once if it already has)."""
        with self._lock:
            failure = self.failure
            if failure is None:
                self._failure_listeners.append(listener)
        if failure is not None:
            listener(failure)

    def _record_failure(self, reason: str) -> None:
        """Writing failed: keep the caller running, log nowhere from now on, tell the listeners."""
        if self.failure is not None:
            return
        self.failure = f"writing {self.path} failed: {reason}"
        # The file writer is dead or stuck: anything that flushes its stream (set_sinks, disconnect,
        # dropping the last reference, rerun's exit hook) would wait on it forever. Keep it alive and
        # out of the way, and log to a null sink from now on.
        dead = self.stream
        _ABANDONED_STREAMS.append((dead, dead.to_native()))
        atexit.unregister(rr.rerun_shutdown)
        self.stream = rr.RecordingStream(self.application_id, recording_id=dead.get_recording_id())
        with contextlib.suppress(Exception):
            self.stream.save(os.devnull)
        listeners, self._failure_listeners = self._failure_listeners, []
        failure = self.failure
        for listener in listeners:
            threading.Thread(target=listener, args=(failure,), name="recorder-failure", daemon=True).start()

    def _make_durable(self) -> None:
        """Flush, then fsync the file: what was logged survives a crash or a power cut."""
        if self.failure is not None or self.live:
            return
        self._flush_stream()
        if self.failure is not None:
            return
        try:
            fd = os.open(self.path, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError as exc:
            self._record_failure(f"cannot sync the file ({exc.strerror or exc})")

    def _flush_stream(self) -> None:
        if self.failure is not None:
            return
        try:
            self.stream.flush(timeout_sec=self.live_flush_timeout_s if self.live else self.file_flush_timeout_s)
        except RuntimeError as exc:  # live viewer unreachable: the file sink is still written
            if not self.live:  # file only: the file writer itself failed (disk full, size limit, ...)
                self._record_failure(str(exc))
                return
            if not self._live_warned:
                self._live_warned = True
                warnings.warn(f"live Rerun viewer unreachable, recording to file only: {exc}", RuntimeWarning,
                              stacklevel=3)

    def flush(self) -> None:
        with self._lock:
            if not self._closed:
                self._flush_stream()

    def close(self) -> None:
        """Flush and finish the file (writes its footer). Safe to call twice."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._flush_stream()
            with contextlib.suppress(RuntimeError):  # a failed file: nothing left to finish
                self.stream.disconnect()
