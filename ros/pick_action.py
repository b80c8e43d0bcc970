"""The pick as a ROS 2 action: ``pick`` (pick_console_interfaces/action/Pick), served next to the sim.

Goal: a query ("the red cube") and an optional grasp override (a world-frame gripper pose, checked and
scored like any candidate). The server observes a fresh frame, grounds the query (best detection above the
threshold), plans grasps, takes the best valid one (or the override) and executes it in the work cell.

Feedback: one message when each phase starts (approach, grasp, lift, carry, place, retreat).
Result: the outcome from physics (success, grasped, held, in tray, failed phase, failure kind, reason);
a goal that never reached the arm fails at phase "detect" or "plan" with failure no_detection,
no_valid_grasp or bad_goal. Status: SUCCEEDED on success, CANCELED when a cancel stopped it, ABORTED
otherwise. Cancel = the console's Stop: the arm halts at the next control step and stays there.

One goal at a time: a goal that arrives while another runs is rejected (the console refuses a second
Execute the same way).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import Point
from pick_console_interfaces.action import Pick
from rclpy.action.server import ActionServer, CancelResponse, GoalResponse, ServerGoalHandle
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node

from core.cell import ExecutionStep, PickOutcome, TargetError
from core.grasp import PICK_PHASES, PickPhase
from manipulation import PlanError
from perception import QueryError
from pipeline import PickPipeline
from ros import conversions as cv
from ros.names import PICK_ACTION


@dataclass
class PickRecord:
    """What the server did with one goal (for logs and tests)."""

    query: str
    status: str
    result: Pick.Result
    feedback: list[str]


class PickActionServer:
    """Serves :data:`ros.names.PICK_ACTION` on ``node`` over a pick pipeline (its cell holds the arm).

    on_begin / on_end: called around the arm's motion (the sim publisher pauses its timers then);
    on_step: the cell's step reports during the motion (joint states, camera frames).
    """

    def __init__(
        self,
        node: Node,
        pipeline: PickPipeline,
        *,
        on_begin: Callable[[], None] | None = None,
        on_end: Callable[[], None] | None = None,
        on_step: Callable[[ExecutionStep], None] | None = None,
    ) -> None:
        self.node = node
        self.pipeline = pipeline
        self.on_begin, self.on_end, self.on_step = on_begin, on_end, on_step
        self.log = node.get_logger()
        self._lock = threading.Lock()
        self._active = False
        self._stop = threading.Event()
        self.records: list[PickRecord] = []
        self._server = ActionServer(
            node,
            Pick,
            PICK_ACTION,
            execute_callback=self._execute,
            # rclpy 9 annotates both callbacks as taking a CancelGoal request; at run time the goal
            # callback gets the goal and the cancel callback the goal handle (as documented)
            goal_callback=self._on_goal,  # type: ignore[arg-type]
            cancel_callback=self._on_cancel,  # type: ignore[arg-type]
            callback_group=ReentrantCallbackGroup(),
        )

    # ------------------------------------------------------------------ goal / cancel
    def _on_goal(self, goal: Pick.Goal) -> GoalResponse:
        with self._lock:
            if self._active:
                self.log.warning(f"pick goal '{goal.query}' rejected: another pick is running")
                return GoalResponse.REJECT
            self._active = True
            self._stop.clear()
        self.log.info(f"pick goal accepted: '{goal.query}'" + (" (grasp override)" if goal.use_grasp_override else ""))
        return GoalResponse.ACCEPT

    def _on_cancel(self, goal_handle: ServerGoalHandle) -> CancelResponse:
        self.log.info("pick cancel requested: stopping the arm")
        self._stop.set()
        return CancelResponse.ACCEPT

    # ------------------------------------------------------------------ execute
    def _execute(self, goal_handle: ServerGoalHandle) -> Pick.Result:
        goal: Pick.Goal = goal_handle.request
        feedback: list[str] = []
        try:
            result = self._run(goal_handle, goal, feedback)
        except Exception as exc:  # a bug must not take the server down; the client gets the reason
            self.log.error(f"pick failed: {type(exc).__name__}: {exc}")
            result = _not_attempted("plan", "bad_goal", f"internal error: {type(exc).__name__}: {exc}")
        finally:
            with self._lock:
                self._active = False
        if result.success:
            goal_handle.succeed()
            status = "succeeded"
        elif goal_handle.is_cancel_requested:
            goal_handle.canceled()
            status = "canceled"
        else:
            goal_handle.abort()
            status = "aborted"
        self.records.append(PickRecord(str(goal.query), status, result, feedback))
        self.log.info(f"pick '{goal.query}' {status}: {result.reason}")
        return result

    def _run(self, goal_handle: ServerGoalHandle, goal: Pick.Goal, feedback: list[str]) -> Pick.Result:
        pipeline = self.pipeline
        try:
            queries = pipeline.parse_queries(str(goal.query))
        except QueryError as exc:
            return _not_attempted("detect", "bad_goal", str(exc))
        if len(queries) != 1:
            return _not_attempted("detect", "bad_goal", "a pick goal names one object: one query, no ';'")
        frame = pipeline.observe()
        result = pipeline.detect(frame, queries[0])
        best = result.best
        if best is None:
            return _not_attempted(
                "detect", "no_detection", f"nothing matches '{queries[0]}' above the threshold {result.threshold:.2f}"
            )
        if goal_handle.is_cancel_requested:
            return _not_attempted("detect", "stopped", "canceled before the arm moved")
        target = pipeline.target_from_detection(frame, result, best)
        grasps = pipeline.plan(frame, target)
        if goal.use_grasp_override:
            grasp = pipeline.rescore(grasps, cv.matrix_from_pose(goal.grasp_pose))
            if not grasp.valid:
                return _not_attempted("plan", "no_valid_grasp", f"grasp override refused: {grasp.refusal}", best.score)
        else:
            valid = grasps.valid()
            if not valid:
                reasons = sorted({str(g.refusal) for g in grasps.candidates})[:3]
                return _not_attempted(
                    "plan", "no_valid_grasp",
                    f"no valid grasp among {len(grasps.candidates)} candidates ({'; '.join(reasons) or 'none proposed'})",
                    best.score,
                )
            grasp = valid[0]
        try:
            plan = pipeline.make_plan(grasp)
        except PlanError as exc:
            return _not_attempted("plan", "no_valid_grasp", str(exc), best.score)
        if goal_handle.is_cancel_requested:
            return _not_attempted("plan", "stopped", "canceled before the arm moved", best.score)

        def on_phase(phase: PickPhase) -> None:
            feedback.append(phase)
            msg = Pick.Feedback(
                phase=phase,
                phase_index=PICK_PHASES.index(phase),
                phase_count=len(PICK_PHASES),
                sim_time_s=float(self._sim_time()),
            )
            goal_handle.publish_feedback(msg)  # type: ignore[arg-type]  # rclpy wraps the Feedback itself

        if self.on_begin is not None:
            self.on_begin()
        try:
            outcome = pipeline.execute(plan, target, on_step=self.on_step, on_phase=on_phase, stop=self._stop)
        except TargetError as exc:
            return _not_attempted("plan", "bad_goal", f"cannot execute: {exc}", best.score)
        finally:
            if self.on_end is not None:
                self.on_end()
        return result_from_outcome(outcome, best.score)

    def _sim_time(self) -> float:
        value = getattr(self.pipeline.cell, "sim_time_s", 0.0)
        return float(value) if isinstance(value, int | float) else 0.0


def result_from_outcome(outcome: PickOutcome, detection_score: float) -> Pick.Result:
    final = np.asarray(outcome.object_final_position, dtype=np.float64).reshape(-1)
    final = final if final.size == 3 else np.zeros(3)
    return Pick.Result(
        success=bool(outcome.success),
        grasped=bool(outcome.grasped),
        held_after_carry=bool(outcome.held_after_carry),
        in_tray=bool(outcome.in_tray),
        failed_phase=outcome.failed_phase or "",
        failure=outcome.failure or "",
        reason=str(outcome.reason),
        target_label=str(outcome.target_label),
        detection_score=float(detection_score),
        sim_seconds=float(outcome.sim_seconds),
        phases_completed=[str(p) for p in outcome.phases_completed],
        object_final_position=Point(x=float(final[0]), y=float(final[1]), z=float(final[2])),
    )


def _not_attempted(phase: str, failure: str, reason: str, score: float = 0.0) -> Pick.Result:
    return Pick.Result(success=False, failed_phase=phase, failure=failure, reason=reason, detection_score=float(score))
