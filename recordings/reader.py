"""Read a session recording back (``rerun.chunk.RrdReader``) and verify it with the rerun CLI.

Bad input — a missing file, a file that is not an ``.rrd``, a truncated one — raises
:class:`RecordingError` (a ``ValueError``) with a message an operator can act on.
"""

from __future__ import annotations

import json
import warnings
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from core.trajectory import JointTrajectory, TrajectoryError
from recordings import paths
from recordings.recovery import (
    RecordingScan,
    RecoveryError,
    complete_prefix_copy,
    rrd_verify,
    scan_recording,
)
from recordings.recovery import rerun_cli_path as _rerun_cli_path

#: Components whose text values :func:`read_recording` collects, per entity, in logging order.
TEXT_COMPONENTS: frozenset[str] = frozenset({"TextDocument:text", "TextLog:text"})
_ROW_ID = "rerun.controls.RowId"


class RecordingError(ValueError):
    """A recording could not be read or did not verify."""


@dataclass
class Recording:
    """What a session recording holds.

    entity_paths: every entity with data, without the leading '/' (e.g. 'world/camera/image').
    texts: every TextDocument / TextLog value per entity path, in the order they were logged.
    rows_per_entity: logged rows per entity path. timelines: timeline names seen (besides log_time).
    """

    path: Path
    application_id: str
    recording_id: str
    entity_paths: set[str]
    texts: dict[str, list[str]]
    rows_per_entity: dict[str, int]
    num_rows: int
    num_chunks: int
    timelines: set[str]
    num_blueprints: int = 0
    complete: bool = True
    properties: dict[str, Any] = field(default_factory=dict)
    torn_bytes: int = 0
    """For an incomplete file: bytes at its end that were a message cut short (left out)."""

    @property
    def query_texts(self) -> list[str]:
        return list(self.texts.get(paths.QUERY, []))

    @property
    def events(self) -> list[str]:
        return list(self.texts.get(paths.EVENTS, []))

    @property
    def outcomes(self) -> list[dict[str, Any]]:
        """Every outcome payload (parsed JSON), in order."""
        out = []
        for text in self.texts.get(paths.OUTCOME, []):
            try:
                out.append(json.loads(text))
            except json.JSONDecodeError:
                out.append({"raw": text})
        return out

    @property
    def verdicts(self) -> list[str]:
        """The verdict of every checked motion (``plan/verdict``), in order."""
        return list(self.texts.get(paths.MOTION_VERDICT, []))

    @property
    def outcome(self) -> dict[str, Any] | None:
        """The last outcome, or None when the session never executed."""
        outcomes = self.outcomes
        return outcomes[-1] if outcomes else None


def _check_path(path: str | Path) -> Path:
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"recording not found: {path}")
    if not path.is_file():
        raise RecordingError(f"recording path is not a file: {path}")
    if path.stat().st_size == 0:
        raise RecordingError(f"recording is empty (0 bytes): {path}")
    return path


def _explain(path: Path, exc: BaseException) -> RecordingError:
    message = str(exc)
    if "Not an RRD file" in message or "FourCC" in message:
        return RecordingError(f"{path} is not a Rerun recording (.rrd): {message}")
    if "exceeds file size" in message or "decode" in message.lower() or "unexpected end" in message.lower():
        return RecordingError(f"{path} is truncated or corrupt: {message}")
    return RecordingError(f"cannot read recording {path}: {message}")


def read_recording(path: str | Path, *, allow_incomplete: bool = False) -> Recording:
    """Load the first recording store of an ``.rrd`` file.

    A file without the footer that ``SessionRecorder.close()`` writes (the console was killed, or it
    is still being written) raises RecordingError unless ``allow_incomplete=True``, which reads every
    whole message it holds: a last message cut short by the crash is left out
    (:mod:`recordings.recovery`). ``Recording.complete`` says which it was.
    """
    path = _check_path(path)
    try:
        scan: RecordingScan | None = scan_recording(path)
    except RecoveryError:
        scan = None  # not our framing: let rerun's reader say what is wrong with it
    if scan is not None and not scan.complete:
        if not allow_incomplete:
            raise RecordingError(
                f"{path} is truncated or was not closed: it has no RRD footer (the console was stopped "
                "abruptly?). `pick-console replay --summary` reads what is there, `pick-console recover` "
                "writes a complete copy; from Python pass allow_incomplete=True"
            )
        try:
            with complete_prefix_copy(scan) as prefix:
                recording = _read_store(prefix, shown_as=path)
        except RecoveryError as exc:
            raise RecordingError(str(exc)) from exc
        recording.complete = False
        recording.torn_bytes = scan.torn_bytes
        return recording
    return _read_store(path, shown_as=path, allow_incomplete=allow_incomplete)


def _read_store(path: Path, *, shown_as: Path, allow_incomplete: bool = True) -> Recording:
    """Read the first recording store of ``path``; errors and ``Recording.path`` name ``shown_as``."""
    try:
        import rerun.chunk as rrc
    except ImportError as exc:  # pragma: no cover - rerun-sdk is a dependency
        raise RecordingError(f"rerun-sdk is not installed: {exc}") from exc

    complete = True
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            reader = rrc.RrdReader(path)
            stores = reader.recordings()
        for warning in caught:
            if "footer" in str(warning.message).lower():
                complete = False
        if not complete and not allow_incomplete:
            raise RecordingError(
                f"{shown_as} is truncated or was not closed: it has no RRD footer "
                "(pass allow_incomplete=True to read what is there)"
            )
        if not stores:
            raise RecordingError(f"{shown_as} holds no recording (only {len(reader.blueprints())} blueprint stores)")
        store = stores[0]
        chunks = list(reader.stream(store=store).to_chunks())
        num_blueprints = len(reader.blueprints())
    except RecordingError:
        raise
    except Exception as exc:  # the reader raises ValueError / RuntimeError / OSError
        raise _explain(shown_as, exc) from exc

    rows: dict[str, int] = defaultdict(int)
    text_rows: dict[str, list[tuple[bytes, int, list[str]]]] = defaultdict(list)
    timelines: set[str] = set()
    properties: dict[str, Any] = {}
    total = 0
    try:
        for chunk in chunks:
            entity = chunk.entity_path.lstrip("/")
            if entity.startswith("__properties"):
                batch = chunk.to_record_batch()
                for name in batch.schema.names:
                    if name != _ROW_ID:
                        properties[name] = batch.column(name).to_pylist()
                continue
            n = chunk.num_rows
            total += n
            rows[entity] += n
            timelines.update(t for t in chunk.timeline_names if t != "log_time")
            batch = chunk.to_record_batch()
            names = batch.schema.names
            wanted = [name for name in names if name in TEXT_COMPONENTS]
            if not wanted:
                continue
            row_ids = batch.column(_ROW_ID).to_pylist() if _ROW_ID in names else [b""] * n
            for name in wanted:
                for index, (row_id, values) in enumerate(zip(row_ids, batch.column(name).to_pylist(), strict=True)):
                    if values is None:
                        continue
                    if isinstance(values, str):
                        values = [values]
                    text_rows[entity].append((row_id or b"", index, [str(v) for v in values]))
    except Exception as exc:
        raise _explain(shown_as, exc) from exc

    texts: dict[str, list[str]] = {}
    for entity, entries in text_rows.items():
        # RowIds are time-ordered TUIDs: sorting their bytes restores the logging order across chunks
        entries.sort(key=lambda e: (e[0], e[1]))
        texts[entity] = [value for _, _, values in entries for value in values]

    return Recording(
        path=shown_as,
        application_id=store.application_id,
        recording_id=store.recording_id,
        entity_paths=set(rows),
        texts=texts,
        rows_per_entity=dict(rows),
        num_rows=total,
        num_chunks=len(chunks),
        timelines=timelines,
        num_blueprints=num_blueprints,
        complete=complete,
        properties=properties,
    )


def rerun_cli_path() -> Path:
    """The real ``rerun`` binary (not the Python wrapper in the venv's bin, which spawns it)."""
    try:
        return _rerun_cli_path()
    except RecoveryError as exc:
        raise RecordingError(str(exc)) from None


def verify_recording(path: str | Path, *, timeout_s: float = 120.0) -> None:
    """Run ``rerun rrd verify`` on the file; raise RecordingError with its complaint on failure."""
    path = _check_path(path)
    try:
        rrd_verify(path, timeout_s=timeout_s)
    except RecoveryError as exc:
        raise RecordingError(str(exc)) from None


@dataclass(frozen=True)
class Episode:
    """One executed pick as the console recorded it (``session/episode``)."""

    index: int
    query: str
    object_label: str
    grasp: str
    grasp_score: float
    success: bool
    failed_phase: str | None
    reason: str
    detect_ms: float
    plan_ms: float
    execute_wall_s: float
    sim_seconds: float
    adjusted: bool = False
    failure: str | None = None
    """The cell's failure kind (one of ``core.cell.FAILURE_KINDS``), None on success."""

    @staticmethod
    def from_json(payload: dict[str, Any]) -> Episode:
        return Episode(
            index=int(payload.get("episode", -1)),
            query=str(payload.get("query", "")),
            object_label=str(payload.get("object", "")),
            grasp=str(payload.get("grasp", "")),
            grasp_score=float(payload.get("grasp_score", float("nan"))),
            success=bool(payload.get("success", False)),
            failed_phase=payload.get("failed_phase"),
            failure=payload.get("failure"),
            reason=str(payload.get("reason", "")),
            detect_ms=float(payload.get("detect_ms", float("nan"))),
            plan_ms=float(payload.get("plan_ms", float("nan"))),
            execute_wall_s=float(payload.get("execute_wall_s", float("nan"))),
            sim_seconds=float(payload.get("sim_seconds", float("nan"))),
            adjusted=bool(payload.get("adjusted", False)),
        )

    def line(self) -> str:
        outcome = "success" if self.success else f"FAILED at {self.failed_phase} ({self.failure or 'unknown'}): {self.reason}"
        adjusted = " (adjusted by operator)" if self.adjusted else ""
        return (
            f"#{self.index} '{self.query}' -> {self.object_label}; grasp {self.grasp}{adjusted} "
            f"score {self.grasp_score:.2f}; {outcome}; detect {self.detect_ms:.0f} ms, "
            f"plan {self.plan_ms:.0f} ms, execute {self.execute_wall_s:.1f} s wall / {self.sim_seconds:.1f} s sim"
        )


@dataclass(frozen=True)
class PlannedSegment:
    """One timed piece of a recorded motion (``core.trajectory.MotionSegment`` as JSON came back)."""

    phase: str
    kind: str
    trajectory: JointTrajectory
    guarded: bool = False
    label: str = ""


@dataclass(frozen=True)
class PlannedMotion:
    """A checked motion as the console recorded it (``plan/motion``): the verdict and the plan.

    ok / reason / kind / phase: the check's verdict (``pipeline.motion.MotionCheck``). verdict: the
    sentence the operator was shown. grasp_index: the grasp it was planned for. segments: the
    planned motion (empty when none was found). close_after / open_after: the segments after
    which the gripper closed and opened.
    """

    ok: bool
    reason: str
    verdict: str
    kind: str | None
    phase: str | None
    grasp_index: int | None
    segments: tuple[PlannedSegment, ...]
    close_after: int | None = None
    open_after: int | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.segments[0].trajectory.joint_names if self.segments else ()

    @property
    def duration_s(self) -> float:
        return float(sum(s.trajectory.duration_s for s in self.segments))

    def samples(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Every planned sample, segment after segment: (times from the motion's start (N,), joint
        positions (N, J)); a segment's first sample repeats the time of the one before's last."""
        if not self.segments:
            return np.zeros(0), np.zeros((0, 0))
        times, rows, offset = [], [], 0.0
        for segment in self.segments:
            times.append(offset + segment.trajectory.times_s)
            rows.append(segment.trajectory.positions)
            offset += segment.trajectory.duration_s
        return np.concatenate(times), np.vstack(rows)

    @staticmethod
    def from_json(payload: dict[str, Any], verdict: str = "") -> PlannedMotion:
        motion = payload.get("motion")
        segments: list[PlannedSegment] = []
        close_after = open_after = None
        if isinstance(motion, dict):
            for item in motion.get("segments", []):
                segments.append(
                    PlannedSegment(
                        phase=str(item["phase"]),
                        kind=str(item["kind"]),
                        trajectory=JointTrajectory.from_dict(item["trajectory"]),
                        guarded=bool(item.get("guarded", False)),
                        label=str(item.get("label", "")),
                    )
                )
            close_after, open_after = motion.get("close_after"), motion.get("open_after")
        grasp_index = payload.get("grasp_index")
        return PlannedMotion(
            ok=bool(payload.get("ok", False)),
            reason=str(payload.get("reason", "")),
            verdict=verdict,
            kind=payload.get("kind"),
            phase=payload.get("phase"),
            grasp_index=None if grasp_index is None else int(grasp_index),
            segments=tuple(segments),
            close_after=None if close_after is None else int(close_after),
            open_after=None if open_after is None else int(open_after),
            timings_ms={str(k): float(v) for k, v in dict(payload.get("timings_ms") or {}).items()},
        )

    def line(self) -> str:
        plan = f"{len(self.segments)} segments, {self.duration_s:.1f} s" if self.segments else "no motion"
        grasp = "" if self.grasp_index is None else f"grasp #{self.grasp_index}: "
        return f"{grasp}{self.verdict or ('clear' if self.ok else 'refused: ' + self.reason)} ({plan})"


def read_motions(source: str | Path | Recording, *, allow_incomplete: bool = False) -> list[PlannedMotion]:
    """Every checked motion of a recording, in order, each with the verdict the operator was shown."""
    recording = source if isinstance(source, Recording) else read_recording(source, allow_incomplete=allow_incomplete)
    texts = recording.texts.get(paths.PLANNED_MOTION, [])
    verdicts = recording.verdicts
    motions = []
    for i, text in enumerate(texts):
        try:
            motions.append(PlannedMotion.from_json(json.loads(text), verdicts[i] if i < len(verdicts) else ""))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError, TrajectoryError) as exc:
            raise RecordingError(f"{recording.path}: a planned motion record is not valid ({exc})") from exc
    return motions


def read_episodes(source: str | Path | Recording, *, allow_incomplete: bool = False) -> list[Episode]:
    """The executed picks of a recording, in order (a path or an already-read Recording)."""
    recording = source if isinstance(source, Recording) else read_recording(source, allow_incomplete=allow_incomplete)
    episodes = []
    for text in recording.texts.get(paths.EPISODE, []):
        try:
            episodes.append(Episode.from_json(json.loads(text)))
        except (json.JSONDecodeError, TypeError, ValueError) as exc:
            raise RecordingError(f"{recording.path}: an episode record is not valid JSON ({exc})") from exc
    return episodes


def summarize_recording(recording: Recording, *, verbose: bool = False) -> str:
    """Human-readable summary: the episodes (query, object, grasp, outcome, timings); with verbose,
    also the entities, every query and every operator event."""
    episodes = read_episodes(recording)
    motions = read_motions(recording)
    header = [
        f"recording {recording.path}"
        + (
            ""
            if recording.complete
            else f"  (incomplete: no footer, read up to its last whole message; `pick-console recover {recording.path}` "
            "writes a complete copy)"
        ),
        f"  {len(episodes)} episode(s), {len(recording.query_texts)} quer(ies), {len(recording.events)} event(s), "
        f"{len(motions)} checked motion(s) ({sum(not m.ok for m in motions)} refused)",
    ]
    header += [f"  {episode.line()}" for episode in episodes]
    if not verbose:
        return "\n".join(header)
    lines = [
        *header,
        f"  application: {recording.application_id}  id: {recording.recording_id}",
        f"  {recording.num_rows} rows in {recording.num_chunks} chunks, {len(recording.entity_paths)} entities, "
        f"timelines: {', '.join(sorted(recording.timelines)) or 'none'}"
        + ("" if recording.complete else "  (incomplete: no footer)"),
        "  entities:",
    ]
    lines += [f"    {p} ({recording.rows_per_entity.get(p, 0)} rows)" for p in sorted(recording.entity_paths)]
    queries = recording.query_texts
    lines.append(f"  queries ({len(queries)}):")
    lines += [f"    {q}" for q in queries]
    events = recording.events
    lines.append(f"  events ({len(events)}):")
    lines += [f"    {e}" for e in events]
    lines.append(f"  checked motions ({len(motions)}):")
    lines += [f"    {m.line()}" for m in motions]
    outcome = recording.outcome
    lines.append("  last outcome: " + (json.dumps(outcome, sort_keys=True) if outcome is not None else "none"))
    return "\n".join(lines)
