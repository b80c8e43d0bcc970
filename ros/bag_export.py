"""A session recording (``.rrd``) as a ROS 2 bag in MCAP storage (``pick-console export FILE.rrd --bag OUT``).

Pure Python: ``rosbags`` writes the bag (no rclpy needed) with the ROS 2 kilted type store plus the
vision_msgs subset defined in ``ros/interfaces/vision_msgs`` (the same definitions the build script
generates, so the type hashes match upstream's). Every message is stamped with the row's ``log_time``
(wall clock when it was logged), in the header and as the bag time.

Topics (recording entity -> bag topic, type):

=====================================  ==============================================  =============================
``world/camera`` (Transform3D)         ``/tf``                                          tf2_msgs/TFMessage
``world/camera`` (Transform3D)         ``/camera/pose``                                 geometry_msgs/PoseStamped
``world/camera`` (Pinhole)             ``/camera/color/camera_info``                    sensor_msgs/CameraInfo
``world/camera/image``                 ``/camera/color/image_raw``                      sensor_msgs/Image (rgb8)
``world/camera/depth``                 ``/camera/aligned_depth_to_color/image_raw``     sensor_msgs/Image (32FC1)
``world/camera/image/detections``      ``/detect/detections``                           vision_msgs/Detection2DArray
``world/objects/<id>/box``             ``/detect/detections_3d``                        vision_msgs/Detection3DArray
``world/objects/<id>/cloud``           ``/detect/objects``                              sensor_msgs/PointCloud2
``world/scene/cloud``                  ``/scene/points``                                sensor_msgs/PointCloud2
``world/robot/joints/<name>``          ``/joint_states``                                sensor_msgs/JointState
``session/query``, ``session/events``  ``/session/query``, ``/session/events``          std_msgs/String
``session/outcome``, ``session/episode`` ``/session/outcome``, ``/session/episode``     std_msgs/String (JSON)
=====================================  ==============================================  =============================

3D data stays in the recording's world frame (``world``); images and camera info are in
``camera_color_optical_frame``, placed by ``/tf``. Detections' class id is the query, their score the
calibrated score (both parsed from the recorded label "<query> <score>"); an object box that was not a
detection has class id "" and score 0.
"""

from __future__ import annotations

import shutil
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from recordings import RecordingError, paths
from ros.names import CAMERA_FRAME, WORLD_FRAME

INTERFACES = Path(__file__).resolve().parent / "interfaces"

TOPICS: dict[str, str] = {
    "/tf": "tf2_msgs/msg/TFMessage",
    "/camera/pose": "geometry_msgs/msg/PoseStamped",
    "/camera/color/camera_info": "sensor_msgs/msg/CameraInfo",
    "/camera/color/image_raw": "sensor_msgs/msg/Image",
    "/camera/aligned_depth_to_color/image_raw": "sensor_msgs/msg/Image",
    "/detect/detections": "vision_msgs/msg/Detection2DArray",
    "/detect/detections_3d": "vision_msgs/msg/Detection3DArray",
    "/detect/objects": "sensor_msgs/msg/PointCloud2",
    "/scene/points": "sensor_msgs/msg/PointCloud2",
    "/joint_states": "sensor_msgs/msg/JointState",
    "/session/query": "std_msgs/msg/String",
    "/session/events": "std_msgs/msg/String",
    "/session/outcome": "std_msgs/msg/String",
    "/session/episode": "std_msgs/msg/String",
}
"""Every topic the export can write, with its type."""

_TEXT_TOPICS = {entity: "/" + entity for entity in (paths.QUERY, paths.EVENTS, paths.OUTCOME, paths.EPISODE)}


class BagExportError(ValueError):
    """The bag cannot be written (the output exists, or the recording holds nothing to export)."""


def typestore() -> Any:
    """rosbags' ROS 2 kilted type store with our vision_msgs subset registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_KILTED)
    extra: dict[str, Any] = {}
    for path in sorted((INTERFACES / "vision_msgs" / "msg").glob("*.msg")):
        extra.update(get_types_from_msg(path.read_text(), f"vision_msgs/msg/{path.stem}"))
    store.register(extra)
    return store


# ---------------------------------------------------------------------------------------------- reading
@dataclass
class _Row:
    entity: str
    log_ns: int
    step: int
    sim_time_ns: int | None
    columns: dict[str, Any]


def _rows(path: Path) -> Iterator[_Row]:
    """Every non-static row of the recording, with its components as pyarrow scalars."""
    import pyarrow as pa
    import rerun.chunk as rrc

    try:
        reader = rrc.RrdReader(path)
        stores = reader.recordings()
        if not stores:
            raise RecordingError(f"{path} holds no recording")
        chunks = list(reader.stream(store=stores[0]).to_chunks())
    except RecordingError:
        raise
    except Exception as exc:
        raise RecordingError(f"cannot read recording {path}: {exc}") from exc
    for chunk in chunks:
        entity = chunk.entity_path.lstrip("/")
        if entity.startswith("__") or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if "log_time" not in names:
            continue
        log_ns = batch.column("log_time").cast(pa.int64()).to_pylist()
        steps = batch.column("step").to_pylist() if "step" in names else [0] * batch.num_rows
        sim = batch.column("sim_time").cast(pa.int64()).to_pylist() if "sim_time" in names else [None] * batch.num_rows
        components = [n for n in names if ":" in n]
        for i in range(batch.num_rows):
            yield _Row(entity, int(log_ns[i]), int(steps[i] or 0), sim[i], {n: batch.column(n)[i] for n in components})


def _values(scalar: Any) -> Any:
    """The row's component batch (a pyarrow Array), or None when the component is absent in this row."""
    return None if scalar is None or not scalar.is_valid else scalar.values


def _floats(scalar: Any, width: int) -> npt.NDArray[np.float64] | None:
    values = _values(scalar)
    if values is None or len(values) == 0:
        return None
    flat = values.flatten() if hasattr(values, "flatten") else values
    return np.asarray(flat.to_numpy(zero_copy_only=False), dtype=np.float64).reshape(-1, width)


def _strings(scalar: Any) -> list[str]:
    values = _values(scalar)
    return [] if values is None else [str(v) for v in values.to_pylist()]


def _buffer(scalar: Any) -> npt.NDArray[np.uint8] | None:
    values = _values(scalar)
    if values is None or len(values) == 0:
        return None
    return np.asarray(values[0].values.to_numpy(zero_copy_only=False), dtype=np.uint8)


def _image_format(scalar: Any) -> dict[str, Any] | None:
    values = _values(scalar)
    return None if values is None or len(values) == 0 else dict(values[0].as_py())


def _colours(scalar: Any, n: int) -> npt.NDArray[np.uint8]:
    values = _values(scalar)
    packed = np.asarray(values.to_numpy(zero_copy_only=False), dtype=np.uint32) if values is not None else np.zeros(0, np.uint32)
    if len(packed) == 1 and n > 1:
        packed = np.repeat(packed, n)
    if len(packed) != n:
        return np.full((n, 3), 128, np.uint8)
    return np.stack([(packed >> 24) & 0xFF, (packed >> 16) & 0xFF, (packed >> 8) & 0xFF], axis=1).astype(np.uint8)


def _label(text: str) -> tuple[str, float]:
    """'red cube 0.93' -> ('red cube', 0.93); 'object 3' (not a detection) -> ('', 0.0)."""
    head, _, tail = text.rpartition(" ")
    try:
        score = float(tail)
    except ValueError:
        return "", 0.0
    if not head or "." not in tail:
        return "", 0.0
    return head, score


# ---------------------------------------------------------------------------------------------- writing
class _Builder:
    """Builds rosbags message objects from recording rows."""

    def __init__(self, store: Any) -> None:
        self.store = store
        self.t = store.types

    def header(self, ns: int, frame_id: str) -> Any:
        return self.t["std_msgs/msg/Header"](
            stamp=self.t["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000),
            frame_id=frame_id,
        )

    def pose(self, position: npt.ArrayLike, quat_xyzw: npt.ArrayLike) -> Any:
        p, q = np.asarray(position, dtype=np.float64), np.asarray(quat_xyzw, dtype=np.float64)
        return self.t["geometry_msgs/msg/Pose"](
            position=self.t["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
            orientation=self.t["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
        )

    def vector(self, v: npt.ArrayLike) -> Any:
        a = np.asarray(v, dtype=np.float64)
        return self.t["geometry_msgs/msg/Vector3"](x=float(a[0]), y=float(a[1]), z=float(a[2]))

    def string(self, text: str) -> Any:
        return self.t["std_msgs/msg/String"](data=text)

    def image(self, ns: int, pixels: npt.NDArray[Any], encoding: str) -> Any:
        h, w = pixels.shape[:2]
        data = np.frombuffer(np.ascontiguousarray(pixels).tobytes(), dtype=np.uint8)
        return self.t["sensor_msgs/msg/Image"](
            header=self.header(ns, CAMERA_FRAME), height=h, width=w, encoding=encoding, is_bigendian=0,
            step=data.size // h, data=data,
        )

    def camera_info(self, ns: int, k: npt.NDArray[np.float64], width: int, height: int) -> Any:
        fx, fy, cx, cy = float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
        t = self.t
        return t["sensor_msgs/msg/CameraInfo"](
            header=self.header(ns, CAMERA_FRAME), height=height, width=width, distortion_model="plumb_bob",
            d=np.zeros(5), k=np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], dtype=np.float64),
            r=np.eye(3).reshape(-1), p=np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], dtype=np.float64),
            binning_x=0, binning_y=0,
            roi=t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
        )

    def cloud(self, ns: int, points: npt.NDArray[np.float64], colours: npt.NDArray[np.uint8], ids: npt.NDArray[np.int32]) -> Any:
        dtype = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4"), ("object_id", "<i4")])
        data = np.zeros(len(points), dtype=dtype)
        data["x"], data["y"], data["z"] = points[:, 0], points[:, 1], points[:, 2]
        c = colours.astype(np.uint32)
        data["rgb"] = (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]
        data["object_id"] = ids
        field = self.t["sensor_msgs/msg/PointField"]
        fields = [
            field(name="x", offset=0, datatype=7, count=1),
            field(name="y", offset=4, datatype=7, count=1),
            field(name="z", offset=8, datatype=7, count=1),
            field(name="rgb", offset=12, datatype=7, count=1),
            field(name="object_id", offset=16, datatype=5, count=1),
        ]
        return self.t["sensor_msgs/msg/PointCloud2"](
            header=self.header(ns, WORLD_FRAME), height=1, width=len(points), fields=fields, is_bigendian=False,
            point_step=dtype.itemsize, row_step=dtype.itemsize * len(points),
            data=np.frombuffer(data.tobytes(), dtype=np.uint8), is_dense=True,
        )

    def hypothesis(self, class_id: str, score: float, pose: Any) -> Any:
        t = self.t
        return t["vision_msgs/msg/ObjectHypothesisWithPose"](
            hypothesis=t["vision_msgs/msg/ObjectHypothesis"](class_id=class_id, score=float(score)),
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        )


def _identity_pose(builder: _Builder) -> Any:
    return builder.pose([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])


def export_bag(rrd_path: str | Path, bag_path: str | Path, *, overwrite: bool = False) -> dict[str, int]:
    """Write the recording as an MCAP ROS 2 bag; returns the number of messages per topic."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    rrd_path, bag_path = Path(rrd_path), Path(bag_path)
    if not rrd_path.is_file():
        raise RecordingError(f"recording not found: {rrd_path}")
    if bag_path.exists():
        if not overwrite:
            raise BagExportError(f"{bag_path} exists (pass --overwrite to replace it)")
        shutil.rmtree(bag_path) if bag_path.is_dir() else bag_path.unlink()
    store = typestore()
    b = _Builder(store)
    out: list[tuple[int, int, str, Any]] = []  # (ns, order, topic, message)

    def emit(ns: int, topic: str, msg: Any) -> None:
        out.append((ns, len(out), topic, msg))

    joints: dict[tuple[int, int], dict[str, float]] = defaultdict(dict)
    joint_ns: dict[tuple[int, int], int] = {}
    objects: dict[int, list[tuple[str, _Row]]] = defaultdict(list)  # step -> (kind, row)

    for row in _rows(rrd_path):
        c, ns, entity = row.columns, row.log_ns, row.entity
        if entity == paths.CAMERA:
            translation = _floats(c.get("Transform3D:translation"), 3)
            quat = _floats(c.get("Transform3D:quaternion"), 4)
            if translation is not None and quat is not None:
                t = b.t
                transform = t["geometry_msgs/msg/TransformStamped"](
                    header=b.header(ns, WORLD_FRAME), child_frame_id=CAMERA_FRAME,
                    transform=t["geometry_msgs/msg/Transform"](
                        translation=b.vector(translation[0]),
                        rotation=t["geometry_msgs/msg/Quaternion"](*(float(v) for v in quat[0])),
                    ),
                )
                emit(ns, "/tf", t["tf2_msgs/msg/TFMessage"](transforms=[transform]))
                emit(ns, "/camera/pose", t["geometry_msgs/msg/PoseStamped"](
                    header=b.header(ns, WORLD_FRAME), pose=b.pose(translation[0], quat[0])))
            k = _floats(c.get("Pinhole:image_from_camera"), 9)
            resolution = _floats(c.get("Pinhole:resolution"), 2)
            if k is not None and resolution is not None:
                # rerun stores the 3x3 matrix column-major
                matrix = k[0].reshape(3, 3).T
                emit(ns, "/camera/color/camera_info", b.camera_info(ns, matrix, int(resolution[0, 0]), int(resolution[0, 1])))
        elif entity == paths.CAMERA_IMAGE:
            fmt, data = _image_format(c.get("Image:format")), _buffer(c.get("Image:buffer"))
            if fmt is not None and data is not None:
                emit(ns, "/camera/color/image_raw", _colour_image(b, ns, fmt, data))
        elif entity == paths.CAMERA_DEPTH:
            fmt, data = _image_format(c.get("DepthImage:format")), _buffer(c.get("DepthImage:buffer"))
            if fmt is not None and data is not None:
                depth = _depth_pixels(fmt, data, c.get("DepthImage:meter"))
                emit(ns, "/camera/aligned_depth_to_color/image_raw", b.image(ns, depth, "32FC1"))
        elif entity == paths.DETECTIONS_2D:
            emit(ns, "/detect/detections", _detections_2d(b, ns, c))
        elif entity == paths.SCENE_CLOUD:
            points = _floats(c.get("Points3D:positions"), 3)
            if points is not None:
                colours = _colours(c.get("Points3D:colors"), len(points))
                emit(ns, "/scene/points", b.cloud(ns, points, colours, np.full(len(points), -1, np.int32)))
        elif paths.is_object_entity(entity):
            parts = entity.split("/")
            if len(parts) == 4 and parts[3] in paths.OBJECT_PARTS and parts[2].isdigit():
                objects[row.step].append((parts[3], row))
        elif paths.is_joint_entity(entity) and row.sim_time_ns is not None:
            value = _floats(c.get("Scalars:scalars"), 1)
            if value is not None:
                key = (row.step, int(row.sim_time_ns))
                joints[key][entity.rsplit("/", 1)[1]] = float(value[0, 0])
                joint_ns[key] = min(joint_ns.get(key, ns), ns)
        elif entity in _TEXT_TOPICS:
            for text in _strings(c.get("TextDocument:text")) + _strings(c.get("TextLog:text")):
                emit(ns, _TEXT_TOPICS[entity], b.string(text))

    for step in sorted(objects):
        _objects(b, objects[step], emit)
    for key in sorted(joints):
        names = sorted(joints[key])
        ns = joint_ns[key]
        emit(ns, "/joint_states", b.t["sensor_msgs/msg/JointState"](
            header=b.header(ns, ""), name=names, position=np.array([joints[key][n] for n in names]),
            velocity=np.zeros(0), effort=np.zeros(0)))

    if not out:
        raise BagExportError(f"{rrd_path} holds nothing to export (no camera, detection, joint or session rows)")
    out.sort(key=lambda item: (item[0], item[1]))
    counts: dict[str, int] = defaultdict(int)
    bag_path.parent.mkdir(parents=True, exist_ok=True)
    with Writer(bag_path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {
            topic: writer.add_connection(topic, TOPICS[topic], typestore=store)
            for topic in sorted({topic for _, _, topic, _ in out})
        }
        for ns, _, topic, msg in out:
            writer.write(connections[topic], ns, store.serialize_cdr(msg, TOPICS[topic]))
            counts[topic] += 1
    return dict(counts)


def _colour_image(b: _Builder, ns: int, fmt: dict[str, Any], data: npt.NDArray[np.uint8]) -> Any:
    w, h = int(fmt["width"]), int(fmt["height"])
    channels = {1: 1, 2: 3, 3: 4, 4: 3, 5: 4}.get(int(fmt.get("color_model") or 2), 3)  # L, RGB, RGBA, BGR, BGRA
    encoding = {1: "mono8", 2: "rgb8", 3: "rgba8", 4: "bgr8", 5: "bgra8"}.get(int(fmt.get("color_model") or 2), "rgb8")
    if data.size != w * h * channels:
        raise BagExportError(f"an image row holds {data.size} bytes, {w}x{h}x{channels} expected")
    return b.image(ns, data.reshape(h, w, channels), encoding)


def _depth_pixels(fmt: dict[str, Any], data: npt.NDArray[np.uint8], meter_scalar: Any) -> npt.NDArray[np.float32]:
    w, h = int(fmt["width"]), int(fmt["height"])
    dtypes = {34: "<f4", 35: "<f8", 10: "<u2", 6: "<u1", 12: "<u4"}  # rerun ChannelDatatype: F32, F64, U16, U8, U32
    dtype = np.dtype(dtypes.get(int(fmt.get("channel_datatype") or 34), "<f4"))
    if data.size != w * h * dtype.itemsize:
        raise BagExportError(f"a depth row holds {data.size} bytes, {w}x{h}x{dtype.itemsize} expected")
    meter = _floats(meter_scalar, 1)
    scale = float(meter[0, 0]) if meter is not None and meter[0, 0] > 0 else 1.0
    depth = data.view(dtype).reshape(h, w).astype(np.float32) / scale
    depth[depth <= 0] = np.nan  # the recorder writes unknown depth as 0; ROS (REP 118) uses NaN
    return depth


def _detections_2d(b: _Builder, ns: int, c: dict[str, Any]) -> Any:
    t = b.t
    detections = []
    centers, halves = _floats(c.get("Boxes2D:centers"), 2), _floats(c.get("Boxes2D:half_sizes"), 2)
    labels = _strings(c.get("Boxes2D:labels"))
    ids_values = _values(c.get("Boxes2D:class_ids"))
    ids = [str(v) for v in ids_values.to_pylist()] if ids_values is not None else []
    if centers is not None and halves is not None:
        for i in range(len(centers)):
            class_id, score = _label(labels[i]) if i < len(labels) else ("", 0.0)
            detections.append(t["vision_msgs/msg/Detection2D"](
                header=b.header(ns, CAMERA_FRAME),
                results=[b.hypothesis(class_id, score, _identity_pose(b))],
                bbox=t["vision_msgs/msg/BoundingBox2D"](
                    center=t["vision_msgs/msg/Pose2D"](
                        position=t["vision_msgs/msg/Point2D"](x=float(centers[i, 0]), y=float(centers[i, 1])), theta=0.0),
                    size_x=float(2 * halves[i, 0]), size_y=float(2 * halves[i, 1]),
                ),
                id=ids[i] if i < len(ids) else "",
            ))
    return t["vision_msgs/msg/Detection2DArray"](header=b.header(ns, CAMERA_FRAME), detections=detections)


def _objects(b: _Builder, rows: list[tuple[str, _Row]], emit: Any) -> None:
    """One Detection3DArray and one PointCloud2 per step, from the step's object boxes and clouds."""
    t = b.t
    boxes, clouds = [], []
    box_ns = cloud_ns = None
    for kind, row in rows:
        object_id = int(row.entity.split("/")[2])
        c = row.columns
        if kind == "box":
            centers, halves = _floats(c.get("Boxes3D:centers"), 3), _floats(c.get("Boxes3D:half_sizes"), 3)
            quats = _floats(c.get("Boxes3D:quaternions"), 4)
            if centers is None or halves is None:
                continue
            label = (_strings(c.get("Boxes3D:labels")) or [""])[0]
            class_id, score = _label(label)
            quat = quats[0] if quats is not None else np.array([0.0, 0.0, 0.0, 1.0])
            pose = b.pose(centers[0], quat)
            boxes.append(t["vision_msgs/msg/Detection3D"](
                header=b.header(row.log_ns, WORLD_FRAME),
                results=[b.hypothesis(class_id, score, pose)],
                bbox=t["vision_msgs/msg/BoundingBox3D"](center=pose, size=b.vector(2 * halves[0])),
                id=str(object_id),
            ))
            box_ns = row.log_ns if box_ns is None else min(box_ns, row.log_ns)
        else:
            points = _floats(c.get("Points3D:positions"), 3)
            if points is None:
                continue
            clouds.append((points, _colours(c.get("Points3D:colors"), len(points)), np.full(len(points), object_id, np.int32)))
            cloud_ns = row.log_ns if cloud_ns is None else min(cloud_ns, row.log_ns)
    if box_ns is not None:
        emit(box_ns, "/detect/detections_3d", t["vision_msgs/msg/Detection3DArray"](
            header=b.header(box_ns, WORLD_FRAME), detections=boxes))
    if cloud_ns is not None:
        points = np.concatenate([p for p, _, _ in clouds])
        colours = np.concatenate([c for _, c, _ in clouds])
        ids = np.concatenate([i for _, _, i in clouds])
        emit(cloud_ns, "/detect/objects", b.cloud(cloud_ns, points, colours, ids))


def read_bag(bag_path: str | Path) -> dict[str, list[tuple[int, Any]]]:
    """Every message of a bag, deserialised, per topic: [(bag time ns, message), ...] (for checks and tests)."""
    from rosbags.rosbag2 import Reader

    store = typestore()
    out: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    with Reader(Path(bag_path)) as reader:
        for connection, ns, raw in reader.messages():
            out[connection.topic].append((int(ns), store.deserialize_cdr(raw, connection.msgtype)))
    return dict(out)
