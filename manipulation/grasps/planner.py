"""The grasp planner: one object that holds its settings, the gripper model and its own context cache."""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict

import numpy as np
import numpy.typing as npt

from core.grasp import Approach, GraspCandidate
from manipulation.grasps import scoring
from manipulation.grasps.candidates import generate
from manipulation.grasps.checks import evaluate, evaluate_many, with_reach
from manipulation.grasps.config import GraspPlannerConfig, Reachability
from manipulation.grasps.context import PlanningContext, make_context
from manipulation.gripper import PandaGripper

DEFAULT_CACHED_CONTEXTS = 4


def _fingerprint(*arrays: npt.ArrayLike | None) -> str:
    """A digest of the arrays' shapes and float64 contents (None counts as a value of its own)."""
    # sha256: hardware-accelerated on most CPUs, several times faster here than blake2b on a scene cloud
    h = hashlib.sha256()
    for a in arrays:
        if a is None:
            h.update(b"none")
            continue
        arr = np.ascontiguousarray(np.asarray(a, dtype=np.float64))
        h.update(str(arr.shape).encode())
        h.update(arr.data)
    return h.hexdigest()[:32]


class GraspPlanner:
    """Ranked grasp candidates for object clouds, and the same check for any pose (:meth:`rescore`).

    The planning context of a target (voxelised cloud, normals, cropped scene) is kept in this
    planner's own cache, keyed on the inputs' contents and the settings, holding the last
    ``max_cached_contexts`` targets: re-scoring a pose the operator drags costs one evaluation, not
    a new context. Two planners share nothing. Methods may be called from any thread.
    """

    def __init__(
        self,
        config: GraspPlannerConfig | None = None,
        gripper: PandaGripper | None = None,
        *,
        max_cached_contexts: int = DEFAULT_CACHED_CONTEXTS,
    ) -> None:
        self.config = config if config is not None else GraspPlannerConfig()
        self.gripper = gripper if gripper is not None else PandaGripper()
        self.max_cached_contexts = max(0, int(max_cached_contexts))
        self._lock = threading.Lock()
        self._contexts: OrderedDict[tuple[str, str], PlanningContext] = OrderedDict()

    # ------------------------------------------------------------------ cache
    def context(
        self,
        object_points: npt.ArrayLike,
        scene_points: npt.ArrayLike | None,
        table_height: float,
        viewpoint: npt.ArrayLike | None = None,
    ) -> PlanningContext:
        """The planning context for these inputs: from the cache when the same target was planned
        or re-scored recently, else built (and cached)."""
        if not self.max_cached_contexts:
            return make_context(object_points, scene_points, table_height, self.gripper, self.config, viewpoint)
        key = (
            _fingerprint(object_points, scene_points, viewpoint, np.array([float(table_height)])),
            repr(self.config),  # the settings are a mutable dataclass: a changed knob is a new context
        )
        with self._lock:
            ctx = self._contexts.get(key)
            if ctx is not None:
                self._contexts.move_to_end(key)
                return ctx
        ctx = make_context(object_points, scene_points, table_height, self.gripper, self.config, viewpoint)
        with self._lock:
            self._contexts[key] = ctx
            self._contexts.move_to_end(key)
            while len(self._contexts) > self.max_cached_contexts:
                self._contexts.popitem(last=False)
        return ctx

    def clear_cache(self) -> None:
        """Forget every cached context (e.g. to time planning from scratch)."""
        with self._lock:
            self._contexts.clear()

    @property
    def cached_contexts(self) -> int:
        """How many contexts the cache holds now."""
        with self._lock:
            return len(self._contexts)

    # ------------------------------------------------------------------ plan / rescore
    def plan(
        self,
        object_points: npt.ArrayLike,
        scene_points: npt.ArrayLike | None,
        table_height: float,
        *,
        reachability: Reachability | None = None,
        object_id: int | None = None,
        viewpoint: npt.ArrayLike | None = None,
    ) -> list[GraspCandidate]:
        """Ranked grasp candidates (valid first, best score first; refused ones after, with reasons).

        object_points: (N, 3) world-frame cloud of the target. scene_points: (M, 3) world-frame cloud of
        the rest of the scene (may include the target's points; see the package docstring).
        table_height: world z of the table top. reachability: optional ``pose (4x4) -> (ok, reason)``,
        asked within the budget of ``max_reach_checks`` / ``enough_reachable``. object_id: stored on
        every candidate. viewpoint: the camera position (world), to orient the normals.
        """
        ctx = self.context(object_points, scene_points, table_height, viewpoint)
        cfg = ctx.config
        candidates = scoring.rank(
            evaluate_many(generate(ctx), ctx, reachability, object_id, ask_reach=False)
        )
        if reachability is None:
            return candidates
        checked: list[GraspCandidate] = []
        refused: list[GraspCandidate] = []
        asked: dict[Approach, int] = {"top": 0, "side": 0}
        n_ok = 0
        for c in candidates:
            if c.refusal is not None:
                refused.append(c)
                continue
            if cfg.enough_reachable is not None and n_ok >= cfg.enough_reachable:
                continue
            if cfg.max_reach_checks is not None and asked[c.approach] >= cfg.max_reach_checks:
                continue
            asked[c.approach] += 1
            c = with_reach(c, reachability, cfg)
            n_ok += c.refusal is None
            checked.append(c)
        return scoring.rank(checked + refused)

    def rescore(
        self,
        pose: npt.ArrayLike,
        object_points: npt.ArrayLike,
        scene_points: npt.ArrayLike | None,
        table_height: float,
        *,
        reachability: Reachability | None = None,
        object_id: int | None = None,
        viewpoint: npt.ArrayLike | None = None,
    ) -> GraspCandidate:
        """Check and score any grasp pose (e.g. one the operator dragged) exactly as :meth:`plan`
        does; the width is recomputed from the object points between the pads at this pose."""
        ctx = self.context(object_points, scene_points, table_height, viewpoint)
        return evaluate(pose, ctx, reachability, object_id)


def plan_grasps(
    object_points: npt.ArrayLike,
    scene_points: npt.ArrayLike | None,
    table_height: float,
    gripper: PandaGripper | None = None,
    reachability: Reachability | None = None,
    config: GraspPlannerConfig | None = None,
    *,
    object_id: int | None = None,
    viewpoint: npt.ArrayLike | None = None,
) -> list[GraspCandidate]:
    """:meth:`GraspPlanner.plan` on a planner of its own (nothing is cached between calls)."""
    return GraspPlanner(config, gripper, max_cached_contexts=0).plan(
        object_points, scene_points, table_height, reachability=reachability, object_id=object_id, viewpoint=viewpoint
    )


def rescore(
    pose: npt.ArrayLike,
    object_points: npt.ArrayLike,
    scene_points: npt.ArrayLike | None,
    table_height: float,
    gripper: PandaGripper | None = None,
    reachability: Reachability | None = None,
    config: GraspPlannerConfig | None = None,
    *,
    object_id: int | None = None,
    viewpoint: npt.ArrayLike | None = None,
) -> GraspCandidate:
    """:meth:`GraspPlanner.rescore` on a planner of its own (the context is built anew every call:
    hold a :class:`GraspPlanner` to re-score while dragging)."""
    return GraspPlanner(config, gripper, max_cached_contexts=0).rescore(
        pose, object_points, scene_points, table_height, reachability=reachability, object_id=object_id,
        viewpoint=viewpoint,
    )
