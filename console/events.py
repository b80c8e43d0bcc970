"""What the session publishes to its subscribers (the GUI, tests): one small frozen dataclass per kind.

Every event has a ``kind`` (an :data:`EventKind`, fixed per class, so ``event.kind == "phase"``
narrows the type) and a ``message``: when it is not empty it is the session's new status line.
Events say what changed; a subscriber that needs the whole state reads ``Session.snapshot()``.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, TypeVar, get_args

import numpy as np
import numpy.typing as npt

from core.cell import FailureKind
from core.grasp import PickPhase

EventKind = Literal[
    "busy",
    "idle",
    "status",
    "refused",
    "threshold",
    "scene",
    "detections",
    "grasps",
    "selection",
    "adjusted",
    "motion",
    "phase",
    "joints",
    "camera",
    "overlay",
    "outcome",
]
EVENT_KINDS: tuple[EventKind, ...] = get_args(EventKind)

BusyCommand = Literal["detect", "execute", "new scene"]
"""The long commands: while one runs, a second is refused."""
BUSY_COMMANDS: tuple[BusyCommand, ...] = get_args(BusyCommand)


@dataclass(frozen=True, kw_only=True)
class Busy:
    """A long command started."""

    command: BusyCommand
    message: str = ""
    kind: Literal["busy"] = field(default="busy", init=False)


@dataclass(frozen=True, kw_only=True)
class Idle:
    """The long command ``command`` ended (whether it worked or was refused)."""

    command: BusyCommand
    message: str = ""
    kind: Literal["idle"] = field(default="idle", init=False)


@dataclass(frozen=True, kw_only=True)
class StatusChanged:
    """Only the status line changed (e.g. "Stopping...")."""

    message: str = ""
    kind: Literal["status"] = field(default="status", init=False)


@dataclass(frozen=True, kw_only=True)
class Refused:
    """A command was refused or failed; ``message`` says why, in plain words."""

    message: str = ""
    kind: Literal["refused"] = field(default="refused", init=False)


@dataclass(frozen=True, kw_only=True)
class ThresholdChanged:
    """The detection threshold changed; it applies from the next Detect."""

    threshold: float
    message: str = ""
    kind: Literal["threshold"] = field(default="threshold", init=False)


@dataclass(frozen=True, kw_only=True)
class SceneChanged:
    """The work cell was rebuilt (New scene, Reset): detections and grasps are gone."""

    seed: int
    message: str = ""
    kind: Literal["scene"] = field(default="scene", init=False)


@dataclass(frozen=True, kw_only=True)
class DetectionsFound:
    """A Detect finished: ``count`` detections above the threshold (0: nothing matched)."""

    query: str
    count: int
    message: str = ""
    kind: Literal["detections"] = field(default="detections", init=False)


@dataclass(frozen=True, kw_only=True)
class GraspsPlanned:
    """A detection was selected and its grasp candidates planned; the best valid one is selected at
    once (``selected``; None when no grasp is valid), so Detect then Execute is a pick."""

    detection: int
    valid: int
    total: int
    selected: int | None = None
    message: str = ""
    kind: Literal["grasps"] = field(default="grasps", init=False)


@dataclass(frozen=True, kw_only=True)
class GraspSelected:
    """The operator chose grasp ``grasp``; ``valid`` False when it is refused."""

    grasp: int
    valid: bool
    message: str = ""
    kind: Literal["selection"] = field(default="selection", init=False)


@dataclass(frozen=True, kw_only=True)
class GraspAdjusted:
    """The selected grasp was moved (the gizmo) and re-checked."""

    grasp: int
    valid: bool
    message: str = ""
    kind: Literal["adjusted"] = field(default="adjusted", init=False)


@dataclass(frozen=True, kw_only=True)
class MotionChecked:
    """The selected grasp's whole motion was planned and checked (its preview is in
    ``snapshot().motion``); ``ok`` False when it is refused, and Execute then refuses it too."""

    grasp: int
    ok: bool
    message: str = ""
    kind: Literal["motion"] = field(default="motion", init=False)


@dataclass(frozen=True, kw_only=True)
class PhaseStarted:
    """The running pick entered ``phase``."""

    phase: PickPhase
    message: str = ""
    kind: Literal["phase"] = field(default="phase", init=False)


@dataclass(frozen=True, kw_only=True)
class JointsMoved:
    """The arm's joints during a pick (at the cell's step period). ``positions`` is read-only."""

    phase: PickPhase
    names: tuple[str, ...]
    positions: npt.NDArray[np.float64]
    gripper_width: float
    sim_time_s: float
    message: str = ""
    kind: Literal["joints"] = field(default="joints", init=False)


@dataclass(frozen=True, kw_only=True)
class CameraUpdated:
    """A live camera frame during a pick (throttled; the image is in ``snapshot().camera``)."""

    sim_time_s: float
    message: str = ""
    kind: Literal["camera"] = field(default="camera", init=False)


@dataclass(frozen=True, kw_only=True)
class OverlayChanged:
    """What is drawn over the still camera image changed: the arm's silhouette was turned on or off
    (``shown``), or drawn anew on a new frame."""

    shown: bool
    message: str = ""
    kind: Literal["overlay"] = field(default="overlay", init=False)


@dataclass(frozen=True, kw_only=True)
class PickFinished:
    """A pick ended; the outcome comes from physics. ``episode`` indexes ``snapshot().episodes``."""

    episode: int
    success: bool
    failed_phase: PickPhase | None
    failure: FailureKind | None
    message: str = ""
    kind: Literal["outcome"] = field(default="outcome", init=False)


SessionEvent = (
    Busy
    | Idle
    | StatusChanged
    | Refused
    | ThresholdChanged
    | SceneChanged
    | DetectionsFound
    | GraspsPlanned
    | GraspSelected
    | GraspAdjusted
    | MotionChecked
    | PhaseStarted
    | JointsMoved
    | CameraUpdated
    | OverlayChanged
    | PickFinished
)
"""Any event the session publishes."""
EVENT_TYPES: tuple[type[SessionEvent], ...] = (
    Busy,
    Idle,
    StatusChanged,
    Refused,
    ThresholdChanged,
    SceneChanged,
    DetectionsFound,
    GraspsPlanned,
    GraspSelected,
    GraspAdjusted,
    MotionChecked,
    PhaseStarted,
    JointsMoved,
    CameraUpdated,
    OverlayChanged,
    PickFinished,
)


_Scalar = TypeVar("_Scalar", bound=np.generic)


def readonly(array: npt.NDArray[_Scalar]) -> npt.NDArray[_Scalar]:
    """A read-only view of ``array`` (no copy): what events and snapshots hand out."""
    view = array.view()
    view.flags.writeable = False
    return view


class Subscribers:
    """The listeners of one session's events (thread-safe). A listener runs on the thread that
    published the event, so it must be quick and must not wait on the cell."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._callbacks: list[Callable[[SessionEvent], None]] = []

    def add(self, callback: Callable[[SessionEvent], None]) -> Callable[[], None]:
        """Register ``callback``; returns a function that removes it."""
        with self._lock:
            self._callbacks.append(callback)

        def remove() -> None:
            with self._lock:
                if callback in self._callbacks:
                    self._callbacks.remove(callback)

        return remove

    def publish(self, event: SessionEvent) -> None:
        with self._lock:
            callbacks = list(self._callbacks)
        for callback in callbacks:
            callback(event)
