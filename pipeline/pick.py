"""The pick pipeline over a work cell (see the package docstring for why there is exactly one).

Typical use, as the console's session does it::

    pipeline = PickPipeline(cell, detector)
    frame = pipeline.observe()
    result = pipeline.detect(frame, "the red mug")
    grasps = pipeline.plan(frame, pipeline.target_from_detection(frame, result, result.detections[0]))
    plan = pipeline.make_plan(grasps.valid()[0])
    check = pipeline.plan_motion(plan, grasps.target)   # planned, timed, checked in the twin
    outcome = pipeline.execute(plan, grasps.target, check=check)

A pipeline without a detector plans on targets given by masks (``target_from_mask``), as the pick
benchmark does with the sim's ground-truth segmentation. A pipeline over a cell without an arm (a
camera and its layout, as the ROS detection node has) detects only.

Motion is the same for every arm: the cell describes its arm (``describe_arm``: URDF, planning
joints, limits), the pipeline plans the whole pick with ``manipulation.motion`` against the cell's
fixtures and the observed scene, checks it in its own pybullet twin (``pipeline.twin``), and only a
motion that passed goes to the cell. Grasp reachability is asked of the same motion stack.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from core.cell import (
    BoundedWorkspace,
    PhaseCallback,
    PickingArm,
    PickOutcome,
    PickTarget,
    SensingCell,
    StepCallback,
    WorkCell,
)
from core.detection import Detection, DetectionResult, QueryParse
from core.frames import RGBDFrame
from core.grasp import GraspCandidate, PickPlan
from core.pointcloud import depth_to_points
from core.trajectory import MotionSegment, PickMotion
from manipulation import DEFAULT_MIN_SCORE, GraspPlanner, make_pick_plan
from manipulation.motion import CollisionScene, MotionConfig, PickMotionError, PickMotionPlanner, RobotModel
from perception import Detector, ProposalConfig, ProposalSet, QueryError, propose_objects, validate_query
from perception.depth_scale import DEFAULT_DEPTH_SCALE, DepthScaleConfig, correct_depth_scale
from pipeline.motion import MotionCheck
from pipeline.twin import TwinCheck, TwinScene

FloatArray = npt.NDArray[np.float64]

QUERY_SEPARATOR = ";"
MAX_QUERIES_AT_ONCE = 8
MAX_SCENE_POINTS = 60_000
"""Ground-truth targets: the rest of the frame is thinned to this many points for the planner."""
WARM_UP_QUERY = "object"
"""What :meth:`PickPipeline.warm_up` detects: every object, so there is something to plan on."""
WARM_UP_CATEGORY_QUERY = "the gadget"
"""A query naming a kind no catalog name ends with, checked against the model's vocabulary by the
warm-up: such a word is looked up, and the first look-up embeds the whole vocabulary (a catalog name is
known without one; "object" names no kind)."""


def split_queries(text: str) -> list[str]:
    """'red cube; blue ball' -> ['red cube', 'blue ball'] (empty parts dropped)."""
    return [part.strip() for part in text.split(QUERY_SEPARATOR) if part.strip()]


def merge_results(text: str, results: Sequence[DetectionResult]) -> DetectionResult:
    """Several queries' results as one: detections from all queries, best score first."""
    first = results[0]
    detections = sorted((d for r in results for d in r.detections), key=lambda d: -d.score)
    parse = QueryParse(
        text=text,
        target_phrase=" ; ".join(r.parse.target_phrase for r in results),
        relations=[rel for r in results for rel in r.parse.relations],
    )
    timings = dict(first.timings_ms)
    timings["total"] = max(r.timings_ms.get("total", 0.0) for r in results)
    return replace(
        first,
        parse=parse,
        detections=detections,
        timings_ms=timings,
        all_scores=[d for r in results for d in r.all_scores],
        relation_notes=[note for r in results for note in r.relation_notes],
        # one query's nearest objects say nothing about another's: named only when every query missed
        closest=sorted((c for r in results for c in r.closest), key=lambda c: -c[1])[:3] if not detections else [],
    )


@dataclass(frozen=True)
class GraspTarget:
    """What the grasp planner plans on: the object's cloud and the rest of the scene's (fixtures
    already masked out), with the mask that tells the cell which object it is."""

    object_points: FloatArray
    scene_points: FloatArray
    pick_target: PickTarget
    proposal_id: int | None = None
    """The detection's proposal, or None for a target given by a mask (e.g. ground truth)."""


@dataclass(frozen=True)
class GraspSet:
    """Ranked candidates for one target (valid first, best score first), and how they were made."""

    target: GraspTarget
    candidates: list[GraspCandidate]
    viewpoint: FloatArray
    plan_ms: float

    def valid(self) -> list[GraspCandidate]:
        return [g for g in self.candidates if g.valid]


class PickPipeline:
    """Frame -> proposals -> grounding -> grasp candidates -> pick plan, over one work cell.

    Holds no per-request state: every method takes what it needs and returns a value, so one
    pipeline serves the console, a benchmark loop or a ROS node from any thread. What it caches
    lives in the objects it owns: the grasp planner's planning contexts (``planner``; pass one to
    share it between pipelines, e.g. across a benchmark's scenes).
    """

    def __init__(
        self,
        cell: WorkCell | SensingCell,
        detector: Detector | None = None,
        *,
        planner: GraspPlanner | None = None,
        max_scene_points: int = MAX_SCENE_POINTS,
        depth_scale: DepthScaleConfig | None = DEFAULT_DEPTH_SCALE,
        motion: MotionConfig | None = None,
        twin: bool = True,
    ) -> None:
        """depth_scale: how each observed frame's global depth-scale error is measured against the
        cell's table and undone (``perception.depth_scale``); None takes frames as they come.
        motion: speeds of the planned motion. twin: check every motion in the twin before it runs
        (off only for measuring what the check adds)."""
        self.cell = cell
        self._detector = detector
        self.planner = planner if planner is not None else GraspPlanner()
        self.max_scene_points = int(max_scene_points)
        self.depth_scale = depth_scale
        self.motion_config = motion or MotionConfig()
        self.use_twin = twin
        # Pinocchio's data and the twin's pybullet client are scratch space: one motion question at a time.
        self._motion_lock = threading.Lock()
        self._robot: RobotModel | None = None
        self._twin: TwinCheck | None = None

    @property
    def arm_cell(self) -> WorkCell:
        """The cell as one with an arm; RuntimeError for a camera-only cell (detection only)."""
        if not isinstance(self.cell, PickingArm):
            raise RuntimeError("this pick pipeline's cell has no arm: it detects only")
        return self.cell  # type: ignore[return-value]

    def _robot_model(self) -> RobotModel:
        if self._robot is None:
            self._robot = RobotModel(self.arm_cell.describe_arm())
        return self._robot


    @property
    def detector(self) -> Detector:
        """The detector that grounds queries; RuntimeError for a pipeline built without one."""
        if self._detector is None:
            raise RuntimeError("this pick pipeline has no detector: it plans on targets given by masks only")
        return self._detector

    # ------------------------------------------------------------------ observe + propose
    def observe(self) -> RGBDFrame:
        """A fresh frame from the cell's camera, its depth scale checked against the table (a camera
        whose depth reads a few percent long or short would put every grasp centimetres off)."""
        frame = self.cell.capture()
        if self.depth_scale is not None:
            frame, _ = correct_depth_scale(frame, self.cell.table_height, self.depth_scale)
        return frame

    def proposal_config(self) -> ProposalConfig:
        """The detector's proposal settings with the cell's fixtures (robot links, tray) masked out."""
        return replace(self.detector.proposal_config, exclude_boxes=self.cell.fixture_boxes())

    def propose(self, frame: RGBDFrame) -> ProposalSet:
        """Objects found by geometry alone (no query), fixtures masked: what the scene view shows."""
        return propose_objects(frame, self.proposal_config(), self.detector.rays)

    # ------------------------------------------------------------------ ground
    def parse_queries(self, text: str) -> list[str]:
        """The queries in the operator's text ("red cube; blue ball"), each validated.

        Raises QueryError with a message for the operator when the text is empty, holds too many
        queries or a query is not acceptable.
        """
        queries = split_queries(text) if QUERY_SEPARATOR in text else [text]
        if not queries:
            raise QueryError("The query is empty: type what to pick, e.g. 'the red cube'.")
        if len(queries) > MAX_QUERIES_AT_ONCE:
            raise QueryError(
                f"Too many queries at once ({len(queries)}); at most {MAX_QUERIES_AT_ONCE}, separated by "
                f"'{QUERY_SEPARATOR}'."
            )
        for query in queries:
            validate_query(query)
        return queries

    def detect(self, frame: RGBDFrame, text: str) -> DetectionResult:
        """Ground the operator's text (validated by :meth:`parse_queries`) in the frame; several
        queries share one proposal + encoder pass and come back merged into one result."""
        queries = self.parse_queries(text)
        if len(queries) == 1:
            return self.detector.detect(
                frame, queries[0], proposal_config=self.proposal_config(), regions=self.cell.named_regions()
            )
        return merge_results(text, self.detect_many(frame, queries))

    def detect_many(self, frame: RGBDFrame, queries: Sequence[str]) -> list[DetectionResult]:
        """One result per query, all from one proposal + encoder pass, with the same fixture
        masking and regions as :meth:`detect`. The queries are taken as given (a program's, e.g.
        a benchmark's): operator text goes through :meth:`parse_queries` first."""
        return self.detector.detect_many(
            frame, list(queries), proposal_config=self.proposal_config(), regions=self.cell.named_regions()
        )

    # ------------------------------------------------------------------ grasp targets
    def target_from_detection(self, frame: RGBDFrame, result: DetectionResult, detection: Detection) -> GraspTarget:
        """The detection's cloud against the rest of the scene cloud of the frame it was found in."""
        proposal = detection.proposal
        others = result.scene_points[result.scene_segment != proposal.proposal_id]
        return GraspTarget(
            object_points=proposal.points,
            scene_points=others,
            pick_target=PickTarget(frame=frame, mask=proposal.mask, label=detection.query),
            proposal_id=proposal.proposal_id,
        )

    def target_from_mask(self, frame: RGBDFrame, mask: npt.NDArray[np.bool_], *, seed: int = 0, label: str = "") -> GraspTarget:
        """A target given by an image mask (ground truth, or an operator's own segmentation).

        The object's cloud is the mask back-projected; the scene cloud is every other valid pixel
        with the fixtures masked out, thinned (seeded) to ``max_scene_points``.
        """
        points, valid = depth_to_points(frame)
        keep = valid & ~self._fixture_pixels(points)
        object_points = points[keep & mask]
        rest = points[keep & ~mask]
        if len(rest) > self.max_scene_points:
            rng = np.random.default_rng(seed)
            rest = rest[np.sort(rng.choice(len(rest), self.max_scene_points, replace=False))]
        return GraspTarget(object_points, rest, PickTarget(frame=frame, mask=mask, label=label))

    def _fixture_pixels(self, points: FloatArray) -> npt.NDArray[np.bool_]:
        inside = np.zeros(points.shape[:-1], dtype=bool)
        with np.errstate(invalid="ignore"):
            for lo, hi in self.cell.fixture_boxes():
                inside |= np.all(points >= np.asarray(lo), axis=-1) & np.all(points <= np.asarray(hi), axis=-1)
        return inside

    # ------------------------------------------------------------------ plan
    @staticmethod
    def viewpoint(frame: RGBDFrame) -> FloatArray:
        """Where the planner looks from to orient surface normals: the camera that saw the target."""
        return np.asarray(frame.cam_to_world, dtype=np.float64)[:3, 3].copy()

    def plan(self, frame: RGBDFrame, target: GraspTarget, *, object_id: int | None = None) -> GraspSet:
        """Ranked grasp candidates for the target, reachability checked by the cell."""
        started = time.perf_counter()
        viewpoint = self.viewpoint(frame)
        candidates = self.planner.plan(
            target.object_points,
            target.scene_points,
            self.cell.table_height,
            reachability=self.arm_cell.reachability_check,
            object_id=object_id if object_id is not None else target.proposal_id,
            viewpoint=viewpoint,
        )
        return GraspSet(target, candidates, viewpoint, (time.perf_counter() - started) * 1000.0)

    def rescore(self, grasps: GraspSet, pose: npt.ArrayLike, *, object_id: int | None = None) -> GraspCandidate:
        """Check and score any pose for the grasp set's target exactly as :meth:`plan` does."""
        target = grasps.target
        return self.planner.rescore(
            pose,
            target.object_points,
            target.scene_points,
            self.cell.table_height,
            reachability=self.arm_cell.reachability_check,
            object_id=object_id if object_id is not None else target.proposal_id,
            viewpoint=grasps.viewpoint,
        )

    def make_plan(self, grasp: GraspCandidate, *, min_score: float = DEFAULT_MIN_SCORE) -> PickPlan:
        """The pick/place plan for a grasp, releasing at the cell's next place position.

        Raises ``manipulation.PlanError`` when the grasp may not be executed (refused, or scored
        below ``min_score``).
        """
        return make_pick_plan(grasp, self.arm_cell.place_position(), min_score=min_score)

    def warm_up(self, frame: RGBDFrame | None = None) -> None:
        """Detect and plan once on ``frame`` (default: a fresh one), keeping nothing, so that the first
        real request is as fast as the later ones: model weights, text embeddings, traced graphs and
        the planner's caches are ready."""
        frame = frame if frame is not None else self.observe()
        result = self.detect(frame, WARM_UP_QUERY)
        candidates = result.detections or result.all_scores
        if candidates:
            self.plan(frame, self.target_from_detection(frame, result, candidates[0]))
        self.detector.unknown_category(WARM_UP_CATEGORY_QUERY)

    # ------------------------------------------------------------------ motion
    def _motion_planner(self, target: GraspTarget) -> PickMotionPlanner:
        robot = self._robot_model()
        scene = CollisionScene(robot, self.cell.fixtures(), target.scene_points, target.object_points,
                               table_height=self.cell.table_height)
        return PickMotionPlanner(robot, scene, self.motion_config)

    def plan_motion(self, plan: PickPlan, target: GraspTarget) -> MotionCheck:
        """The whole pick's motion from where the arm is now: planned against the fixtures and the
        observed scene, timed within the arm's limits, then played in the twin. Never raises for a
        motion that cannot be had: the check says why (``ok`` False)."""
        cell = self.arm_cell
        started = time.perf_counter()
        with self._motion_lock:
            arm = cell.describe_arm()
            q_now = np.asarray(cell.joint_positions(), dtype=np.float64)[: len(arm.joint_names)]
            try:
                motion = self._motion_planner(target).plan(plan, q_now)
            except PickMotionError as error:
                total = (time.perf_counter() - started) * 1e3
                return MotionCheck(None, False, error.reason, kind="no_motion", phase=error.phase,
                                   timings_ms={"total": total})
            timings = dict(motion.timings_ms)
            if not self.use_twin:
                timings["total"] = (time.perf_counter() - started) * 1e3
                return MotionCheck(motion, True, f"planned: {motion.duration_s:.1f} s (not checked in the twin)",
                                   timings_ms=timings)
            check = self._check_locked(motion, target, q_now, plan.open_width)
        timings.update(check.timings_ms)
        timings["total"] = (time.perf_counter() - started) * 1e3
        return replace(check, timings_ms=timings)

    def check_motion(self, motion: PickMotion, target: GraspTarget, *, gripper_width_m: float | None = None) -> MotionCheck:
        """Play ``motion`` in the twin against the cell's fixtures and the target's observed scene,
        from where the arm is now: the check :meth:`plan_motion` ends with, for a motion from
        anywhere (a benchmark's crafted ones, a motion planned earlier)."""
        cell = self.arm_cell
        with self._motion_lock:
            arm = cell.describe_arm()
            q_now = np.asarray(cell.joint_positions(), dtype=np.float64)[: len(arm.joint_names)]
            return self._check_locked(motion, target, q_now, gripper_width_m)

    def _check_locked(self, motion: PickMotion, target: GraspTarget, q_now: FloatArray, width: float | None) -> MotionCheck:
        if self._twin is None:
            self._twin = TwinCheck(self.arm_cell.describe_arm())
        scene = TwinScene(self.cell.fixtures(), np.asarray(target.scene_points), np.asarray(target.object_points))
        verdict = self._twin.check(motion, scene, q_now, gripper_width_m=width)
        timings = {"check": verdict.check_ms}
        if not verdict.ok:
            return MotionCheck(motion, False, verdict.reason, kind="refused_by_check", phase=verdict.phase,
                               timings_ms=timings)
        if isinstance(self.cell, BoundedWorkspace):
            outside = self.cell.workspace_violation(motion)
            if outside is not None:
                return MotionCheck(motion, False, outside, kind="refused_by_check", timings_ms=timings)
        return MotionCheck(motion, True, f"planned and checked: {motion.duration_s:.1f} s, clear", timings_ms=timings)

    def _lift_from(self, target: GraspTarget):  # -> LiftPlanner
        def lift(q_now: FloatArray, height_m: float, width_m: float) -> MotionSegment | None:
            with self._motion_lock:
                return self._motion_planner(target).lift_from(q_now, height_m, width_m)

        return lift

    # ------------------------------------------------------------------ execute
    def execute(
        self,
        plan: PickPlan,
        target: GraspTarget,
        *,
        check: MotionCheck | None = None,
        on_step: StepCallback | None = None,
        on_phase: PhaseCallback | None = None,
        stop: threading.Event | None = None,
    ) -> PickOutcome:
        """Run the plan in the cell: the motion of ``check`` (planned and checked now when None);
        a motion that was not found or did not pass the twin never reaches the arm. The outcome
        comes from physics (or the cell's sensors)."""
        cell = self.arm_cell
        check = check if check is not None else self.plan_motion(plan, target)
        if not check.ok or check.motion is None:
            phase = check.phase or "approach"
            return PickOutcome(
                success=False, grasped=False, held_after_carry=False, in_tray=False, failed_phase=phase,
                reason=f"refused before moving: {check.reason}", failure=check.kind or "no_motion",
            )
        return cell.execute(plan, target.pick_target, check.motion, on_step=on_step, on_phase=on_phase, stop=stop,
                            lift_from=self._lift_from(target))

    def close(self) -> None:
        """Release the twin's pybullet client."""
        with self._motion_lock:
            if self._twin is not None:
                self._twin.close()
                self._twin = None
