"""Write every step of a pick session to one Rerun recording (``.rrd``).

The recorder owns its own ``rr.RecordingStream`` (no global rerun state), so several recorders (or a
test and a console) can live in one process.

Timelines
    ``step`` (sequence): advanced by one for every logged operator step — each ``log_frame``,
    ``log_query``, ``log_detections``, ``log_grasps``, ``log_chosen_grasp``, ``log_event`` and
    ``log_outcome`` call gets its own step, so the file holds a total order of what happened.
    ``sim_time`` (duration, seconds): joint states during execution carry the simulator's clock on
    this second timeline; they share the current ``step`` value (the Execute step) rather than
    advancing it. Plot them against ``sim_time``.

Entity paths (following Rerun's example hierarchy)::

    world                                   ViewCoordinates RIGHT_HAND_Z_UP (static)
    world/camera                            Transform3D (cam_to_world) + Pinhole (camera_xyz RDF)
    world/camera/image                      Image (rgb)
    world/camera/depth                      DepthImage (meter=1)
    world/camera/image/detections           Boxes2D (labels, class ids = proposal ids)
    world/scene/cloud                       Points3D coloured by segment
    world/objects/<id>/cloud                Points3D (the object's own colours)
    world/objects/<id>/box                  Boxes3D (oriented, labelled)
    world/grasps/candidates                 LineStrips3D gripper glyphs coloured by score
    world/grasps/chosen                     LineStrips3D of the chosen glyph (labelled with its summary)
    world/robot/joints/<name>               Scalars (radians or metres)
    world/robot/gripper_width               Scalars (metres)
    world/robot/ee                          Points3D (end-effector position, when given)
    session/query                           TextDocument: the query text exactly
    session/query/parse                     TextDocument: the parse (target, relations)
    session/events                          TextLog of operator actions
    session/outcome                         TextDocument: JSON of the outcome dict

Segments, boxes and grasps take their colours from :mod:`core.palette`, as the console's GUI does.
Nothing here imports pybullet or viser; outcomes arrive as plain dicts.
"""

from __future__ import annotations

import dataclasses
import json
import threading
import warnings
from collections.abc import Sequence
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
    BACKGROUND_COLOUR,
    CHOSEN_GRASP_COLOUR,
    RGB,
    colour_for_object,
    colours_for_objects,
    grasp_score_colour,
)
from manipulation.gripper import PandaGripper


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
        self.stream = rr.RecordingStream(application_id, recording_id=recording_id)
        if live:
            grpc = rr.GrpcSink(live_url) if live_url else rr.GrpcSink()
            self.stream.set_sinks(grpc, rr.FileSink(str(self.path)))
        else:
            self.stream.save(self.path)
        self.stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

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
                rrb.Spatial3DView(origin="world", name="Scene"),
                rrb.Vertical(
                    rrb.Spatial2DView(origin="world/camera/image", name="Camera"),
                    rrb.TimeSeriesView(origin="world/robot/joints", name="Joints"),
                    rrb.TimeSeriesView(origin="session/scores", name="Scores"),
                    rrb.TextLogView(origin="session/events", name="Events"),
                ),
                column_shares=[3, 2],
            ),
            collapse_panels=False,
        )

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
                "world/camera",
                rr.Transform3D(translation=pose[:3, 3], quaternion=_quaternion(pose[:3, :3])),
                rr.Pinhole(
                    image_from_camera=k.matrix,
                    resolution=[k.width, k.height],
                    camera_xyz=rr.ViewCoordinates.RDF,
                    image_plane_distance=0.2,
                ),
            )
            self.stream.log("world/camera/image", rr.Image(np.ascontiguousarray(frame.rgb)))
            depth = np.nan_to_num(np.asarray(frame.depth, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
            self.stream.log("world/camera/depth", rr.DepthImage(depth, meter=1.0))

    def log_query(self, text: str, parse: QueryParse | None = None) -> None:
        with self._lock:
            self._next_step()
            self.stream.log("session/query", rr.TextDocument(str(text)))
            if parse is not None:
                self.stream.log("session/query/parse", rr.TextDocument(parse.describe()))

    def log_detections(self, result: DetectionResult) -> None:
        with self._lock:
            self._next_step()
            detected = {d.proposal.proposal_id: d for d in result.detections}
            if result.detections:
                boxes = np.array([d.proposal.box_xyxy for d in result.detections], dtype=np.float32)
                ids = [d.proposal.proposal_id for d in result.detections]
                self.stream.log(
                    "world/camera/image/detections",
                    rr.Boxes2D(
                        array=boxes,
                        array_format=rr.Box2DFormat.XYXY,
                        labels=[d.label for d in result.detections],
                        class_ids=ids,
                        colors=colours_for_objects(ids),
                    ),
                )
            else:
                self.stream.log("world/camera/image/detections", rr.Clear(recursive=False))
            points = np.asarray(result.scene_points, dtype=np.float32).reshape(-1, 3)
            if len(points):
                segment = np.asarray(result.scene_segment).reshape(-1)
                colors = colours_for_objects(segment) if len(segment) == len(points) else np.array(BACKGROUND_COLOUR)
                self.stream.log("world/scene/cloud", rr.Points3D(points, colors=colors, radii=0.002))
            # objects from an earlier Detect disappear from here on
            if self._object_ids:
                self.stream.log("world/objects", rr.Clear(recursive=True))
            self._object_ids = set()
            for proposal in result.proposals:
                pid = int(proposal.proposal_id)
                self._object_ids.add(pid)
                detection = detected.get(pid)
                label = detection.label if detection else f"object {pid}"
                color = colour_for_object(pid)
                base = f"world/objects/{pid}"
                if len(proposal.points):
                    self.stream.log(
                        f"{base}/cloud",
                        rr.Points3D(np.asarray(proposal.points, np.float32), colors=proposal.colors, radii=0.002),
                    )
                self.stream.log(
                    f"{base}/box",
                    rr.Boxes3D(
                        centers=[proposal.center],
                        half_sizes=[np.asarray(proposal.extents) / 2.0],
                        quaternions=[_quaternion(proposal.rotation)],
                        labels=[label],
                        colors=[color],
                        class_ids=[pid],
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
            self.stream.log("world/grasps/chosen", rr.Clear(recursive=False))
            if not candidates:
                self.stream.log("world/grasps/candidates", rr.Clear(recursive=False))
                return
            strips, colors = self._glyph_strips(candidates)
            self.stream.log("world/grasps/candidates", rr.LineStrips3D(strips, colors=colors, radii=0.0015))

    def log_chosen_grasp(self, candidate: GraspCandidate) -> None:
        with self._lock:
            self._next_step()
            strips, _ = self._glyph_strips([candidate])
            labels = [candidate.summary()] + [""] * (len(strips) - 1)
            self.stream.log(
                "world/grasps/chosen",
                rr.LineStrips3D(strips, colors=[CHOSEN_GRASP_COLOUR] * len(strips), radii=0.003, labels=labels),
            )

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
                self.stream.log(f"world/robot/joints/{name}", rr.Scalars(float(value)))
            if gripper_width is not None:
                self.stream.log("world/robot/gripper_width", rr.Scalars(float(gripper_width)))
            if ee_position is not None:
                ee = np.asarray(ee_position, dtype=np.float64)
                ee = ee[:3, 3] if ee.shape == (4, 4) else ee.reshape(3)
                self.stream.log("world/robot/ee", rr.Points3D([ee], radii=0.01, colors=[CHOSEN_GRASP_COLOUR]))
            self.stream.disable_timeline("sim_time")

    def log_event(self, text: str, level: str = "INFO") -> None:
        with self._lock:
            self._next_step()
            self.stream.log("session/events", rr.TextLog(str(text), level=level))

    def log_scores(self, scores: dict[str, float]) -> None:
        """Scalars under ``session/scores/<name>`` on the current step (detection and grasp scores)."""
        with self._lock:
            if self._closed:
                raise RuntimeError(f"recorder for {self.path} is closed")
            for name, value in scores.items():
                self.stream.log(f"session/scores/{name}", rr.Scalars(float(value)))

    def log_episode(self, episode: dict[str, Any]) -> None:
        """One executed pick, as JSON at ``session/episode``: what ``pick-console replay --summary``
        and :func:`recordings.read_episodes` read back."""
        payload = json.dumps(episode, default=_json_default, sort_keys=True)
        with self._lock:
            self._next_step()
            self.stream.log("session/episode", rr.TextDocument(payload, media_type="text/plain"))

    def log_outcome(self, outcome: dict[str, Any]) -> None:
        """The outcome as JSON (numpy values and dataclasses converted) at ``session/outcome``."""
        payload = json.dumps(outcome, default=_json_default, indent=2, sort_keys=True)
        with self._lock:
            self._next_step()
            self.stream.log("session/outcome", rr.TextDocument(payload, media_type="text/plain"))

    # -- lifetime ------------------------------------------------------------------------------

    def _flush_stream(self) -> None:
        try:
            self.stream.flush(timeout_sec=self.live_flush_timeout_s if self.live else 1e38)
        except RuntimeError as exc:  # live viewer unreachable: the file sink is still written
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
            self.stream.disconnect()
