"""Perception: one RGB-D frame plus a text query -> detections (mask, 2D box, object cloud, 3D box).

Never imports pybullet or viser. Heavy backends (torch / transformers) load only when an encoder is
built (:func:`make_encoder`); the backends live in :mod:`perception.models`.
"""

from core.detection import Detection, DetectionResult, ObjectProposal, QueryParse
from core.frames import CameraIntrinsics, RGBDFrame
from core.pointcloud import depth_to_points
from perception.detector import DEFAULT_BACKGROUND_PROMPTS, Detector, PreparedFrame
from perception.models.attributes import AttributeEncoder, describe_proposal, name_color
from perception.models.base import (
    ModelLoadError,
    ProposalCrop,
    TextEmbeddingCache,
    VisionLanguageEncoder,
    make_crops,
)
from perception.models.clip import ClipEncoder
from perception.models.minilm import MiniLMTextEncoder
from perception.models.registry import make_encoder
from perception.proposals import ProposalConfig, ProposalSet, RayCache, propose_objects
from perception.query import MAX_QUERY_CHARS, QueryError, parse_query, validate_query

__all__ = [
    "DEFAULT_BACKGROUND_PROMPTS",
    "MAX_QUERY_CHARS",
    "AttributeEncoder",
    "CameraIntrinsics",
    "ClipEncoder",
    "Detection",
    "DetectionResult",
    "Detector",
    "MiniLMTextEncoder",
    "ModelLoadError",
    "ObjectProposal",
    "PreparedFrame",
    "ProposalConfig",
    "ProposalCrop",
    "ProposalSet",
    "QueryError",
    "QueryParse",
    "RGBDFrame",
    "RayCache",
    "TextEmbeddingCache",
    "VisionLanguageEncoder",
    "depth_to_points",
    "describe_proposal",
    "make_crops",
    "make_encoder",
    "name_color",
    "parse_query",
    "propose_objects",
    "validate_query",
]
