"""The recording's entity paths: one hierarchy that the recorder writes and every reader reads.

The recorder (:mod:`recordings.recorder`), the reader (:mod:`recordings.reader`), the bag export
(:mod:`ros.bag_export`) and the tests name an entity only through this module, so a path is spelled
once. The hierarchy follows Rerun's examples: everything in 3D under ``world`` (camera, scene, objects,
grasps, robot), everything about the operator's session under ``session``, the motion planned for a
pick under ``plan``::

    world                                   ViewCoordinates RIGHT_HAND_Z_UP + the annotation context (static)
    world/camera                            Transform3D (cam_to_world) + Pinhole (camera_xyz RDF)
    world/camera/image                      Image (rgb)
    world/camera/depth                      DepthImage (meter=1)
    world/camera/image/detections           Boxes2D (labels, class ids = object ids + 1)
    world/camera/image/objects              SegmentationImage of every object (class ids = object ids + 1)
    world/camera/image/live                 EncodedImage (JPEG): live frames during a pick (sim_time)
    world/camera/image/arm_silhouette       SegmentationImage: the arm's URDF drawn at the frame's joints (class ARM_SILHOUETTE_CLASS_ID)
    world/scene/cloud                       Points3D in the camera's colours (class ids = object ids + 1)
    world/objects/<id>/cloud                Points3D (the object's own colours); <id> = object (track) id
    world/objects/<id>/box                  Boxes3D (oriented, labelled "#rank score")
    world/grasps/candidates                 LineStrips3D gripper glyphs coloured by score
    world/grasps/chosen                     LineStrips3D of the chosen glyph
    world/robot/<robot>/...                 the arm's visual meshes, from its URDF (static)
    world/robot/transforms                  Transform3D per moving joint (sim_time)
    world/robot/joints/<name>               Scalars (radians or metres)
    world/robot/gripper_width               Scalars (metres)
    world/robot/ee                          Points3D (end-effector position, when given)
    session/calibration                     TextDocument: the camera pose the session was given, or that it has none (static)
    session/query                           TextDocument: the query text exactly
    session/query/parse                     TextDocument: the parse (target, relations)
    session/events                          TextLog of operator actions (a failed pick at level ERROR)
    session/failures                        TextLog: only the failed picks, to find them in a replay
    session/scores/<name>                   Scalars (pick_success: 1 / 0 per executed pick)
    session/episode                         TextDocument: JSON of one executed pick (the replay summary)
    session/outcome                         TextDocument: JSON of the outcome
    plan/motion                             TextDocument: JSON of a checked motion (the whole plan, the verdict)
    plan/verdict                            TextLog: the verdict in words (WARN when the motion is refused)
    plan/joints/<name>                      Scalars: the planned joints on sim_time, from the executed pick's start

Paths are written without a leading ``/``, as the reader reports them.
"""

from __future__ import annotations

WORLD = "world"
CAMERA = "world/camera"
CAMERA_IMAGE = "world/camera/image"
CAMERA_DEPTH = "world/camera/depth"
DETECTIONS_2D = "world/camera/image/detections"
OBJECT_SEGMENTS = "world/camera/image/objects"
LIVE_IMAGE = "world/camera/image/live"
ARM_SILHOUETTE = "world/camera/image/arm_silhouette"
SCENE_CLOUD = "world/scene/cloud"
OBJECTS = "world/objects"
GRASP_CANDIDATES = "world/grasps/candidates"
CHOSEN_GRASP = "world/grasps/chosen"
ROBOT = "world/robot"
ROBOT_TRANSFORMS = "world/robot/transforms"
JOINTS = "world/robot/joints"
GRIPPER_WIDTH = "world/robot/gripper_width"
END_EFFECTOR = "world/robot/ee"

SESSION = "session"
CALIBRATION = "session/calibration"
QUERY = "session/query"
QUERY_PARSE = "session/query/parse"
EVENTS = "session/events"
FAILURES = "session/failures"
SCORES = "session/scores"
PICK_SUCCESS = "session/scores/pick_success"
EPISODE = "session/episode"
OUTCOME = "session/outcome"

PLAN = "plan"
PLANNED_MOTION = "plan/motion"
MOTION_VERDICT = "plan/verdict"
PLANNED_JOINTS = "plan/joints"


def object_entity(object_id: int) -> str:
    """``world/objects/<id>``: one object's cloud and box live under it (<id>: the console's track id)."""
    return f"{OBJECTS}/{int(object_id)}"


OBJECT_PARTS = ("box", "cloud")
"""What each ``world/objects/<id>`` holds: its oriented 3D box and its point cloud."""


def object_part(object_id: int, part: str) -> str:
    """``world/objects/<id>/box`` or ``world/objects/<id>/cloud``."""
    if part not in OBJECT_PARTS:
        raise ValueError(f"an object entity holds {OBJECT_PARTS}, not {part!r}")
    return f"{object_entity(object_id)}/{part}"


def joint_entity(joint_name: str) -> str:
    """``world/robot/joints/<name>``: one joint's position over sim time."""
    return f"{JOINTS}/{joint_name}"


def planned_joint_entity(joint_name: str) -> str:
    """``plan/joints/<name>``: one joint's planned position, on the executed pick's sim time."""
    return f"{PLANNED_JOINTS}/{joint_name}"


def score_entity(name: str) -> str:
    """``session/scores/<name>``: a score logged per step (detection, grasp, pick success)."""
    return f"{SCORES}/{name}"


def is_object_entity(path: str) -> bool:
    """True for ``world/objects/<id>`` and everything under it."""
    return path.startswith(OBJECTS + "/")


def is_joint_entity(path: str) -> bool:
    """True for ``world/robot/joints/<name>``."""
    return path.startswith(JOINTS + "/")


def is_planned_joint_entity(path: str) -> bool:
    """True for ``plan/joints/<name>``."""
    return path.startswith(PLANNED_JOINTS + "/")
