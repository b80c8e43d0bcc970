"""Vision-language backends behind one interface (:mod:`.base`) and one factory (:mod:`.registry`).

Backends: :mod:`.embedded` (the default, trained in this repository), :mod:`.attributes` (measured
words + MiniLM), :mod:`.clip` (any transformers CLIP checkpoint, or random weights for timing),
:mod:`.owl` (OWLv2, a detector-style backend); :mod:`.minilm` is the frozen text tower the first two
share. Importing this package imports neither torch nor transformers.
"""

from perception.models.base import (
    Autocasting,
    CachesTextEmbeddings,
    CalibratedScorer,
    ClassBankPosterior,
    CountsForwardPasses,
    DefaultThreshold,
    FrameLevelDetector,
    ModelLoadError,
    PreferredCropSize,
    ProposalCrop,
    ScaledSimilarity,
    TextEmbeddingCache,
    VisionLanguageEncoder,
    make_crops,
)
from perception.models.registry import DEFAULT_SPEC, make_encoder

__all__ = [
    "DEFAULT_SPEC",
    "Autocasting",
    "CachesTextEmbeddings",
    "CalibratedScorer",
    "ClassBankPosterior",
    "CountsForwardPasses",
    "DefaultThreshold",
    "FrameLevelDetector",
    "ModelLoadError",
    "PreferredCropSize",
    "ProposalCrop",
    "ScaledSimilarity",
    "TextEmbeddingCache",
    "VisionLanguageEncoder",
    "make_crops",
    "make_encoder",
]
