"""The embedded model's network: an image tower (:class:`CropNet`) and a text adapter on frozen MiniLM.

Input of the image tower: the detector's crop (``make_crops(..., size=64)``: box + 15% context,
square, background dimmed) as RGB plus the proposal mask as a 4th channel, and the proposal's 3D box
extents (metres, from the depth geometry: the crop alone loses absolute size). Weights:
``perception/weights/embedded.safetensors`` + ``embedded.json`` (config, vocabulary of the bank,
calibration, training record), written by ``python -m training.embedded.train``. A missing or corrupt
file raises :class:`~perception.models.base.ModelLoadError` naming the path.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import torch
from torch import nn
from torch.nn import functional as F

from perception.models.base import ModelLoadError, ProposalCrop, resize_square

WEIGHTS_DIR = Path(__file__).resolve().parents[2] / "weights"
"""``perception/weights/``: the shipped model (package data)."""
DEFAULT_WEIGHTS = WEIGHTS_DIR / "embedded.safetensors"
EMBED_DIM = 384
IMAGE_SIZE = 64
RGB_MEAN = 0.45
RGB_STD = 0.25
EXTENT_REF_M = 0.05


def _conv_bn(ci: int, co: int, stride: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(ci, co, 3, stride, 1, bias=False), nn.BatchNorm2d(co), nn.ReLU(inplace=True))


class _Residual(nn.Module):
    def __init__(self, c: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c, c, 3, 1, 1, bias=False)
        self.bn = nn.BatchNorm2d(c)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.bn(self.conv(x)))


class CropNet(nn.Module):
    """4 x 64 x 64 (RGB + mask) crop and 3 box extents -> unit vector in the 384-d text space.

    Four stages, each a stride-2 3x3 conv then a residual 3x3 conv (64 -> 32 -> 16 -> 8 -> 4 px),
    global average + max pooling, the log box extents through a small MLP, and a 2-layer head.
    """

    def __init__(
        self, widths: tuple[int, ...] = (32, 64, 128, 256), embed_dim: int = EMBED_DIM, extent_dim: int = 32, hidden: int = 512
    ) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        ci = 4
        for w in widths:
            layers += [_conv_bn(ci, w, 2), _Residual(w)]
            ci = w
        self.features = nn.Sequential(*layers)
        self.extent_mlp = nn.Sequential(nn.Linear(3, extent_dim), nn.ReLU(inplace=True))
        self.head = nn.Sequential(
            nn.Linear(2 * ci + extent_dim, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, embed_dim)
        )

    def forward(self, x: torch.Tensor, extents: torch.Tensor) -> torch.Tensor:
        f = self.features(x)
        pooled = torch.cat([f.mean(dim=(2, 3)), f.amax(dim=(2, 3))], dim=1)
        e = self.extent_mlp(extent_features(extents))
        return F.normalize(self.head(torch.cat([pooled, e], dim=1)).float(), dim=-1)


def extent_features(extents: torch.Tensor) -> torch.Tensor:
    """(N, 3) box extents (x, y, z metres) -> yaw-invariant log features (long side, short side, height)."""
    ex = extents.float().clamp(min=1e-3)
    a = torch.maximum(ex[:, 0], ex[:, 1])
    b = torch.minimum(ex[:, 0], ex[:, 1])
    return torch.log(torch.stack([a, b, ex[:, 2]], dim=1) / EXTENT_REF_M)


class TextAdapter(nn.Module):
    """Linear 384 -> 384 on frozen MiniLM embeddings, identity at initialisation."""

    def __init__(self, dim: int = EMBED_DIM) -> None:
        super().__init__()
        self.linear = nn.Linear(dim, dim)
        with torch.no_grad():
            self.linear.weight.copy_(torch.eye(dim))
            self.linear.bias.zero_()

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        return F.normalize(self.linear(t), dim=-1)

    def identity_penalty(self) -> torch.Tensor:
        w = self.linear.weight
        return (w - torch.eye(w.shape[0], dtype=w.dtype)).pow(2).sum() + self.linear.bias.pow(2).sum()


class EmbeddedModel(nn.Module):
    """Image tower + text adapter + learned temperature (log of the logit scale)."""

    def __init__(self, widths: tuple[int, ...] = (32, 64, 128, 256), embed_dim: int = EMBED_DIM) -> None:
        super().__init__()
        self.image = CropNet(widths, embed_dim)
        self.text = TextAdapter(embed_dim)
        self.log_scale = nn.Parameter(torch.tensor(float(np.log(14.0))))

    def scale(self) -> torch.Tensor:
        return self.log_scale.clamp(max=float(np.log(100.0))).exp()


def crops_to_arrays(
    crops: list[ProposalCrop], size: int = IMAGE_SIZE
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.bool_], npt.NDArray[np.float32]]:
    """ProposalCrops -> (N, size, size, 3) uint8, (N, size, size) bool, (N, 3) extents.

    Crops already at ``size`` (what the detector makes for this encoder) pass unchanged; others are
    resized exactly as ``make_crops(size=...)`` does (area when shrinking, linear when growing; mask
    nearest).
    """
    rgbs, masks, ext = [], [], []
    for c in crops:
        rgb, mask = c.rgb, c.mask
        if rgb.shape[:2] != (size, size):
            rgb = resize_square(rgb, size)
            mask = cv2.resize(mask.astype(np.uint8), (size, size), interpolation=cv2.INTER_NEAREST) > 0
        rgbs.append(rgb)
        masks.append(mask)
        ext.append(np.asarray(c.proposal.extents, dtype=np.float32))
    return np.stack(rgbs).astype(np.uint8), np.stack(masks).astype(bool), np.stack(ext).astype(np.float32)


def to_input(rgb: Any, mask: Any) -> torch.Tensor:
    """(N, H, W, 3) uint8 + (N, H, W) bool (numpy or torch) -> (N, 4, H, W) float network input
    (channels-last in memory)."""
    if isinstance(rgb, np.ndarray) and isinstance(mask, np.ndarray):
        return _to_input_numpy(rgb, mask)
    rgb_t = torch.as_tensor(np.asarray(rgb) if not isinstance(rgb, torch.Tensor) else rgb)
    mask_t = torch.as_tensor(np.asarray(mask) if not isinstance(mask, torch.Tensor) else mask)
    x = rgb_t.permute(0, 3, 1, 2).float().div_(255.0).sub_(RGB_MEAN).div_(RGB_STD)
    m = mask_t.float().unsqueeze(1).mul_(2.0).sub_(1.0)
    return torch.cat([x, m], dim=1).contiguous(memory_format=torch.channels_last)


@functools.cache
def _rgb_lut() -> npt.NDArray[np.float32]:
    """The normalised value of every uint8 level, computed by the same float32 operations as the
    tensor path of :func:`to_input` (so both give the same bits)."""
    lut = torch.arange(256, dtype=torch.float32).div_(255.0).sub_(RGB_MEAN).div_(RGB_STD).numpy()
    lut.flags.writeable = False
    return lut


def _to_input_numpy(rgb: npt.NDArray[np.uint8], mask: npt.NDArray[np.bool_]) -> torch.Tensor:
    """:func:`to_input` for numpy crops in one pass into channels-last memory: a lookup per pixel
    instead of a chain of whole-batch tensor operations and copies (the step before every forward)."""
    n, h, w = rgb.shape[:3]
    out = np.empty((n, h, w, 4), np.float32)
    out[..., :3] = _rgb_lut()[rgb]
    out[..., 3] = np.where(mask, np.float32(1.0), np.float32(-1.0))
    return torch.from_numpy(out).permute(0, 3, 1, 2)  # NCHW view of NHWC memory: channels-last


def weights_config_path(weights_path: str | Path) -> Path:
    return Path(weights_path).with_suffix(".json")


def load_model(weights_path: str | Path) -> tuple[EmbeddedModel, dict[str, Any]]:
    """(model in eval mode, config dict) from a safetensors file and its .json; ModelLoadError if not."""
    path = Path(weights_path).expanduser()
    cfg_path = weights_config_path(path)
    if not path.is_file():
        raise ModelLoadError(
            f"Embedded model weights {str(path)!r} not found (train them with "
            f"`python -m training.embedded.train --out {path.parent}`)."
        )
    if not cfg_path.is_file():
        raise ModelLoadError(f"Embedded model config {str(cfg_path)!r} not found next to the weights {str(path)!r}.")
    try:
        config = json.loads(cfg_path.read_text())
        widths = tuple(int(w) for w in config["architecture"]["widths"])
    except Exception as exc:
        raise ModelLoadError(f"Embedded model config {str(cfg_path)!r} is unreadable: {type(exc).__name__}: {exc}") from exc
    try:
        from safetensors.torch import load_file

        state = load_file(str(path))
    except Exception as exc:  # a corrupt file becomes one clear message
        raise ModelLoadError(
            f"Embedded model weights {str(path)!r} are corrupt or not a safetensors file: {type(exc).__name__}: {exc}"
        ) from exc
    model = EmbeddedModel(widths=widths, embed_dim=int(config["architecture"].get("embed_dim", EMBED_DIM)))
    try:
        model.load_state_dict({k: v.float() for k, v in state.items()}, strict=True)
    except Exception as exc:
        raise ModelLoadError(f"Embedded model weights {str(path)!r} do not match their config: {exc}") from exc
    model.eval()
    model.image.to(memory_format=torch.channels_last)  # pyright: ignore[reportCallIssue] - torch's stubs omit memory_format
    return model, config
