"""The access journal: access events written to the session's event log on a thread of its own.

The websocket loop must never wait on the disk, so the gate and the proxy hand their events to
:class:`Journal`, which records them in order on its own thread. A refusal carries a fold key:
repeats of one key within :data:`AGGREGATE_WINDOW_S` are recorded as one line with a count, so a
flood of one bad message costs one line a second, not one line a message.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

AGGREGATE_WINDOW_S = 1.0
"""Identical refusals (one fold key) within this window are recorded as one line with a count."""


@dataclass
class _Pending:
    first: float
    count: int
    text: str
    level: str


class Journal:
    """Writes access events to the session's event log on a thread of its own (the websocket loop
    must never wait on the disk), folding repeats of one refusal within a second into one line."""

    def __init__(self, record: Callable[[str, str], None]) -> None:
        self._record = record
        self._queue: queue.Queue[tuple[str, str, str | None] | threading.Event | None] = queue.Queue()
        self._pending: dict[str, _Pending] = {}
        self.recorded_lines = 0
        self.recorded_refusals = 0
        self.written_refusals = 0
        self._count_lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="access-journal", daemon=True)
        self._thread.start()

    def write(self, text: str, level: str = "INFO", fold_key: str | None = None) -> None:
        """Record ``text``; with ``fold_key`` it is a refusal, and repeats of the key within
        :data:`AGGREGATE_WINDOW_S` fold into one line ending "(xN more in 1 s)"."""
        if fold_key is not None:
            with self._count_lock:
                self.written_refusals += 1
        self._queue.put((text, level, fold_key))

    def _emit(self, text: str, level: str, refusals: int) -> None:
        try:
            self._record(text, level)
        except Exception:  # the recording's own failure is reported by the recorder
            return
        self.recorded_lines += 1
        self.recorded_refusals += refusals

    def _flush_pending(self, everything: bool = False) -> None:
        now = time.monotonic()
        for key in list(self._pending):
            pending = self._pending[key]
            if everything or now - pending.first >= AGGREGATE_WINDOW_S:
                del self._pending[key]
                if pending.count:
                    self._emit(f"{pending.text} (x{pending.count} more in {AGGREGATE_WINDOW_S:g} s)", pending.level,
                               pending.count)

    def _run(self) -> None:
        while True:
            try:
                item = self._queue.get(timeout=AGGREGATE_WINDOW_S / 2)
            except queue.Empty:
                self._flush_pending()
                continue
            if item is None:
                self._flush_pending(everything=True)
                return
            if isinstance(item, threading.Event):
                self._flush_pending(everything=True)
                item.set()
                continue
            text, level, key = item
            if key is None:
                self._emit(text, level, 0)
            elif key in self._pending:
                self._pending[key].count += 1
            else:
                self._pending[key] = _Pending(time.monotonic(), 0, text, level)
                self._emit(text, level, 1)
            self._flush_pending()

    def sync(self, timeout_s: float = 10.0) -> bool:
        """Wait until everything written so far is recorded (folded repeats included)."""
        done = threading.Event()
        self._queue.put(done)
        return done.wait(timeout_s)

    def close(self, timeout_s: float = 10.0) -> None:
        self._queue.put(None)
        self._thread.join(timeout_s)


