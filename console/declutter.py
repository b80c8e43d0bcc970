"""The console's "Clear the table": pick every object (or every match of a query) into the tray.

A run is the session's own commands in a loop, so every round is what an operator would see and the
recording would hold if they pressed the buttons: Detect, the selection of a target and its grasp,
Execute (its own episode). Which grasp a round takes and when failures end the run are the pipeline's
table-clearing policy (:class:`pipeline.declutter.ClearingPolicy`), the same rules the clutter-removal
benchmark measures. Targets are taken best detection score first; objects already in the tray and
objects with no grasp left to try are skipped.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
import numpy.typing as npt

from console.errors import SessionError
from console.snapshot import SessionSnapshot
from core.cell import Box, PickOutcome
from core.detection import DetectionResult
from core.grasp import GraspCandidate
from pipeline.declutter import DEFAULT_MAX_CONSECUTIVE_FAILURES, ClearingPolicy

DeclutterEnd = Literal["nothing left", "stopped", "repeated failures", "attempt limit"]
"""Why a run ended: the table (or the query's matches) is clear, or nothing left has a grasp to try;
Stop; the policy's limit on consecutive failures; the run's limit on attempts."""
DECLUTTER_ALL_QUERY = "object"
"""What an empty query means: every object on the table."""
DEFAULT_MAX_ATTEMPTS = 30
"""A run stops after this many attempts whatever happens (a table of ten objects needs far fewer)."""


@dataclass(frozen=True)
class DeclutterReport:
    """How a run went: picks executed, how many succeeded, and why it ended."""

    query: str
    picks: int
    successes: int
    end: DeclutterEnd


class ClearingSession(Protocol):
    """What a run uses of the session: its commands, its state and its status line."""

    @property
    def stop_count(self) -> int: ...

    def detect(self, query: str) -> DetectionResult: ...

    def select_detection(self, index: int) -> list[GraspCandidate]: ...

    def select_grasp(self, index: int) -> GraspCandidate: ...

    def execute(self) -> PickOutcome: ...

    def snapshot(self) -> SessionSnapshot: ...

    def record_event(self, text: str, level: str = "INFO") -> None: ...

    def announce(self, message: str) -> None: ...


def _inside_xy(point: npt.ArrayLike, box: Box) -> bool:
    lo, hi = box
    p = np.asarray(point, dtype=np.float64)
    return bool(lo[0] <= p[0] <= hi[0] and lo[1] <= p[1] <= hi[1])


def clear_table(
    session: ClearingSession,
    query: str | None = None,
    *,
    max_attempts: int = DEFAULT_MAX_ATTEMPTS,
    max_consecutive_failures: int = DEFAULT_MAX_CONSECUTIVE_FAILURES,
) -> DeclutterReport:
    """Run "Clear the table" on ``session`` (see the module docstring); ends on Stop, when nothing is
    left to pick, or by the policy's limits. Raises ``SessionError`` only for a refusal that is not
    the run's own business (the first Detect refused, say), as the session's commands do."""
    text = (query or "").strip() or DECLUTTER_ALL_QUERY
    stops = session.stop_count
    policy = ClearingPolicy(max_consecutive_failures, max_attempts=max_attempts)
    picks = 0
    end: DeclutterEnd = "nothing left"
    session.record_event(f"declutter query={text!r}")
    session.announce(f"Clearing the table ({text!r})...")

    def stopped() -> bool:
        return session.stop_count != stops

    while not stopped():
        try:
            session.detect(text)
            choice = _next_grasp(session, policy, stopped)
        except SessionError:
            if stopped():
                break
            raise
        if stopped():
            break
        if choice is None:
            end = "nothing left"
            break
        object_id, grasp_index = choice
        grasp = session.select_grasp(grasp_index)
        session.announce(f"Clearing the table: attempt {policy.attempts + 1}, object {object_id}...")
        try:
            outcome = session.execute()
        except SessionError:
            if stopped():
                break
            policy.refuse(grasp)  # refused before the arm moved: choose again without it
            continue
        else:
            picks += 1
            if outcome.failure == "stopped":
                end = "stopped"
                break
            limit = policy.record(outcome.success, grasp)
        if limit is not None:
            end = limit
            break
    if stopped():
        end = "stopped"
    report = DeclutterReport(query=text, picks=picks, successes=policy.successes, end=end)
    message = f"Clearing the table ended ({end}): {report.successes} of {picks} picks succeeded."
    session.record_event(message, "INFO" if end == "nothing left" else "WARN")
    session.announce(message)
    return report


def _next_grasp(session: ClearingSession, policy: ClearingPolicy, stopped: Callable[[], bool]) -> tuple[int, int] | None:
    """(object id, grasp index) of the best target still on the table that has a grasp left to try,
    planning the targets in detection order; None when there is none (or Stop was pressed)."""
    snapshot = session.snapshot()
    tray = snapshot.regions.get("tray")
    for index, detection in enumerate(snapshot.detections):
        if tray is not None and _inside_xy(detection.proposal.center, tray):
            continue
        grasps = session.select_detection(index)
        if stopped():
            return None
        usable = [g for g in grasps if g.valid]
        best: GraspCandidate | None = policy.choose(usable, lambda g: g)
        if best is not None:
            return snapshot.object_id(detection), next(i for i, g in enumerate(grasps) if g is best)
    return None
