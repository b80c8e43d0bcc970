"""Perception: one RGB-D frame plus a text query -> detections (mask, 2D box, object cloud, 3D box).

Never imports pybullet or viser. Heavy backends (torch / transformers) load only when an encoder is built.
"""

from .detector import DEFAULT_BACKGROUND_PROMPTS, Detector, apply_relations
from .encoders import (
    AttributeEncoder,
    ClipEncoder,
    MiniLMTextEncoder,
    ModelLoadError,
    ProposalCrop,
    VisionLanguageEncoder,
    describe_proposal,
    make_crops,
    make_encoder,
    name_color,
)
from core.frames import CameraIntrinsics, RGBDFrame
from core.pointcloud import depth_to_points
from .proposals import ProposalConfig, ProposalSet, propose_objects
from .query import MAX_QUERY_CHARS, QueryError, parse_query, validate_query
from core.detection import Detection, DetectionResult, ObjectProposal, QueryParse

__all__ = [
    "AttributeEncoder",
    "CameraIntrinsics",
    "ClipEncoder",
    "DEFAULT_BACKGROUND_PROMPTS",
    "Detection",
    "DetectionResult",
    "Detector",
    "MAX_QUERY_CHARS",
    "MiniLMTextEncoder",
    "ModelLoadError",
    "ObjectProposal",
    "ProposalConfig",
    "ProposalCrop",
    "ProposalSet",
    "QueryError",
    "QueryParse",
    "RGBDFrame",
    "VisionLanguageEncoder",
    "apply_relations",
    "depth_to_points",
    "describe_proposal",
    "make_crops",
    "make_encoder",
    "name_color",
    "parse_query",
    "propose_objects",
    "validate_query",
]
