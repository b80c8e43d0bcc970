"""Watching a pick: how fast it runs for the operator, and how often the live camera is taken.

Both act between the cell's control steps and never change the physics: the pacer only waits, and a
live frame only renders the scene. So a pick watched at real time and a pick run as fast as the cell
can go have the same outcome.
"""

from __future__ import annotations

import threading
import time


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
