"""Calibration benchmark: how close a sim calibration comes to the truth, what a wrong camera pose does to
picks, and whether calibrating undoes it.

    python -m benchmarks.calibration accuracy --setup eye-to-hand,eye-in-hand --seeds 10 --seed 62000 \
        --json benchmarks/results/calibration-accuracy.json
    python -m benchmarks.calibration picks --scenes 30 --seed 61000 --json benchmarks/results/calibration-picks.json

``accuracy``: the sim calibration ``pick-console calibrate --sim`` runs (``calibration.sim`` for a fixed
camera, ``calibration.sim_eye_in_hand`` for a wrist camera), once per seed; each seed has its own truth
(the fixed camera's pose jittered, the wrist mount moved), the camera's depth noise is on, and
``--rgb-noise`` / ``--tiny-renderer`` stress the corners. Reported per setup: the chosen method's error
against the truth (median, max), which method was chosen, poses used, and every seed's row.

``picks``:
each scene is a ``benchmarks.pick`` scene (``scene_specs``: one graspable catalog object with
``--objects 1``, seed S + i) picked three times through the console's pipeline, with the pick
benchmark's own trial (``benchmarks.pick.run_scene``, planner "ours", ground-truth masks, judged in
physics), in three cells that differ only in the camera:

- ``unperturbed``: the cell's default camera, whose frames carry its true pose;
- ``perturbed``: the camera moved by ``--translation-m`` along a seeded random direction and turned by
  ``--rotation-deg`` about a seeded random axis through its optical centre, while its frames still carry
  the default pose (a camera bumped, or mounted where the drawing said it would not be);
- ``calibrated``: the same moved camera, its frames carrying the pose an eye-to-hand calibration of it
  measured (``calibration.sim.run_sim_calibration`` on that camera, ``--poses`` board views, the same
  renderer as the picks), written to a camera-pose file and read back as ``--camera-pose FILE`` is.

Reported: ``pick_success`` under each, the calibration's errors against the moved camera's truth per
scene (median and max), per-scene rows, wall time and the machine's load. Seeds that tuned anything
must not be the seeds reported.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from benchmarks._report import write_report
from benchmarks.pick import Planners, run_scene, scene_specs
from calibration.cli import camera_pose_of
from calibration.sim import SimCalibrationConfig, run_sim_calibration
from core.camera_pose import load_camera_pose, save_camera_pose
from manipulation import DEFAULT_MIN_SCORE
from sim.camera import CameraConfig, camera_at, camera_pose

FloatArray = npt.NDArray[np.float64]

CONDITIONS = ("unperturbed", "perturbed", "calibrated")


@dataclass(frozen=True)
class Perturbation:
    """A rigid move of the camera in its own frame: ``translation_m`` along a unit direction, then
    ``rotation_deg`` about a unit axis through the optical centre."""

    direction: tuple[float, float, float]
    axis: tuple[float, float, float]
    translation_m: float
    rotation_deg: float

    @staticmethod
    def seeded(seed: int, translation_m: float, rotation_deg: float) -> Perturbation:
        rng = np.random.default_rng([seed, 2409])
        direction = rng.normal(size=3)
        axis = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        axis /= np.linalg.norm(axis)
        return Perturbation(tuple(float(v) for v in direction), tuple(float(v) for v in axis),  # type: ignore[arg-type]
                            float(translation_m), float(rotation_deg))

    def matrix(self) -> FloatArray:
        """The move as a 4x4 in the camera frame (right-multiplied onto ``cam_to_world``)."""
        axis = np.asarray(self.axis)
        angle = np.deg2rad(self.rotation_deg)
        k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
        move = np.eye(4)
        move[:3, :3] = np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)
        move[:3, 3] = np.asarray(self.direction) * self.translation_m
        return move


def _rate(trials: list[dict[str, Any]]) -> float | None:
    return float(np.mean([t["success"] for t in trials])) if trials else None


def run(scenes: int, seed: int, *, objects: int, poses: int, translation_m: float, rotation_deg: float,
        min_score: float) -> dict[str, Any]:
    """Every scene under the three cameras; the payload of ``--json``."""
    kit = Planners()
    nominal = CameraConfig()
    nominal_pose = camera_pose(nominal)
    rows: list[dict[str, Any]] = []
    trials: dict[str, list[dict[str, Any]]] = {name: [] for name in CONDITIONS}
    with tempfile.TemporaryDirectory(prefix="calibration-bench-") as scratch:
        for i, spec in enumerate(scene_specs(scenes, seed, objects)):
            move = Perturbation.seeded(spec.seed, translation_m, rotation_deg)
            moved = camera_at(nominal, nominal_pose @ move.matrix())
            started = time.perf_counter()
            result = run_sim_calibration(SimCalibrationConfig(seed=spec.seed, poses=poses, camera=moved, use_egl=False))
            calibrate_s = time.perf_counter() - started
            path = save_camera_pose(Path(scratch) / f"camera-{spec.seed}.json", camera_pose_of(result))
            calibrated_pose = load_camera_pose(path).cam_to_world
            by_condition = {
                "unperturbed": run_scene(spec, ["ours"], min_score, kit),
                "perturbed": run_scene(spec, ["ours"], min_score, kit, camera=moved, reported_camera_pose=nominal_pose),
                "calibrated": run_scene(spec, ["ours"], min_score, kit, camera=moved,
                                        reported_camera_pose=calibrated_pose),
            }
            for name, got in by_condition.items():
                trials[name].extend(got)
            true_error_mm = float(np.linalg.norm(calibrated_pose[:3, 3] - camera_pose(moved)[:3, 3]) * 1000.0)
            rows.append({
                "scene_seed": spec.seed,
                "entries": list(spec.entries or ()),
                "perturbation": {"direction": list(move.direction), "axis": list(move.axis)},
                "translation_error_mm": round(result.translation_error_mm, 4),
                "rotation_error_deg": round(result.rotation_error_deg, 5),
                "camera_in_world_error_mm": round(true_error_mm, 4),
                "method": result.calibration.method,
                "poses_used": result.calibration.pairs,
                "calibrate_s": round(calibrate_s, 2),
                **{name: [{"success": t["success"], "failure": t["failure"], "reason": t["reason"]} for t in got]
                   for name, got in by_condition.items()},
            })
            print(f"[calibration] scene {i + 1}/{scenes} (seed {spec.seed}): "
                  + ", ".join(f"{name} {sum(t['success'] for t in got)}/{len(got)}" for name, got in by_condition.items())
                  + f"; calibrated {result.translation_error_mm:.2f} mm {result.rotation_error_deg:.3f} deg",
                  file=sys.stderr, flush=True)
    translation = [r["translation_error_mm"] for r in rows]
    rotation = [r["rotation_error_deg"] for r in rows]
    payload: dict[str, Any] = {
        **{name: {"pick_success": _rate(trials[name]), "picks": len(trials[name]),
                  "failures_by_kind": _count(t["failure"] for t in trials[name] if t["failure"])}
           for name in CONDITIONS},
        "calibrated_minus_unperturbed": None if not rows else round(
            (_rate(trials["calibrated"]) or 0.0) - (_rate(trials["unperturbed"]) or 0.0), 4),
        "calibration": {
            "translation_error_mm_median": float(np.median(translation)) if rows else None,
            "translation_error_mm_max": float(np.max(translation)) if rows else None,
            "rotation_error_deg_median": float(np.median(rotation)) if rows else None,
            "rotation_error_deg_max": float(np.max(rotation)) if rows else None,
            "poses": poses,
        },
        "perturbation": {"translation_m": translation_m, "rotation_deg": rotation_deg},
        "scenes": rows,
    }
    return payload


def _count(values: Any) -> dict[str, int]:
    counts: dict[str, int] = {}
    for value in values:
        counts[value] = counts.get(value, 0) + 1
    return counts


SETUPS = ("eye-to-hand", "eye-in-hand")


def accuracy(setups: Sequence[str], seeds: int, seed: int, *, poses: int, rgb_noise: float,
             tiny_renderer: bool) -> dict[str, Any]:
    """Every setup calibrated on seeds seed .. seed + seeds - 1; the payload of ``accuracy --json``."""
    from calibration.sim_eye_in_hand import EyeInHandConfig, run_eye_in_hand_calibration

    use_egl = False if tiny_renderer else None
    out: dict[str, Any] = {}
    for setup in setups:
        rows: list[dict[str, Any]] = []
        for s in range(seed, seed + seeds):
            started = time.perf_counter()
            if setup == "eye-in-hand":
                result: Any = run_eye_in_hand_calibration(EyeInHandConfig(seed=s, poses=poses, rgb_noise_std=rgb_noise,
                                                                          use_egl=use_egl))
            else:
                result = run_sim_calibration(SimCalibrationConfig(seed=s, poses=poses, rgb_noise_std=rgb_noise,
                                                                  use_egl=use_egl))
            cal = result.calibration
            worst = max(result.method_errors.items(), key=lambda item: item[1][0])
            rows.append({"seed": s, "translation_error_mm": round(result.translation_error_mm, 4),
                         "rotation_error_deg": round(result.rotation_error_deg, 5), "method": cal.method,
                         "poses_used": cal.pairs, "worst_method": worst[0],
                         "worst_method_translation_error_mm": round(worst[1][0], 4),
                         "seconds": round(time.perf_counter() - started, 2)})
            print(f"[calibration] {setup} seed {s}: {result.translation_error_mm:.3f} mm "
                  f"{result.rotation_error_deg:.4f} deg ({cal.method}, {cal.pairs} poses)", file=sys.stderr, flush=True)
        translation = [r["translation_error_mm"] for r in rows]
        rotation = [r["rotation_error_deg"] for r in rows]
        out[setup] = {
            "seeds": [seed, seed + seeds - 1],
            "translation_error_mm_median": float(np.median(translation)),
            "translation_error_mm_max": float(np.max(translation)),
            "rotation_error_deg_median": float(np.median(rotation)),
            "rotation_error_deg_max": float(np.max(rotation)),
            "poses_used_max": int(max(r["poses_used"] for r in rows)),
            "methods_chosen": _count(r["method"] for r in rows),
            "runs": rows,
        }
    return {"poses": poses, "rgb_noise_std": rgb_noise, "renderer": "tiny" if tiny_renderer else "egl",
            "setups": out}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.calibration", description=(__doc__ or "").splitlines()[0],
                                     epilog="Prints the JSON; --json also writes it. Progress goes to stderr.")
    parser.add_argument("mode", choices=("accuracy", "picks"), help="what to measure (see the module docstring)")
    parser.add_argument("--setup", default="eye-to-hand,eye-in-hand", help="accuracy: comma-separated setups")
    parser.add_argument("--seeds", type=int, default=10, help="accuracy: calibrations per setup (default 10)")
    parser.add_argument("--rgb-noise", type=float, default=0.0, metavar="STD", help="accuracy: RGB noise, grey levels")
    parser.add_argument("--tiny-renderer", action="store_true", help="accuracy: the CPU renderer, not EGL")
    parser.add_argument("--scenes", type=int, default=30, help="picks: scenes (default 30)")
    parser.add_argument("--seed", type=int, default=61000, help="first scene seed; scene i uses seed + i (default 61000)")
    parser.add_argument("--objects", type=int, default=1, help="objects per scene, every one a target (default 1)")
    parser.add_argument("--poses", type=int, default=15, help="board views per calibration, 3-60 (default 15)")
    parser.add_argument("--translation-m", type=float, default=0.02, help="how far the camera is moved (default 0.02)")
    parser.add_argument("--rotation-deg", type=float, default=3.0, help="how far it is turned (default 3)")
    parser.add_argument("--min-score", type=float, default=DEFAULT_MIN_SCORE, help="grasp score threshold")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the results here")
    args = parser.parse_args(argv)
    if args.scenes < 1 or args.seeds < 1 or args.objects < 1 or not 3 <= args.poses <= 60:
        parser.error("--scenes, --seeds and --objects must be >= 1, --poses in [3, 60]")
    setups = [name.strip() for name in args.setup.split(",") if name.strip()]
    if not setups or any(name not in SETUPS for name in setups):
        parser.error(f"--setup takes {', '.join(SETUPS)} (comma-separated)")
    if not (0.0 <= args.translation_m <= 0.2 and 0.0 <= args.rotation_deg <= 20.0):
        parser.error("--translation-m must be in [0, 0.2] and --rotation-deg in [0, 20]")
    command = "python -m benchmarks.calibration " + " ".join(argv if argv is not None else sys.argv[1:])
    load_start = [round(v, 2) for v in os.getloadavg()]
    started = time.perf_counter()
    if args.mode == "accuracy":
        payload = accuracy(setups, args.seeds, args.seed, poses=args.poses, rgb_noise=args.rgb_noise,
                           tiny_renderer=args.tiny_renderer)
    else:
        payload = run(args.scenes, args.seed, objects=args.objects, poses=args.poses, translation_m=args.translation_m,
                      rotation_deg=args.rotation_deg, min_score=args.min_score)
    write_report({
        "command": command,
        "mode": args.mode,
        "seed": args.seed,
        "objects": args.objects,
        "wall_seconds": round(time.perf_counter() - started, 1),
        "cpu_count": os.cpu_count(),
        "load_average_start": load_start,
        "load_average_end": [round(v, 2) for v in os.getloadavg()],
        **payload,
    }, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
