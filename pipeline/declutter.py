"""The one table-clearing policy: which grasp to try next, and when a clearing run stops.

Clearing a table is a loop: observe, choose a grasp, execute it, judge the outcome. The console's
"Clear the table" (``console.session.Session.declutter``) and the clutter-removal benchmark
(``benchmarks.clutter``) both run that loop through :class:`ClearingPolicy`, so the rules an operator
watches are the rules the benchmark measures:

- **Never the same failed grasp twice.** A grasp whose attempt failed is remembered for the rest of the
  run, and a grasp at the same place in the same orientation (:func:`core.grasp.same_grasp`) is not
  offered again: the next attempt takes another grasp, or another object. A second try of a grasp that
  just failed meets the same physics.
- **Stop after repeated failures.** ``max_consecutive_failures`` failed attempts in a row end the run
  (the clutter protocol's rule: a scene that defeats the planner twice in a row will not be cleared by
  trying it forever).
- **A refusal is not an attempt.** A grasp whose motion was refused before the arm moved (no motion
  found, or the check in the twin refused it) is never offered again, but counts neither as an attempt
  nor as a failure: nothing was tried, and the next grasp is chosen at once.
- **A bounded run.** At most ``max_attempts`` attempts when set.

What counts as "nothing left to try" (an empty table, no detection, no grasp offered) is the caller's
to say, since a query-driven run and the protocol's proposal-driven run differ there; the policy only
judges grasps and attempts.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal, TypeVar

import numpy as np
import numpy.typing as npt

from core.grasp import GraspCandidate, same_grasp

FloatArray = npt.NDArray[np.float64]

DEFAULT_MAX_CONSECUTIVE_FAILURES = 2
"""The clutter protocol's limit: two failed attempts in a row end a run."""

ClearingStop = Literal["repeated failures", "attempt limit"]
"""Why the policy ends a run (the caller adds its own: nothing left, stopped by the operator)."""

OfferT = TypeVar("OfferT")


@dataclass
class ClearingPolicy:
    """The rules of one clearing run (see the module docstring), and its tally.

    One instance per run: it remembers the failed grasps and counts the attempts.
    """

    max_consecutive_failures: int = DEFAULT_MAX_CONSECUTIVE_FAILURES
    max_attempts: int | None = None
    failed_poses: list[FloatArray] = field(default_factory=list)
    refused_poses: list[FloatArray] = field(default_factory=list)
    refusals: int = 0
    attempts: int = 0
    successes: int = 0
    consecutive_failures: int = 0

    def __post_init__(self) -> None:
        if self.max_consecutive_failures < 1:
            raise ValueError(f"max_consecutive_failures must be at least 1, got {self.max_consecutive_failures}")
        if self.max_attempts is not None and self.max_attempts < 1:
            raise ValueError(f"max_attempts must be at least 1 (or None), got {self.max_attempts}")

    def failed_before(self, grasp: GraspCandidate) -> bool:
        """True when ``grasp`` repeats a grasp that failed or was refused earlier in this run."""
        return any(same_grasp(grasp.pose, failed) for failed in (*self.failed_poses, *self.refused_poses))

    def refuse(self, grasp: GraspCandidate) -> None:
        """Remember a grasp refused before the arm moved: never offered again, not an attempt."""
        self.refusals += 1
        self.refused_poses.append(np.array(grasp.pose, dtype=np.float64, copy=True))

    def choose(self, offers: Sequence[OfferT], grasp_of: Callable[[OfferT], GraspCandidate]) -> OfferT | None:
        """The best-scored offer whose grasp has not failed before (ties: the first offered), or None
        when there is none. Offers are executable grasps (the caller has dropped refused ones by its
        own planner's rules); ``grasp_of`` reads an offer's grasp, so an offer can carry what the
        caller needs beside it (the target it is for)."""
        best: OfferT | None = None
        best_score = -np.inf
        for offer in offers:
            grasp = grasp_of(offer)
            if self.failed_before(grasp):
                continue
            if grasp.score > best_score:
                best, best_score = offer, grasp.score
        return best

    def record(self, success: bool, grasp: GraspCandidate | None = None) -> ClearingStop | None:
        """Count one executed attempt and return why the run must end now, if it must. A failed grasp
        is remembered."""
        self.attempts += 1
        if success:
            self.successes += 1
            self.consecutive_failures = 0
        else:
            self.consecutive_failures += 1
            if grasp is not None:
                self.failed_poses.append(np.array(grasp.pose, dtype=np.float64, copy=True))
        return self.stop_reason()

    def stop_reason(self) -> ClearingStop | None:
        """Why the run must end now by the policy's rules (None: it may go on)."""
        if self.consecutive_failures >= self.max_consecutive_failures:
            return "repeated failures"
        if self.max_attempts is not None and self.attempts >= self.max_attempts:
            return "attempt limit"
        return None
