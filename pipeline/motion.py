"""The motion of one pick, planned and checked before the arm moves: what the console previews and
the cell runs.

:class:`MotionCheck` is the answer of :meth:`pipeline.PickPipeline.plan_motion`: the planned
:class:`core.trajectory.PickMotion` (None when no motion was found) and the verdict of the check in
the twin (``pipeline.twin``); ``ok`` only when both succeeded. A refused check says why in operator
words and which failure kind it is, so the console can show it and the recording can keep it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from core.cell import FailureKind
from core.grasp import PickPhase
from core.trajectory import PickMotion


@dataclass(frozen=True)
class MotionCheck:
    """A planned and checked pick motion.

    motion: the motion (None when planning failed). ok: planned and passed the twin's check.
    reason: the verdict in words ("clear" or why not). kind: the failure kind when refused
    ("no_motion" or "refused_by_check"). phase: the phase the refusal is about. timings_ms: how long
    planning, timing and checking took ("plan", "time", "check", "total").
    """

    motion: PickMotion | None
    ok: bool
    reason: str
    kind: FailureKind | None = None
    phase: PickPhase | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, object]:
        """Plain JSON values: what a recording keeps of the check (the motion's samples included)."""
        return {
            "ok": self.ok,
            "reason": self.reason,
            "kind": self.kind,
            "phase": self.phase,
            "timings_ms": dict(self.timings_ms),
            "motion": None if self.motion is None else self.motion.to_dict(),
        }
