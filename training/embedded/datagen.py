"""Crop dataset for the embedded vision-language model, rendered from the sim.

Each scene (``SceneSpec(seed=seed + i)``) is rendered from several camera poses (view 0 is the default
camera, the others jitter eye, target, field of view and light direction; with ``random_views`` = K the
last K views are random cameras of ``sim.cameras``' training split, the distribution ``benchmarks.detect
--camera random:N`` evaluates on, drawn from a seed stream disjoint from its tuning and evaluation cameras:
view v of scene s is camera ``random_camera(s * MAX_VIEWS + v, "train")``). Every view goes through
exactly the detector's preprocessing: ``propose_objects`` on the rendered frame, ``make_crops`` with the
detector's context and the encoder's 64 px size. A proposal is labelled with the ground-truth object
whose segmentation it overlaps with mask IoU >= 0.5; a proposal overlapping no object (IoU < 0.1 with
all: robot links, the tray, table edges) is a *background* crop (category -1); anything in between is
ambiguous and dropped.

    from training.embedded.datagen import generate_crops
    data = generate_crops(num_scenes=200, seed=100000)   # cached under runs/embedded_data/

Arrays returned (N crops): ``rgb`` uint8 (N, 64, 64, 3), ``mask`` bool (N, 64, 64), ``extents`` float32
(N, 3) (the proposal's 3D box), ``entry`` int16 (catalog index, -1 background), ``color`` /
``category`` / ``size`` int8 (indices into ``core.vocabulary`` COLORS / CATEGORIES / SIZES, -1 for
background), ``scene`` int32 (scene seed), ``view`` int8, ``iou`` float32.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from sim.world import SimWorld

DATAGEN_VERSION = 2  # 2: duck and jenga rendered without their mesh textures
DEFAULT_CACHE_DIR = Path(__file__).resolve().parents[2] / "runs" / "embedded_data"
MAX_VIEWS = 64
"""Views per scene at most: random camera indices are ``scene seed * MAX_VIEWS + view``, unique per view."""


@dataclass(frozen=True)
class DatagenConfig:
    """What :func:`generate_crops` renders (part of the cache key)."""

    num_scenes: int
    seed: int
    views_per_scene: int = 5
    min_objects: int = 6
    max_objects: int = 8
    crop_size: int = 64
    crop_context: float = 0.15
    settle_steps: int = 60
    eye_jitter_m: float = 0.15
    target_jitter_m: float = 0.06
    fov_range_deg: tuple[float, float] = (50.0, 60.0)
    assign_iou: float = 0.5
    background_iou: float = 0.1
    random_views: int = 0
    support_rgb: tuple[float, float, float] | None = None
    """The table's colour the detector balances every frame to (``perception.white_balance``); None
    leaves the renders as they are. Training crops must be cut from the frames the detector will see."""
    version: int = DATAGEN_VERSION

    def __post_init__(self) -> None:
        if not 0 <= self.random_views < self.views_per_scene <= MAX_VIEWS:
            raise ValueError(f"need 0 <= random_views < views_per_scene <= {MAX_VIEWS}")

    def key(self) -> str:
        fields = asdict(self)
        # caches made before these fields existed keep their key
        if not self.random_views:
            del fields["random_views"]
        if self.support_rgb is None:
            del fields["support_rgb"]
        blob = json.dumps(fields, sort_keys=True).encode()
        return hashlib.sha1(blob).hexdigest()[:12]


ARRAY_KEYS = ("rgb", "mask", "extents", "entry", "color", "category", "size", "scene", "view", "iou")


def _camera_for_view(view: int, rng: np.random.Generator, cfg: DatagenConfig, scene_seed: int = 0):
    from sim.camera import CameraConfig
    from sim.cameras import random_camera

    base = CameraConfig()
    if view == 0:
        return base
    if view >= cfg.views_per_scene - cfg.random_views:
        return random_camera(scene_seed * MAX_VIEWS + view, "train")
    eye = np.asarray(base.eye) + rng.uniform(-1, 1, 3) * np.array([cfg.eye_jitter_m, cfg.eye_jitter_m, 0.8 * cfg.eye_jitter_m])
    target = np.asarray(base.target) + rng.uniform(-1, 1, 3) * np.array([cfg.target_jitter_m, cfg.target_jitter_m, 0.3 * cfg.target_jitter_m])
    light = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.4, 1.5)])
    return CameraConfig(
        eye=_xyz(eye),
        target=_xyz(target),
        fov_deg=float(rng.uniform(*cfg.fov_range_deg)),
        light_direction=_xyz(light),
    )


def _xyz(v: np.ndarray) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), float(v[2])


def label_proposals(
    segmentation: np.ndarray, masks: list[np.ndarray], num_objects: int, assign_iou: float = 0.5, background_iou: float = 0.1
) -> list[tuple[int, float]]:
    """Per proposal mask: (object id, IoU) when IoU >= assign_iou, (-1, best IoU) when the best IoU is
    below background_iou (a background proposal), (-2, best IoU) when ambiguous."""
    seg = segmentation.ravel()
    ids = np.where(seg >= 0, seg, num_objects).astype(np.int64)
    area = np.bincount(ids, minlength=num_objects + 1)[:num_objects]
    out = []
    for m in masks:
        inter = np.bincount(ids[m.ravel()], minlength=num_objects + 1)[:num_objects]
        union = area + int(m.sum()) - inter
        iou = np.where(union > 0, inter / np.maximum(union, 1), 0.0)
        best = int(np.argmax(iou)) if num_objects else -1
        b = float(iou[best]) if num_objects else 0.0
        if b >= assign_iou:
            out.append((best, b))
        elif b < background_iou:
            out.append((-1, b))
        else:
            out.append((-2, b))
    return out


def training_scene(scene_seed: int, cfg: DatagenConfig) -> tuple[SimWorld, np.random.Generator]:
    """Training scene ``scene_seed`` and the generator its views' cameras are drawn from next
    (:func:`_camera_for_view`, view by view). The caller closes the world."""
    from sim.scene import SceneSpec
    from sim.world import SimWorld

    rng = np.random.default_rng([scene_seed, 7919])
    n_obj = int(rng.integers(cfg.min_objects, cfg.max_objects + 1))
    while True:
        try:
            return SimWorld(SceneSpec(seed=scene_seed, num_objects=n_obj, settle_steps=cfg.settle_steps)), rng
        except (RuntimeError, ValueError):
            # Crowded draw that cannot be placed without overlap: the same seed with one object fewer.
            if n_obj <= 1:
                raise
            n_obj -= 1


def render_scene_crops(scene_seed: int, cfg: DatagenConfig) -> dict[str, np.ndarray]:
    """All labelled crops of one scene over ``cfg.views_per_scene`` views."""
    from core.vocabulary import CATEGORIES, COLORS, SIZES
    from perception.models.base import make_crops
    from perception.proposals import propose_objects
    from perception.white_balance import apply_gains, table_gains
    from sim.catalog import CATALOG

    entry_index = {e.name: i for i, e in enumerate(CATALOG)}
    world, rng = training_scene(scene_seed, cfg)
    rows: dict[str, list] = {k: [] for k in ARRAY_KEYS}
    try:
        objs = world.objects
        for view in range(cfg.views_per_scene):
            world.camera = _camera_for_view(view, rng, cfg, scene_seed)
            frame = world.render()
            assert frame.segmentation is not None
            pset = propose_objects(frame)
            if not pset.proposals:
                continue
            labels = label_proposals(
                frame.segmentation, [p.mask for p in pset.proposals], len(objs), cfg.assign_iou, cfg.background_iou
            )
            gains = table_gains(pset.table_rgb, cfg.support_rgb)
            if gains is not None:  # as Detector.prepare balances the frame before it cuts crops
                frame = replace(frame, rgb=apply_gains(frame.rgb, gains))
            crops = make_crops(frame, pset.proposals, context=cfg.crop_context, size=cfg.crop_size)
            for crop, (oid, iou) in zip(crops, labels, strict=True):
                if oid == -2:
                    continue
                if oid >= 0:
                    e = objs[oid].entry
                    ent, col, cat, siz = entry_index[e.name], COLORS.index(e.color), CATEGORIES.index(e.category), SIZES.index(e.size_class)
                else:
                    ent, col, cat, siz = -1, -1, -1, -1
                rows["rgb"].append(crop.rgb)
                rows["mask"].append(crop.mask)
                rows["extents"].append(np.asarray(crop.proposal.extents, np.float32))
                rows["entry"].append(ent)
                rows["color"].append(col)
                rows["category"].append(cat)
                rows["size"].append(siz)
                rows["scene"].append(scene_seed)
                rows["view"].append(view)
                rows["iou"].append(iou)
    finally:
        world.close()
    return _stack(rows, cfg.crop_size)


def _stack(rows: dict[str, list], size: int) -> dict[str, np.ndarray]:
    dtypes = {
        "extents": np.float32,
        "entry": np.int16,
        "color": np.int8,
        "category": np.int8,
        "size": np.int8,
        "scene": np.int32,
        "view": np.int8,
        "iou": np.float32,
    }
    out: dict[str, np.ndarray] = {}
    out["rgb"] = np.stack(rows["rgb"]).astype(np.uint8) if rows["rgb"] else np.zeros((0, size, size, 3), np.uint8)
    out["mask"] = np.stack(rows["mask"]).astype(bool) if rows["mask"] else np.zeros((0, size, size), bool)
    for k, dt in dtypes.items():
        out[k] = np.asarray(rows[k], dtype=dt).reshape((-1, 3) if k == "extents" else (-1,))
    return out


def _concat(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([p[k] for p in parts], axis=0) for k in ARRAY_KEYS}


def render_item(item: tuple[int, DatagenConfig]) -> dict[str, np.ndarray]:
    """One work item of the runner: the crops of scene ``item[0]`` under config ``item[1]``."""
    scene_seed, cfg = item
    return render_scene_crops(scene_seed, cfg)


def silence_stdout() -> None:
    """Quiet the EGL plugin's banner in a worker process (it prints on every world)."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)


def generate_crops(
    num_scenes: int,
    seed: int,
    views_per_scene: int = 5,
    workers: int | None = None,
    cache_dir: str | Path | None = DEFAULT_CACHE_DIR,
    progress: bool = True,
    address: str | None = None,
    **overrides: Any,
) -> dict[str, np.ndarray]:
    """Render (or load from cache) the labelled crops of scenes ``seed .. seed + num_scenes - 1``.

    Scenes fan out over the benchmarks' runner (``benchmarks.runner.map_items``, one item per scene
    seed): workers: scenes rendering at once (default: min(2, cpu count)), 1 in this process, more
    over a local Ray cluster, each worker with its own pybullet client and EGL context; address: join
    that Ray cluster instead. Each scene depends on its seed only, so the crops are the same however
    many workers render them. cache_dir: None disables the cache; otherwise an .npz keyed by the
    arguments is written there and reused. Progress goes to stderr.
    """
    cfg = DatagenConfig(num_scenes=num_scenes, seed=seed, views_per_scene=views_per_scene, **overrides)
    path = None
    if cache_dir is not None:
        path = Path(cache_dir) / f"crops-{cfg.key()}.npz"
        if path.is_file():
            try:
                with np.load(path) as z:
                    data = {k: z[k] for k in ARRAY_KEYS}
                if progress:
                    print(f"[datagen] loaded {len(data['rgb'])} crops from {path}", file=sys.stderr, flush=True)
                return data
            except Exception as exc:
                print(f"[datagen] cache {path} unreadable ({exc}); re-rendering", file=sys.stderr)
    from benchmarks.runner import map_items  # lazy: Ray is imported only when workers > 1

    limit = workers if workers is not None else 2
    workers = max(1, limit if address is not None else min(limit, os.cpu_count() or 1, num_scenes or 1))
    seeds = [seed + i for i in range(num_scenes)]
    t0 = time.perf_counter()
    bar = _progress(num_scenes, progress)
    done = {"scenes": 0, "crops": 0}

    def on_result(_: int, part: dict[str, np.ndarray]) -> None:
        done["scenes"] += 1
        done["crops"] += len(part["rgb"])
        bar(done["scenes"], done["crops"])

    parts, _ = map_items(render_item, [(s, cfg) for s in seeds], workers=workers, address=address,
                         setup=silence_stdout if workers > 1 or address is not None else None, on_result=on_result)
    data = _concat(parts) if parts else _stack({k: [] for k in ARRAY_KEYS}, cfg.crop_size)
    if progress:
        n_bg = int((data["category"] < 0).sum())
        print(
            f"[datagen] {len(data['rgb'])} crops ({n_bg} background) from {num_scenes} scenes x "
            f"{views_per_scene} views in {time.perf_counter() - t0:.0f} s",
            file=sys.stderr,
            flush=True,
        )
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        arrays: dict[str, Any] = dict(data)
        np.savez_compressed(tmp, **arrays)
        tmp.replace(path)
    return data


def _progress(total: int, enabled: bool):
    """A callable(done, crops) that draws a progress bar on stderr (tqdm when installed)."""
    if not enabled:
        return lambda done, crops: None
    try:
        from tqdm import tqdm

        bar = tqdm(total=total, desc="render scenes", unit="scene", file=sys.stderr, dynamic_ncols=True)

        def update(done: int, crops: int) -> None:
            bar.update(done - bar.n)
            bar.set_postfix(crops=crops)
            if done >= total:
                bar.close()

        return update
    except ImportError:  # pragma: no cover
        step = max(1, total // 20)

        def update(done: int, crops: int) -> None:
            if done % step == 0 or done == total:
                print(f"[datagen] {done}/{total} scenes, {crops} crops", file=sys.stderr, flush=True)

        return update
