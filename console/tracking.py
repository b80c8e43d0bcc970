"""Persistent object ids across frames: what keeps an object's colour the same from Detect to Detect.

Perception numbers its proposals afresh in every frame (proposal 2 of one frame may be proposal 0
of the next). The console wants one id per physical object for the whole scene, so that the overlay,
the 3D boxes, the grasp list and the recording colour the green mug green-mug-colour every time,
before and after a pick. :class:`ObjectTracker` associates each frame's proposals with the tracks it
holds by 3D box centre distance (gated, nearest pairs first, each track and proposal used once) and
a size check; an unmatched proposal starts a new track with the lowest id no live track uses (so
ids stay small and map to distinct palette colours); a track unseen for ``max_missed`` frames is
dropped. When the console knows where an object went (a pick moved it into the tray), it says so with
:meth:`ObjectTracker.relocate`, and the next frame finds the object under its old id.

Pure numpy; nothing here knows the sim.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

MATCH_DISTANCE_M = 0.05
"""Farthest a box centre may move between two frames and stay the same object."""
RELOCATED_MATCH_DISTANCE_M = 0.10
"""The same after :meth:`ObjectTracker.relocate` (the reported position is the body's, the box
centre is the visible part's)."""
SIZE_RATIO_LIMIT = 2.0
"""Largest ratio between the sorted box extents of a track and a proposal that may still match."""
MAX_MISSED = 3
"""Frames a track survives without a matching proposal."""


class _Proposal(Protocol):
    """What the tracker reads of a proposal (``core.detection.ObjectProposal`` has it)."""

    @property
    def proposal_id(self) -> int: ...

    @property
    def center(self) -> npt.NDArray[np.float64]: ...

    @property
    def extents(self) -> npt.NDArray[np.float64]: ...


@dataclass
class Track:
    track_id: int
    center: npt.NDArray[np.float64]
    extents: npt.NDArray[np.float64]
    missed: int = 0
    relocated: bool = False


def _size_ok(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]) -> bool:
    sa, sb = np.sort(np.maximum(a, 1e-3)), np.sort(np.maximum(b, 1e-3))
    ratio = np.maximum(sa / sb, sb / sa)
    return bool(np.all(ratio <= SIZE_RATIO_LIMIT))


class ObjectTracker:
    """Track ids for the proposals of successive frames of one scene. Thread-safe."""

    def __init__(self, *, match_distance_m: float = MATCH_DISTANCE_M, max_missed: int = MAX_MISSED) -> None:
        self.match_distance_m = float(match_distance_m)
        self.max_missed = int(max_missed)
        self._tracks: dict[int, Track] = {}
        self._lock = threading.Lock()

    @property
    def tracks(self) -> Mapping[int, Track]:
        with self._lock:
            return dict(self._tracks)

    def reset(self) -> None:
        """Forget every track (a new scene)."""
        with self._lock:
            self._tracks.clear()

    def update(self, proposals: Sequence[_Proposal]) -> dict[int, int]:
        """Associate one frame's proposals with the tracks; returns proposal id -> track id."""
        with self._lock:
            centres = [np.asarray(p.center, dtype=np.float64).reshape(3) for p in proposals]
            extents = [np.asarray(p.extents, dtype=np.float64).reshape(3) for p in proposals]
            pairs: list[tuple[float, int, int]] = []
            for track in self._tracks.values():
                gate = RELOCATED_MATCH_DISTANCE_M if track.relocated else self.match_distance_m
                for index, (centre, size) in enumerate(zip(centres, extents, strict=True)):
                    distance = float(np.linalg.norm(centre - track.center))
                    if distance <= gate and _size_ok(size, track.extents):
                        pairs.append((distance, track.track_id, index))
            pairs.sort()
            assigned: dict[int, int] = {}  # proposal index -> track id
            used: set[int] = set()
            for _, track_id, index in pairs:
                if track_id in used or index in assigned:
                    continue
                assigned[index] = track_id
                used.add(track_id)
            for track_id in list(self._tracks):
                if track_id not in used:
                    track = self._tracks[track_id]
                    track.missed += 1
                    if track.missed > self.max_missed:
                        del self._tracks[track_id]
            for index in range(len(proposals)):
                if index in assigned:
                    track = self._tracks[assigned[index]]
                    track.center, track.extents = centres[index], extents[index]
                    track.missed, track.relocated = 0, False
                else:
                    track_id = self._free_id()
                    self._tracks[track_id] = Track(track_id, centres[index], extents[index])
                    assigned[index] = track_id
            return {int(p.proposal_id): assigned[i] for i, p in enumerate(proposals)}

    def relocate(self, track_id: int, center: npt.ArrayLike) -> None:
        """The object of ``track_id`` is now at ``center`` (world): e.g. a pick placed it in the tray."""
        with self._lock:
            track = self._tracks.get(track_id)
            if track is not None:
                track.center = np.asarray(center, dtype=np.float64).reshape(3).copy()
                track.relocated = True
                track.missed = 0

    def _free_id(self) -> int:
        track_id = 0
        while track_id in self._tracks:
            track_id += 1
        return track_id
