"""Project types <-> ROS 2 messages (rclpy message classes): frames, poses, detections, clouds, markers.

Conventions (see :mod:`ros.names`): world frame +Z up, metres; the camera frame is the OpenCV optical
frame. Detections, object clouds and markers carry the header of the image they were found in, so their
3D parts are expressed in that image's (camera) frame; ``world_to_camera`` takes the detector's
world-frame output there. A 2D box is its pixel rectangle [x0, x1) x [y0, y1) written as centre
((x0 + x1) / 2, (y0 + y1) / 2) and size (x1 - x0, y1 - y0), the convention of the Rerun recording.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from typing import get_args

import numpy as np
import numpy.typing as npt
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseWithCovariance, Quaternion, Transform, TransformStamped, Vector3
from sensor_msgs.msg import CameraInfo, Image, PointCloud2, PointField
from std_msgs.msg import ColorRGBA, Header
from vision_msgs.msg import (
    BoundingBox2D,
    BoundingBox3D,
    Detection2D,
    Detection2DArray,
    Detection3D,
    Detection3DArray,
    ObjectHypothesis,
    ObjectHypothesisWithPose,
    Point2D,
    Pose2D,
)
from visualization_msgs.msg import Marker, MarkerArray

from core.cell import Box, Fixture, FixtureKind
from core.detection import DetectionResult
from core.frames import CameraIntrinsics, RGBDFrame
from core.geometry import matrix_to_quat_xyzw, pose_matrix, quat_xyzw_to_matrix
from core.palette import colour_for_object
from ros.names import FIXTURE_NAMESPACE, REGION_NAMESPACE, SOLID_NAMESPACE, WORLD_FRAME

FloatArray = npt.NDArray[np.float64]

MIN_VALID_DEPTH_FRACTION = 0.01
"""A depth image with fewer finite, positive pixels than this is refused (NaN depth, a dead sensor)."""


class FrameError(ValueError):
    """Messages that cannot make an RGB-D frame (no camera info, sizes that differ, no valid depth...)."""


# ---------------------------------------------------------------------------------------------- time
def to_stamp(ns: int) -> Time:
    ns = int(ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def make_header(ns: int, frame_id: str) -> Header:
    return Header(stamp=to_stamp(ns), frame_id=frame_id)


# ---------------------------------------------------------------------------------------------- poses
def pose_msg(matrix: npt.ArrayLike) -> Pose:
    m = np.asarray(matrix, dtype=np.float64)
    x, y, z, w = (float(v) for v in matrix_to_quat_xyzw(m[:3, :3]))
    t = m[:3, 3]
    return Pose(position=Point(x=float(t[0]), y=float(t[1]), z=float(t[2])), orientation=Quaternion(x=x, y=y, z=z, w=w))


def matrix_from_pose(pose: Pose) -> FloatArray:
    q = pose.orientation
    out = np.eye(4)
    out[:3, :3] = quat_xyzw_to_matrix([q.x, q.y, q.z, q.w])
    out[:3, 3] = [pose.position.x, pose.position.y, pose.position.z]
    return out


def transform_stamped(matrix: npt.ArrayLike, parent: str, child: str, ns: int) -> TransformStamped:
    pose = pose_msg(matrix)
    p = pose.position
    return TransformStamped(
        header=make_header(ns, parent),
        child_frame_id=child,
        transform=Transform(translation=Vector3(x=p.x, y=p.y, z=p.z), rotation=pose.orientation),
    )


def matrix_from_transform(transform: Transform) -> FloatArray:
    t, q = transform.translation, transform.rotation
    out = np.eye(4)
    out[:3, :3] = quat_xyzw_to_matrix([q.x, q.y, q.z, q.w])
    out[:3, 3] = [t.x, t.y, t.z]
    return out


def _finite_pose(matrix: FloatArray) -> bool:
    return bool(np.all(np.isfinite(matrix))) and abs(float(np.linalg.det(matrix[:3, :3])) - 1.0) < 1e-3


# ---------------------------------------------------------------------------------------------- images
def rgb_image(rgb: npt.NDArray[np.uint8], header: Header) -> Image:
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    h, w = rgb.shape[:2]
    return Image(header=header, height=h, width=w, encoding="rgb8", is_bigendian=0, step=w * 3, data=rgb.tobytes())


def depth_image(depth: npt.NDArray[np.float32], header: Header) -> Image:
    """32FC1 metric depth; NaN where unknown (the REP 118 convention)."""
    depth = np.ascontiguousarray(depth, dtype="<f4")
    h, w = depth.shape[:2]
    return Image(header=header, height=h, width=w, encoding="32FC1", is_bigendian=0, step=w * 4, data=depth.tobytes())


def _rows(msg: Image, bytes_per_pixel: int) -> npt.NDArray[np.uint8]:
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h <= 0 or w <= 0:
        raise FrameError(f"image has no pixels ({w}x{h})")
    row = w * bytes_per_pixel
    if step < row:
        raise FrameError(f"image step {step} is shorter than a row of {w} pixels ({row} bytes)")
    data = np.frombuffer(memoryview(msg.data), dtype=np.uint8)
    if data.size < step * h:
        raise FrameError(f"image data holds {data.size} bytes, {step * h} expected for {w}x{h} (step {step})")
    return data[: step * h].reshape(h, step)[:, :row]


_RGB_LAYOUTS = {"rgb8": (3, (0, 1, 2)), "bgr8": (3, (2, 1, 0)), "rgba8": (4, (0, 1, 2)), "bgra8": (4, (2, 1, 0))}


def decode_rgb(msg: Image) -> npt.NDArray[np.uint8]:
    """(H, W, 3) uint8 RGB from rgb8 / bgr8 / rgba8 / bgra8 / mono8."""
    encoding = str(msg.encoding).lower()
    if encoding == "mono8":
        gray = _rows(msg, 1).reshape(int(msg.height), int(msg.width))
        return np.repeat(gray[:, :, None], 3, axis=2)
    if encoding not in _RGB_LAYOUTS:
        raise FrameError(f"unsupported colour encoding '{msg.encoding}' (rgb8, bgr8, rgba8, bgra8 or mono8)")
    channels, order = _RGB_LAYOUTS[encoding]
    pixels = _rows(msg, channels).reshape(int(msg.height), int(msg.width), channels)
    return np.ascontiguousarray(pixels[:, :, list(order)])


def decode_depth(msg: Image) -> npt.NDArray[np.float32]:
    """(H, W) float32 metres from 32FC1 (metres) or 16UC1 / mono16 (millimetres, 0 = unknown); NaN where unknown."""
    encoding = str(msg.encoding).upper()
    big = bool(msg.is_bigendian)
    h, w = int(msg.height), int(msg.width)
    if encoding == "32FC1":
        raw = _rows(msg, 4).reshape(h, w * 4)
        depth = np.ascontiguousarray(raw).view(">f4" if big else "<f4").reshape(h, w).astype(np.float32)
    elif encoding in ("16UC1", "MONO16"):
        raw = _rows(msg, 2).reshape(h, w * 2)
        mm = np.ascontiguousarray(raw).view(">u2" if big else "<u2").reshape(h, w)
        depth = mm.astype(np.float32) / 1000.0
        depth[mm == 0] = np.nan
    else:
        raise FrameError(f"unsupported depth encoding '{msg.encoding}' (32FC1 metres, or 16UC1 millimetres)")
    return depth


def camera_info(intrinsics: CameraIntrinsics, header: Header) -> CameraInfo:
    k = intrinsics
    return CameraInfo(
        header=header,
        height=k.height,
        width=k.width,
        distortion_model="plumb_bob",
        d=[0.0] * 5,
        k=[k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
        r=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p=[k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    )


def intrinsics_from_info(msg: CameraInfo) -> CameraIntrinsics:
    k = [float(v) for v in msg.k]
    fx, cx, fy, cy = k[0], k[2], k[4], k[5]
    if not all(np.isfinite([fx, fy, cx, cy])) or fx <= 0.0 or fy <= 0.0:
        raise FrameError(f"camera info has no valid intrinsics (K = {k}): is the camera calibrated?")
    return CameraIntrinsics(int(msg.width), int(msg.height), fx, fy, cx, cy)


def assemble_frame(
    rgb_msg: Image,
    depth_msg: Image,
    info_msg: CameraInfo | None,
    cam_to_world: FloatArray | None,
    *,
    min_valid_depth: float = MIN_VALID_DEPTH_FRACTION,
) -> RGBDFrame:
    """One RGB-D frame from a synchronised image pair, the camera info and the camera's world pose.

    Raises :class:`FrameError` saying what is wrong: no camera info, no camera pose, sizes that differ,
    an encoding we do not read, or a depth image without valid pixels (all NaN, zero or infinite).
    """
    if info_msg is None:
        raise FrameError("no camera info received yet")
    if cam_to_world is None:
        raise FrameError(f"no camera pose for frame '{rgb_msg.header.frame_id}' in '{WORLD_FRAME}' yet")
    if not _finite_pose(cam_to_world):
        raise FrameError("the camera pose is not a finite rigid transform")
    sizes = {
        "image": (int(rgb_msg.width), int(rgb_msg.height)),
        "depth": (int(depth_msg.width), int(depth_msg.height)),
        "camera info": (int(info_msg.width), int(info_msg.height)),
    }
    if len(set(sizes.values())) > 1:
        described = ", ".join(f"{name} {w}x{h}" for name, (w, h) in sizes.items())
        raise FrameError(f"image sizes differ ({described}): depth must be registered to the colour image")
    intrinsics = intrinsics_from_info(info_msg)
    rgb = decode_rgb(rgb_msg)
    depth = decode_depth(depth_msg)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(depth) & (depth > 0.0)
    fraction = float(valid.mean())
    if fraction < min_valid_depth:
        raise FrameError(
            f"depth has {fraction:.1%} valid pixels (NaN, zero or infinite elsewhere; at least "
            f"{min_valid_depth:.0%} needed)"
        )
    depth = np.where(valid, depth, np.float32(np.nan)).astype(np.float32)
    ns = stamp_ns(rgb_msg.header.stamp)
    return RGBDFrame(
        rgb=rgb,
        depth=depth,
        intrinsics=intrinsics,
        cam_to_world=np.asarray(cam_to_world, dtype=np.float64),
        timestamp_s=ns / 1e9,
        meta={"source": "ros", "frame_id": str(rgb_msg.header.frame_id), "stamp_ns": str(ns)},
    )


# ---------------------------------------------------------------------------------------------- clouds
_CLOUD_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4"), ("object_id", "<i4")])


def pointcloud2(
    points: npt.ArrayLike,
    colors: npt.ArrayLike | None,
    header: Header,
    object_ids: npt.ArrayLike | None = None,
) -> PointCloud2:
    """An unordered cloud with fields x, y, z (float32), rgb (packed 0x00RRGGBB, the RViz convention)
    and object_id (int32, -1 where none)."""
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    n = len(pts)
    cloud = np.zeros(n, dtype=_CLOUD_DTYPE)
    cloud["x"], cloud["y"], cloud["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    if colors is not None and n:
        c = np.asarray(colors, dtype=np.uint32).reshape(-1, 3)
        cloud["rgb"] = (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]
    cloud["object_id"] = -1 if object_ids is None else np.asarray(object_ids, dtype=np.int32).reshape(-1)
    fields = [
        PointField(name="x", offset=0, datatype=PointField.FLOAT32, count=1),
        PointField(name="y", offset=4, datatype=PointField.FLOAT32, count=1),
        PointField(name="z", offset=8, datatype=PointField.FLOAT32, count=1),
        # RViz reads 'rgb' as a float32 holding the packed bytes
        PointField(name="rgb", offset=12, datatype=PointField.FLOAT32, count=1),
        PointField(name="object_id", offset=16, datatype=PointField.INT32, count=1),
    ]
    return PointCloud2(
        header=header,
        height=1,
        width=n,
        fields=fields,
        is_bigendian=sys.byteorder == "big",
        point_step=_CLOUD_DTYPE.itemsize,
        row_step=_CLOUD_DTYPE.itemsize * n,
        data=cloud.tobytes(),
        is_dense=True,
    )


def read_pointcloud2(msg: PointCloud2) -> tuple[FloatArray, npt.NDArray[np.uint8], npt.NDArray[np.int32]]:
    """(points (N, 3), colours (N, 3) uint8, object ids (N,)) of a cloud written by :func:`pointcloud2`."""
    names = [f.name for f in msg.fields]
    if names[:5] != ["x", "y", "z", "rgb", "object_id"] or int(msg.point_step) != _CLOUD_DTYPE.itemsize:
        raise ValueError(f"not a pick-console cloud (fields {names}, point step {msg.point_step})")
    cloud = np.frombuffer(memoryview(msg.data), dtype=_CLOUD_DTYPE)
    points = np.stack([cloud["x"], cloud["y"], cloud["z"]], axis=1).astype(np.float64)
    rgb = cloud["rgb"]
    colors = np.stack([(rgb >> 16) & 0xFF, (rgb >> 8) & 0xFF, rgb & 0xFF], axis=1).astype(np.uint8)
    return points, colors, cloud["object_id"].astype(np.int32)


# ---------------------------------------------------------------------------------------------- detections
def _hypothesis(class_id: str, score: float, pose: Pose) -> ObjectHypothesisWithPose:
    return ObjectHypothesisWithPose(
        hypothesis=ObjectHypothesis(class_id=class_id, score=float(score)), pose=PoseWithCovariance(pose=pose)
    )


def detection_arrays(
    result: DetectionResult, header: Header, world_to_camera: npt.ArrayLike
) -> tuple[Detection2DArray, Detection3DArray]:
    """vision_msgs arrays of the result's detections (best first): the query as class id, the calibrated
    score, the 2D box in pixels, the oriented 3D box from the object's cloud in the header's frame."""
    w2c = np.asarray(world_to_camera, dtype=np.float64)
    list2d: list[Detection2D] = []
    list3d: list[Detection3D] = []
    for detection in result.detections:
        proposal = detection.proposal
        box_world = np.eye(4)
        box_world[:3, :3] = np.asarray(proposal.rotation, dtype=np.float64)
        box_world[:3, 3] = np.asarray(proposal.center, dtype=np.float64)
        box_pose = pose_msg(w2c @ box_world)
        hypothesis = _hypothesis(detection.query, detection.score, box_pose)
        x0, y0, x1, y1 = (float(v) for v in proposal.box_xyxy)
        list2d.append(
            Detection2D(
                header=header,
                results=[hypothesis],
                bbox=BoundingBox2D(
                    center=Pose2D(position=Point2D(x=(x0 + x1) / 2.0, y=(y0 + y1) / 2.0), theta=0.0),
                    size_x=x1 - x0,
                    size_y=y1 - y0,
                ),
                id=str(proposal.proposal_id),
            )
        )
        ex, ey, ez = (float(v) for v in proposal.extents)
        list3d.append(
            Detection3D(
                header=header,
                results=[hypothesis],
                bbox=BoundingBox3D(center=box_pose, size=Vector3(x=ex, y=ey, z=ez)),
                id=str(proposal.proposal_id),
            )
        )
    return Detection2DArray(header=header, detections=list2d), Detection3DArray(header=header, detections=list3d)


def objects_cloud(result: DetectionResult, header: Header, world_to_camera: npt.ArrayLike) -> PointCloud2:
    """The detected objects' clouds (their own colours, object_id = proposal id) in the header's frame."""
    w2c = np.asarray(world_to_camera, dtype=np.float64)
    points, colors, ids = [], [], []
    for detection in result.detections:
        proposal = detection.proposal
        pts = np.asarray(proposal.points, dtype=np.float64).reshape(-1, 3)
        if not len(pts):
            continue
        points.append(pts @ w2c[:3, :3].T + w2c[:3, 3])
        colors.append(np.asarray(proposal.colors, dtype=np.uint8).reshape(-1, 3))
        ids.append(np.full(len(pts), int(proposal.proposal_id), dtype=np.int32))
    if not points:
        return pointcloud2(np.zeros((0, 3)), None, header)
    return pointcloud2(np.concatenate(points), np.concatenate(colors), header, np.concatenate(ids))


def _rgba(rgb: Sequence[int], alpha: float) -> ColorRGBA:
    r, g, b = (float(v) / 255.0 for v in rgb[:3])
    return ColorRGBA(r=r, g=g, b=b, a=float(alpha))


def _delete_all(header: Header) -> Marker:
    return Marker(header=header, action=Marker.DELETEALL)


def detection_markers(result: DetectionResult, header: Header, world_to_camera: npt.ArrayLike) -> MarkerArray:
    """RViz / Foxglove markers: each detection's 3D box (its palette colour) and a label above it.
    Starts with DELETEALL so boxes of an earlier frame disappear."""
    w2c = np.asarray(world_to_camera, dtype=np.float64)
    markers = [_delete_all(header)]
    for index, detection in enumerate(result.detections):
        proposal = detection.proposal
        pid = int(proposal.proposal_id)
        box_world = np.eye(4)
        box_world[:3, :3] = np.asarray(proposal.rotation, dtype=np.float64)
        box_world[:3, 3] = np.asarray(proposal.center, dtype=np.float64)
        colour = colour_for_object(pid)
        ex, ey, ez = (float(v) for v in proposal.extents)
        markers.append(
            Marker(
                header=header, ns="detections", id=2 * index, type=Marker.CUBE, action=Marker.ADD,
                pose=pose_msg(w2c @ box_world), scale=Vector3(x=ex, y=ey, z=ez), color=_rgba(colour, 0.45),
            )
        )
        label_world = np.eye(4)
        label_world[:3, 3] = np.asarray(proposal.center, dtype=np.float64) + np.array([0.0, 0.0, ez / 2.0 + 0.03])
        markers.append(
            Marker(
                header=header, ns="detections", id=2 * index + 1, type=Marker.TEXT_VIEW_FACING,
                action=Marker.ADD, pose=pose_msg(w2c @ label_world), scale=Vector3(x=0.0, y=0.0, z=0.025),
                color=_rgba(colour, 1.0), text=f"{detection.query} {detection.score:.2f}",
            )
        )
    return MarkerArray(markers=markers)


# ---------------------------------------------------------------------------------------------- fixtures
def fixture_markers(
    boxes: Sequence[Box], regions: Mapping[str, Box], ns: int, solids: Sequence[Fixture] = ()
) -> MarkerArray:
    """The cell's fixture boxes (namespace 'fixture'), named regions (namespace 'region', the name in
    ``text``) and solid fixtures (namespace 'solid', ``kind:name`` in ``text``: what motion keeps clear
    of) as world-frame axis-aligned CUBE markers."""
    header = make_header(ns, WORLD_FRAME)
    markers = [_delete_all(header)]

    def cube(namespace: str, index: int, lo: Sequence[float], hi: Sequence[float], text: str, alpha: float) -> Marker:
        lo_a, hi_a = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        centre, size = (lo_a + hi_a) / 2.0, np.maximum(hi_a - lo_a, 1e-6)
        return Marker(
            header=header, ns=namespace, id=index, type=Marker.CUBE, action=Marker.ADD,
            pose=pose_msg(pose_matrix(centre)),
            scale=Vector3(x=float(size[0]), y=float(size[1]), z=float(size[2])),
            color=ColorRGBA(r=0.6, g=0.6, b=0.6, a=alpha), text=text,
        )

    for index, (lo, hi) in enumerate(boxes):
        markers.append(cube(FIXTURE_NAMESPACE, index, lo, hi, "", 0.15))
    for index, (name, (lo, hi)) in enumerate(sorted(regions.items())):
        markers.append(cube(REGION_NAMESPACE, index, lo, hi, name, 0.05))
    for index, fixture in enumerate(solids):
        markers.append(cube(SOLID_NAMESPACE, index, fixture.lo, fixture.hi, f"{fixture.kind}:{fixture.name}", 0.0))
    return MarkerArray(markers=markers)


def solids_from_fixture_markers(msg: MarkerArray) -> tuple[Fixture, ...]:
    """The solid fixtures of a :func:`fixture_markers` array (unknown kinds are skipped)."""
    out: list[Fixture] = []
    for marker in msg.markers:
        if marker.action != Marker.ADD or marker.type != Marker.CUBE or marker.ns != SOLID_NAMESPACE:
            continue
        kind, _, name = str(marker.text).partition(":")
        if kind not in get_args(FixtureKind) or not name:
            continue
        p, s = marker.pose.position, marker.scale
        lo = (p.x - s.x / 2.0, p.y - s.y / 2.0, p.z - s.z / 2.0)
        hi = (p.x + s.x / 2.0, p.y + s.y / 2.0, p.z + s.z / 2.0)
        out.append(Fixture(name=name, kind=kind, lo=lo, hi=hi))  # type: ignore[arg-type]  # checked above
    return tuple(out)


def boxes_from_fixture_markers(msg: MarkerArray) -> tuple[tuple[Box, ...], dict[str, Box]]:
    """(fixture boxes, named regions) from a :func:`fixture_markers` array (world frame, axis-aligned)."""
    boxes: list[Box] = []
    regions: dict[str, Box] = {}
    for marker in msg.markers:
        if marker.action != Marker.ADD or marker.type != Marker.CUBE:
            continue
        p, s = marker.pose.position, marker.scale
        lo = (p.x - s.x / 2.0, p.y - s.y / 2.0, p.z - s.z / 2.0)
        hi = (p.x + s.x / 2.0, p.y + s.y / 2.0, p.z + s.z / 2.0)
        if marker.ns == FIXTURE_NAMESPACE:
            boxes.append((lo, hi))
        elif marker.ns == REGION_NAMESPACE and marker.text:
            regions[str(marker.text)] = (lo, hi)
    return tuple(boxes), regions


def frame_to_messages(frame: RGBDFrame, ns: int, frame_id: str) -> tuple[Image, Image, CameraInfo]:
    """(rgb8 image, 32FC1 depth, camera info) of a frame, all with one header."""
    header = make_header(ns, frame_id)
    return rgb_image(frame.rgb, header), depth_image(frame.depth, header), camera_info(frame.intrinsics, header)
