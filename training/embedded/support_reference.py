"""Measure how the table looked to the training cameras and store it with the weights (``support_rgb``).

The detector's white balance (:mod:`perception.white_balance`) scales each frame so its table reads as
this colour. It is measured the way the detector measures a frame (``ProposalSet.table_rgb``), over
the training scenes rendered from the training views (``training.embedded.datagen``: the same scene
seeds, the same camera draws), and the median over those frames is stored.

Usage::

    python -m training.embedded.support_reference                # the shipped weights
    python -m training.embedded.support_reference --weights runs/embedded-v5 --scenes 40
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from training.embedded.datagen import DatagenConfig, _camera_for_view, training_scene

SHIPPED_WEIGHTS = Path(__file__).resolve().parents[2] / "perception" / "weights"


def scene_table_colours(scene_seed: int, cfg: DatagenConfig) -> list[tuple[float, float, float]]:
    """The table's colour in each training view of one scene (views without a table are skipped).
    The scene and its cameras are those :func:`training.embedded.datagen.render_scene_crops` renders
    (:func:`~training.embedded.datagen.training_scene`)."""
    from perception.proposals import propose_objects

    world, rng = training_scene(scene_seed, cfg)
    out: list[tuple[float, float, float]] = []
    try:
        for view in range(cfg.views_per_scene):
            world.camera = _camera_for_view(view, rng, cfg, scene_seed)
            table = propose_objects(world.render()).table_rgb
            if table is not None:
                out.append(table)
    finally:
        world.close()
    return out


def measure_support_rgb(scenes: int, seed: int, views: int, random_views: int = 0) -> dict[str, Any]:
    """The median table colour over ``scenes`` training scenes from ``seed``, as the weights' config stores
    it: ``support_rgb`` and how it was measured (``support_reference``).

    ``views`` and ``random_views`` are the training run's; only its jittered views (the first
    ``views - random_views``) are measured, because the random cameras vary their exposure on purpose and
    the reference is the colour the balance steers every frame to."""
    if scenes < 1:
        raise ValueError("need at least one scene")
    if not 0 <= random_views < views:
        raise ValueError(f"need at least one jittered view (views {views}, random views {random_views})")
    views, random_views = views - random_views, 0
    cfg = DatagenConfig(num_scenes=scenes, seed=seed, views_per_scene=views, random_views=random_views)
    colours: list[tuple[float, float, float]] = []
    started = time.perf_counter()
    for i in range(scenes):
        colours += scene_table_colours(seed + i, cfg)
        print(f"[support] scene {i + 1}/{scenes}: {len(colours)} frames, {time.perf_counter() - started:.0f} s",
              file=sys.stderr, flush=True)
    if not colours:
        raise RuntimeError("no training frame showed a table")
    values = np.asarray(colours, dtype=np.float64)
    median = np.median(values, axis=0)
    return {
        "support_rgb": [round(float(v), 1) for v in median],
        "support_reference": {
            "frames": len(colours),
            "scene_seeds": [seed, seed + scenes - 1],
            "views": views,
            "random_views": random_views,
            "spread_rgb": [round(float(v), 1) for v in values.std(axis=0)],
        },
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.embedded.support_reference", description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--weights", type=Path, default=SHIPPED_WEIGHTS,
                        help="the weights directory whose embedded.json gets support_rgb (default: the shipped weights)")
    parser.add_argument("--scenes", type=int, default=20, help="training scenes to measure (default 20)")
    parser.add_argument("--dry-run", action="store_true", help="print the measurement, leave the config alone")
    args = parser.parse_args(argv)
    config_path = args.weights / "embedded.json"
    if not config_path.is_file():
        parser.error(f"{config_path} does not exist (is --weights an embedded model's directory?)")
    config = json.loads(config_path.read_text())
    training = config.get("training") or {}
    seeds = (config.get("splits") or {}).get("train_scene_seeds") or [100000]
    views = int(training.get("views", 8))
    random_views = int(training.get("random_views", 0))
    measured = measure_support_rgb(args.scenes, int(seeds[0]), views, random_views)
    measured["support_reference"]["command"] = "python -m training.embedded.support_reference " + " ".join(
        sys.argv[1:] if argv is None else argv)
    print(json.dumps(measured, indent=2))
    if not args.dry_run:
        config.update(measured)
        tmp = config_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(config, indent=2) + "\n")
        tmp.replace(config_path)
        print(f"[support] wrote support_rgb {measured['support_rgb']} to {config_path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
