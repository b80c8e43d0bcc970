"""Watching a pick: what the session does at each control step while the arm moves.

:class:`PickWatcher` is the cell's step and phase callback during a pick: it records the joints,
takes a live camera frame now and then (:class:`LiveFeed`), tells the GUI, and holds the cell's thread
so the pick runs at the operator's speed (:class:`PickPacer`). None of it changes the physics: the
pacer only waits, and a live frame only renders the scene, so a pick watched at real time and one run
as fast as the cell can go have the same outcome.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from console.events import CameraUpdated, JointsMoved, PhaseStarted, SessionEvent, readonly
from console.record import SessionRecord
from console.snapshot import CameraView
from core.cell import ExecutionStep, PreviewCamera, WorkCell
from core.grasp import PickPhase


class PickPacer:
    """Holds the cell's thread so a pick runs at most ``speed`` sim seconds per wall second.

    ``speed`` None: as fast as the cell runs (headless runs, benchmarks). A change of speed applies
    from the next control step, a running pick included: pacing starts again from that step.
    Thread-safe.
    """

    def __init__(self, speed: float | None) -> None:
        self._lock = threading.Lock()
        self._speed = speed
        self._origin: tuple[float, float] | None = None  # (wall clock, sim time) pacing counts from

    @property
    def speed(self) -> float | None:
        return self._speed

    def set_speed(self, speed: float | None) -> None:
        with self._lock:
            self._speed = speed
            self._origin = None

    def restart(self) -> None:
        """A new pick: pace from its first step."""
        with self._lock:
            self._origin = None

    def wait(self, sim_time_s: float, stop: threading.Event) -> None:
        """Wait until the wall clock catches up with ``sim_time_s`` at the current speed (``stop``
        wakes it at once)."""
        now = time.monotonic()
        with self._lock:
            speed = self._speed
            if speed is None:
                return
            if self._origin is None:
                self._origin = (now, sim_time_s)
            wall0, sim0 = self._origin
        ahead = (sim_time_s - sim0) / speed - (now - wall0)
        if ahead > 0:
            stop.wait(ahead)


class LiveFeed:
    """When the next live camera frame is due during a pick: at most ``hz`` per wall second (0: none),
    and none after one failed (the pick goes on without them).

    Rendering holds Python's GIL while it runs, so the rate stays low enough to leave the GUI's threads
    most of the time.
    """

    def __init__(self, hz: float) -> None:
        self.hz = float(hz)
        self._last = 0.0
        self._failed = False

    def restart(self) -> None:
        """A new pick: the first step takes a frame, and a failure of the last pick is forgotten."""
        self._last = 0.0
        self._failed = False

    def due(self) -> bool:
        """True when a frame should be taken now (and counts it as taken)."""
        if self.hz <= 0 or self._failed:
            return False
        now = time.monotonic()
        if now - self._last < 1.0 / self.hz:
            return False
        self._last = now
        return True

    def failed(self) -> None:
        """The camera could not give a frame: no more live frames in this pick."""
        self._failed = True


class PickWatcher:
    """The step and phase callbacks of one running pick (see the module docstring).

    ``on_joints`` and ``on_live_view`` hand the session the arm's latest joints and the latest live
    frame (it keeps them for its snapshots); ``publish`` and ``log_event`` are the session's own.
    Runs on the cell's thread: everything it does is quick, but for the pacer's wait.
    """

    def __init__(
        self,
        cell: WorkCell,
        record: SessionRecord,
        *,
        feed: LiveFeed,
        pacer: PickPacer,
        stop: threading.Event,
        preview_scale: float,
        camera_resolution: tuple[int, int] | None,
        publish: Callable[[SessionEvent], None],
        log_event: Callable[[str], None],
        on_joints: Callable[[npt.NDArray[np.float64]], None],
        on_phase: Callable[[PickPhase], None],
        on_live_view: Callable[[CameraView], None],
    ) -> None:
        self.cell, self.record, self.feed, self.pacer, self.stop = cell, record, feed, pacer, stop
        self.preview_scale = preview_scale
        self.camera_resolution = camera_resolution
        self._publish, self._log_event = publish, log_event
        self._on_joints, self._on_phase, self._on_live_view = on_joints, on_phase, on_live_view
        feed.restart()
        pacer.restart()

    def phase(self, phase: PickPhase) -> None:
        self._on_phase(phase)
        self._log_event(f"phase {phase}")
        self._publish(PhaseStarted(phase=phase, message=f"Executing: {phase}..."))

    def step(self, step: ExecutionStep) -> None:
        positions = np.array(step.joint_positions, dtype=np.float64)
        self._on_joints(positions)
        self.record.joint_state(step.joint_names, positions, step.sim_time_s, step.gripper_width)
        if self.feed.due():
            self._live_frame(step.sim_time_s)
        self._publish(
            JointsMoved(
                phase=step.phase,
                names=tuple(step.joint_names),
                positions=readonly(positions),
                gripper_width=float(step.gripper_width),
                sim_time_s=float(step.sim_time_s),
            )
        )
        self.pacer.wait(step.sim_time_s, self.stop)

    def _live_frame(self, sim_time_s: float) -> None:
        """One live camera frame; a sim cell renders on this thread directly (rendering reads the
        scene, it never steps it). A camera that fails stops the live frames, not the pick."""
        try:
            if isinstance(self.cell, PreviewCamera) and self.preview_scale < 1.0:
                frame = self.cell.capture_preview(self.preview_scale)
            else:
                frame = self.cell.capture()
        except Exception as exc:
            self.feed.failed()
            self._log_event(f"live camera stopped: {type(exc).__name__}: {exc}")
            return
        view = CameraView(readonly(frame.rgb), frame.intrinsics, readonly(frame.cam_to_world), live=True,
                          sim_time_s=float(sim_time_s))
        self._on_live_view(view)
        self.record.live_image(frame.rgb, sim_time_s, self.camera_resolution)
        self._publish(CameraUpdated(sim_time_s=float(sim_time_s)))
