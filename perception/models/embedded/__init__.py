"""The embedded default model: an image tower trained in this repository into frozen MiniLM space.

:mod:`.model` holds the network and its weights loader, :mod:`.calibration` the class bank and the
calibrated score, :mod:`.encoder` the :class:`EmbeddedEncoder` backend. Importing this package imports
torch.
"""

from perception.models.embedded.calibration import (
    LUMA,
    default_bank,
    expected_truth,
    factorised_posterior,
    neutral_view,
    query_truth,
    softmax,
)
from perception.models.embedded.encoder import EmbeddedEncoder
from perception.models.embedded.model import (
    DEFAULT_WEIGHTS,
    EMBED_DIM,
    IMAGE_SIZE,
    RGB_MEAN,
    RGB_STD,
    WEIGHTS_DIR,
    CropNet,
    EmbeddedModel,
    TextAdapter,
    crops_to_arrays,
    extent_features,
    load_model,
    to_input,
    weights_config_path,
)

__all__ = [
    "DEFAULT_WEIGHTS",
    "EMBED_DIM",
    "IMAGE_SIZE",
    "LUMA",
    "RGB_MEAN",
    "RGB_STD",
    "WEIGHTS_DIR",
    "CropNet",
    "EmbeddedEncoder",
    "EmbeddedModel",
    "TextAdapter",
    "crops_to_arrays",
    "default_bank",
    "expected_truth",
    "extent_features",
    "factorised_posterior",
    "load_model",
    "neutral_view",
    "query_truth",
    "softmax",
    "to_input",
    "weights_config_path",
]
