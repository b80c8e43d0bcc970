"""Test and benchmark helpers: a numpy ray-cast RGB-D renderer and offline random CLIP checkpoints.

Nothing here downloads anything. ``build_tiny_clip`` / ``build_random_clip`` write a complete CLIP
checkpoint directory (model, byte-level tokenizer, image processor) that
``ClipEncoder(dir, local_files_only=True)`` loads exactly like a real hub checkpoint.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from core.frames import CameraIntrinsics, RGBDFrame

# --------------------------------------------------------------------------------------------------
# Synthetic RGB-D scenes (no pybullet): a table plane at z=0, a floor below, boxes/cylinders/spheres.
# --------------------------------------------------------------------------------------------------


@dataclass
class SyntheticObject:
    """A primitive resting on (or above) the table. kind: 'box' | 'cylinder' | 'sphere'.

    size: box (sx, sy, sz) full sides; cylinder (diameter, diameter, height); sphere (d, d, d).
    center: world centre of the primitive. yaw: rotation about +Z (boxes). color: RGB 0..255.
    """

    kind: str
    center: tuple[float, float, float]
    size: tuple[float, float, float]
    color: tuple[int, int, int]
    yaw: float = 0.0

    @staticmethod
    def on_table(kind: str, xy: tuple[float, float], size: tuple[float, float, float],
                 color: tuple[int, int, int], yaw: float = 0.0) -> "SyntheticObject":
        return SyntheticObject(kind, (xy[0], xy[1], size[2] / 2.0), size, color, yaw)


def look_at_cam_to_world(eye: npt.ArrayLike, target: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """OpenCV cam_to_world (x right, y down, z forward) for a camera at eye looking at target."""
    eye = np.asarray(eye, dtype=np.float64)
    f = np.asarray(target, dtype=np.float64) - eye
    f /= np.linalg.norm(f)
    r = np.cross(f, [0.0, 0.0, 1.0])
    if np.linalg.norm(r) < 1e-9:  # looking straight down
        r = np.array([1.0, 0.0, 0.0])
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = r, d, f, eye
    return t


def _ray_box(o, d, obj):  # noqa: ANN001
    c = np.asarray(obj.center)
    cy, sy = np.cos(obj.yaw), np.sin(obj.yaw)
    rot = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]])
    lo_ = (o - c) @ rot  # local origin (1,3)
    ld = d @ rot
    half = np.asarray(obj.size) / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / ld
        t1 = (-half - lo_) * inv
        t2 = (half - lo_) * inv
        tmin = np.nanmax(np.minimum(t1, t2), axis=1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (tmax >= tmin) & (tmax > 0)
    t = np.where(hit, np.where(tmin > 0, tmin, np.inf), np.inf)
    p = lo_ + np.where(np.isfinite(t), t, 0.0)[:, None] * ld
    with np.errstate(invalid="ignore"):
        axis = np.argmax(np.abs(p) / half, axis=1)
    n_local = np.zeros_like(p)
    rows = np.arange(len(p))
    n_local[rows, axis] = np.sign(p[rows, axis])
    return t, n_local @ rot.T


def _ray_cylinder(o, d, obj):  # noqa: ANN001
    c = np.asarray(obj.center)
    r = obj.size[0] / 2.0
    hz = obj.size[2] / 2.0
    oc = o - c
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (oc[:, 0] * d[:, 0] + oc[:, 1] * d[:, 1])
    cc = oc[0, 0] ** 2 + oc[0, 1] ** 2 - r * r
    disc = b * b - 4 * a * cc
    t_side = np.full(len(d), np.inf)
    ok = disc >= 0
    with np.errstate(invalid="ignore", divide="ignore"):
        ts = (-b - np.sqrt(np.where(ok, disc, 0))) / (2 * a)
    z = oc[:, 2] + ts * d[:, 2]
    side_ok = ok & (ts > 0) & (np.abs(z) <= hz)
    t_side[side_ok] = ts[side_ok]
    with np.errstate(divide="ignore", invalid="ignore"):
        tc = (hz - oc[:, 2]) / d[:, 2]
    pc = oc + tc[:, None] * d
    cap_ok = (tc > 0) & (pc[:, 0] ** 2 + pc[:, 1] ** 2 <= r * r)
    t_cap = np.where(cap_ok, tc, np.inf)
    t = np.minimum(t_side, t_cap)
    p = oc + np.where(np.isfinite(t), t, 0)[:, None] * d
    n = np.zeros_like(p)
    use_cap = t_cap <= t_side
    n[use_cap] = [0, 0, 1.0]
    side = ~use_cap
    n[side, :2] = p[side, :2] / r
    return t, n


def _ray_sphere(o, d, obj):  # noqa: ANN001
    c = np.asarray(obj.center)
    r = obj.size[0] / 2.0
    oc = o - c
    a = np.einsum("ij,ij->i", d, d)
    b = 2 * (d @ oc[0])
    cc = float(oc[0] @ oc[0]) - r * r
    disc = b * b - 4 * a * cc
    ok = disc >= 0
    ts = (-b - np.sqrt(np.where(ok, disc, 0))) / (2 * a)
    t = np.where(ok & (ts > 0), ts, np.inf)
    p = oc + np.where(np.isfinite(t), t, 0)[:, None] * d
    return t, p / r


def render_scene(
    objects: list[SyntheticObject],
    width: int = 640,
    height: int = 480,
    vertical_fov_deg: float = 50.0,
    eye: tuple[float, float, float] = (0.0, -0.55, 0.6),
    target: tuple[float, float, float] = (0.0, 0.0, 0.0),
    table_color: tuple[int, int, int] = (150, 115, 80),
    table_half_extent: float = 0.6,
    floor_z: float = -0.7,
    light_dir: tuple[float, float, float] = (0.3, -0.4, 1.0),
    noise_std: float = 0.0,
    seed: int = 0,
) -> tuple[RGBDFrame, list[npt.NDArray[np.bool_]]]:
    """Ray-cast a table scene. Returns the frame (segmentation = object index or -1) and GT masks."""
    intr = CameraIntrinsics.from_fov(width, height, vertical_fov_deg)
    c2w = look_at_cam_to_world(eye, target)
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    dirs_cam = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1)
    dirs_cam = dirs_cam.reshape(-1, 3)
    d = dirs_cam @ c2w[:3, :3].T  # world directions (not unit: t is then camera-z depth)
    o = c2w[:3, 3][None, :]
    n_pix = len(d)
    best_t = np.full(n_pix, np.inf)
    best_id = np.full(n_pix, -3, np.int64)  # -3 nothing, -2 floor, -1 table
    normals = np.zeros((n_pix, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_tab = (0.0 - o[0, 2]) / d[:, 2]
        t_floor = (floor_z - o[0, 2]) / d[:, 2]
    p_tab = o + t_tab[:, None] * d
    on_tab = (t_tab > 0) & (np.abs(p_tab[:, 0]) <= table_half_extent) & (np.abs(p_tab[:, 1]) <= table_half_extent)
    best_t[on_tab] = t_tab[on_tab]
    best_id[on_tab] = -1
    normals[on_tab] = [0, 0, 1.0]
    fl = (~on_tab) & (t_floor > 0)
    best_t[fl] = t_floor[fl]
    best_id[fl] = -2
    normals[fl] = [0, 0, 1.0]
    for i, obj in enumerate(objects):
        fn = {"box": _ray_box, "cylinder": _ray_cylinder, "sphere": _ray_sphere}[obj.kind]
        t, n = fn(o, d, obj)
        closer = t < best_t
        best_t[closer] = t[closer]
        best_id[closer] = i
        normals[closer] = n[closer]
    light = np.asarray(light_dir, dtype=np.float64)
    light /= np.linalg.norm(light)
    shade = 0.45 + 0.55 * np.clip(normals @ light, 0.0, 1.0)
    base = np.zeros((n_pix, 3))
    base[best_id == -1] = table_color
    base[best_id == -2] = (60, 60, 60)
    for i, obj in enumerate(objects):
        base[best_id == i] = obj.color
    rgb = np.clip(base * shade[:, None], 0, 255).astype(np.uint8).reshape(height, width, 3)
    depth = np.where(np.isfinite(best_t), best_t, np.nan).astype(np.float32)
    if noise_std > 0:
        depth = depth + np.random.default_rng(seed).normal(0, noise_std, depth.shape).astype(np.float32)
    depth = depth.reshape(height, width)
    seg = np.where(best_id >= 0, best_id, -1).astype(np.int32).reshape(height, width)
    masks = [seg == i for i in range(len(objects))]
    frame = RGBDFrame(rgb=rgb, depth=depth, intrinsics=intr, cam_to_world=c2w, segmentation=seg)
    return frame, masks


def mask_iou(a: npt.NDArray[np.bool_], b: npt.NDArray[np.bool_]) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0


# --------------------------------------------------------------------------------------------------
# Offline random CLIP checkpoints
# --------------------------------------------------------------------------------------------------

CLIP_PRESETS: dict[str, dict[str, int]] = {
    "tiny": dict(text_hidden=32, text_layers=2, text_heads=2, text_ffn=64, vision_hidden=32,
                 vision_layers=2, vision_heads=2, vision_ffn=64, image_size=32, patch=8, proj=32),
    "vit-b32": dict(text_hidden=512, text_layers=12, text_heads=8, text_ffn=2048, vision_hidden=768,
                    vision_layers=12, vision_heads=12, vision_ffn=3072, image_size=224, patch=32, proj=512),
}


def byte_level_unicode() -> list[str]:
    """The 256 printable stand-ins GPT-2/CLIP byte-level BPE uses for raw bytes, in byte order."""
    bs = list(range(ord("!"), ord("~") + 1)) + list(range(ord("¡"), ord("¬") + 1)) + list(
        range(ord("®"), ord("ÿ") + 1)
    )
    cs = bs[:]
    n = 0
    for b in range(256):
        if b not in bs:
            bs.append(b)
            cs.append(256 + n)
            n += 1
    table = dict(zip(bs, cs))
    return [chr(table[b]) for b in range(256)]


def write_byte_clip_tokenizer_files(directory: str | Path) -> tuple[Path, Path]:
    """vocab.json (256 byte symbols, the same with </w>, two specials) + merges.txt (header only)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    symbols = byte_level_unicode()
    tokens = symbols + [s + "</w>" for s in symbols] + ["<|startoftext|>", "<|endoftext|>"]
    vocab = {tok: i for i, tok in enumerate(tokens)}
    vocab_path = directory / "vocab.json"
    merges_path = directory / "merges.txt"
    vocab_path.write_text(json.dumps(vocab, ensure_ascii=False), encoding="utf-8")
    merges_path.write_text("#version: 0.2\n", encoding="utf-8")
    return vocab_path, merges_path


def build_random_clip(directory: str | Path, preset: str = "vit-b32", seed: int = 0) -> Path:
    """Write a randomly initialised CLIP checkpoint (model + tokenizer + image processor) to directory.

    preset: 'tiny' (hidden 32, 2 layers, 32 px images, patch 8) or 'vit-b32' (the real ViT-B/32
    sizes: same compute as openai/clip-vit-base-patch32, useless weights).
    """
    import torch
    from transformers import CLIPConfig, CLIPImageProcessor, CLIPModel, CLIPTokenizer

    if preset not in CLIP_PRESETS:
        raise ValueError(f"unknown CLIP preset {preset!r}; choose one of {sorted(CLIP_PRESETS)}")
    p = CLIP_PRESETS[preset]
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    vocab_path, merges_path = write_byte_clip_tokenizer_files(directory)
    tokenizer = CLIPTokenizer(vocab=str(vocab_path), merges=str(merges_path))
    vocab_size = len(tokenizer)
    eos_id = tokenizer.convert_tokens_to_ids("<|endoftext|>")
    bos_id = tokenizer.convert_tokens_to_ids("<|startoftext|>")
    config = CLIPConfig(
        text_config=dict(
            vocab_size=vocab_size, hidden_size=p["text_hidden"], intermediate_size=p["text_ffn"],
            num_hidden_layers=p["text_layers"], num_attention_heads=p["text_heads"],
            max_position_embeddings=77, eos_token_id=eos_id, bos_token_id=bos_id, pad_token_id=eos_id,
        ),
        vision_config=dict(
            hidden_size=p["vision_hidden"], intermediate_size=p["vision_ffn"],
            num_hidden_layers=p["vision_layers"], num_attention_heads=p["vision_heads"],
            image_size=p["image_size"], patch_size=p["patch"],
        ),
        projection_dim=p["proj"],
    )
    torch.manual_seed(seed)
    model = CLIPModel(config).eval()
    model.save_pretrained(directory)
    tokenizer.save_pretrained(directory)
    size = p["image_size"]
    processor = CLIPImageProcessor(size={"shortest_edge": size}, crop_size={"height": size, "width": size})
    processor.save_pretrained(directory)
    if not vocab_path.exists():  # tokenizer.json is what v5 saves; keep the slow-tokenizer files too
        write_byte_clip_tokenizer_files(directory)
    return directory


def build_tiny_clip(directory: str | Path, seed: int = 0) -> Path:
    """A tiny random CLIP (hidden 32, 2 layers, 32 px) for fast tests."""
    return build_random_clip(directory, preset="tiny", seed=seed)


def build_tiny_owl(directory: str | Path, seed: int = 0, image_size: int = 32, patch: int = 8) -> Path:
    """Write a tiny random OWLv2 checkpoint (``Owlv2ForObjectDetection``, byte-level CLIP tokenizer,
    preprocessor config) that ``OwlEncoder(dir, local_files_only=True)`` loads like a hub checkpoint."""
    import torch
    from transformers import CLIPTokenizer, Owlv2Config, Owlv2ForObjectDetection

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    vocab_path, merges_path = write_byte_clip_tokenizer_files(directory)
    tokenizer = CLIPTokenizer(vocab=str(vocab_path), merges=str(merges_path))
    eos_id = tokenizer.convert_tokens_to_ids("<|endoftext|>")
    bos_id = tokenizer.convert_tokens_to_ids("<|startoftext|>")
    config = Owlv2Config(
        text_config=dict(
            vocab_size=len(tokenizer), hidden_size=32, intermediate_size=64, num_hidden_layers=2,
            num_attention_heads=2, max_position_embeddings=16, eos_token_id=eos_id, bos_token_id=bos_id,
            pad_token_id=0,
        ),
        vision_config=dict(
            hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2,
            image_size=image_size, patch_size=patch,
        ),
        projection_dim=32,
    )
    torch.manual_seed(seed)
    model = Owlv2ForObjectDetection(config).eval()
    model.save_pretrained(directory)
    tokenizer.save_pretrained(directory)
    (directory / "preprocessor_config.json").write_text(json.dumps({
        "image_processor_type": "Owlv2ImageProcessor",
        "do_pad": True, "do_resize": True, "do_normalize": True, "do_rescale": True, "rescale_factor": 1 / 255,
        "size": {"height": image_size, "width": image_size},
        "image_mean": [0.48145466, 0.4578275, 0.40821073], "image_std": [0.26862954, 0.26130258, 0.27577711],
    }))
    if not vocab_path.exists():
        write_byte_clip_tokenizer_files(directory)
    return directory
