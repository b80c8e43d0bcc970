"""The session's typed events and its read-only snapshot, on the crafted scene."""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Iterator
from itertools import groupby
from pathlib import Path
from typing import Any, TypeVar, cast, get_args

import numpy as np
import pytest

from console import Session, SessionConfig, SessionError
from console.events import (
    BUSY_COMMANDS,
    EVENT_KINDS,
    EVENT_TYPES,
    Busy,
    CameraUpdated,
    DetectionsFound,
    GraspSelected,
    GraspsPlanned,
    Idle,
    JointsMoved,
    MotionChecked,
    PhaseStarted,
    PickFinished,
    Refused,
    SessionEvent,
    StatusChanged,
    ThresholdChanged,
)
from console.session import BUSY_MESSAGES
from console.snapshot import SessionSnapshot
from core.grasp import PICK_PHASES
from recordings import read_recording
from tests.support.cells import crafted_world

E = TypeVar("E")


class EventLog:
    """Collects a session's events; ``wait_for`` blocks until the n-th event of a type arrives."""

    def __init__(self, session: Session) -> None:
        self.events: list[SessionEvent] = []
        self._changed = threading.Condition()
        self.unsubscribe = session.subscribe(self._add)

    def _add(self, event: SessionEvent) -> None:
        with self._changed:
            self.events.append(event)
            self._changed.notify_all()

    def of(self, kind: type[E]) -> list[E]:
        with self._changed:
            return [e for e in self.events if isinstance(e, kind)]

    def wait_for(self, kind: type[E], count: int = 1, timeout_s: float = 60.0) -> E:
        with self._changed:
            ok = self._changed.wait_for(lambda: len([e for e in self.events if isinstance(e, kind)]) >= count, timeout_s)
        assert ok, f"no {kind.__name__} #{count} within {timeout_s} s; got {[e.kind for e in self.events]}"
        return self.of(kind)[count - 1]


@pytest.fixture()
def session(tmp_path: Path) -> Iterator[Session]:
    s = Session(SessionConfig(record_path=tmp_path / "events.rrd"), cell=crafted_world())
    yield s
    s.close()


def test_every_kind_has_one_event_type() -> None:
    kinds = [next(str(f.default) for f in dataclasses.fields(cls) if f.name == "kind") for cls in EVENT_TYPES]
    assert sorted(kinds) == sorted(EVENT_KINDS)  # one type per kind, every kind has one
    assert set(get_args(SessionEvent)) == set(EVENT_TYPES)
    assert set(BUSY_MESSAGES) == set(BUSY_COMMANDS)


def test_events_are_frozen() -> None:
    event = Refused(message="no")
    field = "message"
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(event, field, "yes")


@pytest.mark.slow
def test_detect_select_execute_publishes_typed_events(session: Session) -> None:
    log = EventLog(session)
    session.detect("red cube")
    index = next(i for i, g in enumerate(session.grasps) if g.valid)
    session.select_grasp(index)
    outcome = session.execute()
    log.unsubscribe()

    # Runs of joints collapse to one; the motion verdicts come from the motion worker, after the
    # selection they are for (checked below).
    kinds = [kind for kind, _ in groupby(e.kind for e in log.events if e.kind != "motion")]
    assert kinds[:5] == ["busy", "idle", "detections", "grasps", "selection"]
    assert kinds[5] == "busy" and kinds[-2:] == ["idle", "outcome"]
    assert set(kinds[6:-2]) == {"phase", "joints", "camera"}

    busy = log.of(Busy)
    assert [b.command for b in busy] == ["detect", "execute"]
    assert [b.message for b in busy] == [BUSY_MESSAGES["detect"], BUSY_MESSAGES["execute"]]
    assert [i.command for i in log.of(Idle)] == ["detect", "execute"]
    found = log.of(DetectionsFound)[0]
    assert found.query == "red cube" and found.count >= 1
    planned = log.of(GraspsPlanned)[0]
    assert planned.detection == 0 and 0 < planned.valid <= planned.total
    selected = log.of(GraspSelected)[0]
    assert selected.grasp == index and selected.valid and "Press Execute" in selected.message
    phases = [p.phase for p in log.of(PhaseStarted)]
    assert phases == list(PICK_PHASES)
    joints = log.of(JointsMoved)
    assert joints and all(j.phase in PICK_PHASES for j in joints)
    first = joints[0]
    assert len(first.names) == len(first.positions) and not first.positions.flags.writeable
    assert [j.sim_time_s for j in joints] == sorted(j.sim_time_s for j in joints)
    checked = log.of(MotionChecked)
    assert checked and checked[-1].grasp == index and checked[-1].ok, [c.message for c in checked]
    assert "Motion planned and checked" in checked[-1].message
    assert log.events.index(checked[-1]) < log.events.index(busy[1])  # the verdict came before the pick
    finished = log.of(PickFinished)[0]
    assert finished.episode == 0 and finished.success == outcome.success and finished.failure == outcome.failure
    assert session.status == finished.message
    for event in log.events:
        assert dataclasses.is_dataclass(event) and event.kind in EVENT_KINDS


def test_refusals_and_status_changes_are_events(session: Session) -> None:
    log = EventLog(session)
    with pytest.raises(SessionError, match="Nothing selected"):
        session.execute()
    refused = log.wait_for(Refused)
    assert "Nothing selected" in refused.message and session.status == refused.message
    assert session.snapshot().status_is_error
    session.set_threshold(0.5)
    changed = log.wait_for(ThresholdChanged)
    assert changed.threshold == 0.5 and not session.snapshot().status_is_error
    session.stop()  # nothing running: no event
    assert not log.of(StatusChanged)


def test_status_is_owned_by_the_session(session: Session) -> None:
    attribute = "status"
    with pytest.raises(AttributeError):
        setattr(session, attribute, "written from outside")


def test_snapshot_is_read_only_and_reflects_state(session: Session) -> None:
    before = session.snapshot()
    assert isinstance(before, SessionSnapshot)
    assert before.detections == () and before.selected_detection is None and before.busy is None
    assert before.status.startswith("Ready")
    assert "tray" in before.regions and before.robot_description.exists()
    assert len(before.joint_names) == len(before.joint_positions) > 0
    assert before.camera is not None and len(before.scene_points) == len(before.scene_segments) > 0

    attribute = "status"
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(before, attribute, "changed")
    with pytest.raises(TypeError):  # a read-only mapping
        cast(Any, before.regions)["tray"] = ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    for array in (before.scene_points, before.scene_segments, before.joint_positions, before.camera.rgb,
                  before.camera.cam_to_world):
        assert not array.flags.writeable
        with pytest.raises(ValueError):
            array.flat[0] = 0

    session.detect("red cube; blue ball")
    index = next(i for i, g in enumerate(session.grasps) if g.valid)
    session.select_grasp(index)
    after = session.snapshot()
    assert session.result is not None
    assert len(after.detections) == len(session.result.detections) >= 2
    assert after.selected_detection_index == 0 and after.selected_detection is session.selected_detection
    assert after.grasps == tuple(session.grasps) and after.selected_grasp_index == index
    assert after.selected_grasp is session.selected_grasp
    assert after.query_history == ("red cube; blue ball",)
    assert after.parse is not None and after.parse.target_phrase == "red cube ; blue ball"
    assert after.status == session.status and "Press Execute" in after.status

    # Later changes do not reach an earlier snapshot.
    session.grasps.append(session.grasps[0])
    assert len(after.grasps) == len(session.grasps) - 1
    assert before.detections == () and before.query_history == ()
    assert np.array_equal(before.joint_positions, after.joint_positions)


def run_seeded_pick(
    path: Path, live_camera_hz: float, pick_speed: float | None = None
) -> tuple[dict[str, object], np.ndarray, list[CameraUpdated], SessionSnapshot]:
    """Detect the red cube of the crafted scene, take its best valid grasp, execute; returns the
    outcome, every object's final pose, the live camera events, and the snapshot after the pick."""
    config = SessionConfig(record_path=path, live_camera_hz=live_camera_hz, pick_speed=pick_speed)
    session = Session(config, cell=crafted_world())
    try:
        log = EventLog(session)
        session.detect("red cube")
        session.select_grasp(next(i for i, g in enumerate(session.grasps) if g.valid))
        outcome = session.execute()
        world = cast(Any, session.cell)
        poses = np.stack([world.object_pose(i) for i in range(len(world.objects))])
        return outcome.to_dict(), poses, log.of(CameraUpdated), session.snapshot()
    finally:
        session.close()


@pytest.mark.slow
def test_live_camera_frames_do_not_change_the_pick(tmp_path: Path) -> None:
    """Rendering during the pick never steps the physics, nor does pacing it to a watchable speed:
    the same seeded pick with and without live frames (and paced) ends in the same outcome and the
    same object poses, bit for bit."""
    without, poses_without, frames_without, _ = run_seeded_pick(tmp_path / "still.rrd", 0.0)
    with_live, poses_with, frames_with, after = run_seeded_pick(tmp_path / "live.rrd", 50.0, pick_speed=30.0)
    assert not frames_without
    assert len(frames_with) >= 5, "a frame at (nearly) every step report"
    times = [f.sim_time_s for f in frames_with]
    assert times == sorted(times) and times[-1] > times[0]
    assert with_live == without and with_live["success"]
    assert np.array_equal(poses_with, poses_without)
    sim_seconds = with_live["sim_seconds"]
    assert isinstance(sim_seconds, float)
    assert after.episodes[-1].wall_seconds >= sim_seconds / 30.0  # paced
    # The recording holds the live feed (on the sim_time timeline), so a replay shows the pick.
    recording = read_recording(tmp_path / "live.rrd")
    assert recording.rows_per_entity["world/camera/image/live"] >= len(frames_with)  # (+ the clear after)
    assert "sim_time" in recording.timelines
    assert "world/camera/image/live" not in read_recording(tmp_path / "still.rrd").entity_paths
    # ... and the arm, drawn from its URDF, moving with the logged joints.
    assert any(p.startswith("world/robot/panda/visual_geometries/") for p in recording.entity_paths)
    assert recording.rows_per_entity["world/robot/transforms"] > 7 * len(frames_with)
    assert recording.texts["session/events"][-1].startswith("outcome: Pick succeeded")
    assert "session/failures" not in recording.entity_paths
    # After the pick the snapshot shows the new still frame, not the last live one.
    assert after.camera is not None and not after.camera.live


@pytest.mark.slow
def test_objects_keep_their_ids_across_detects_and_a_pick(session: Session) -> None:
    def ids_by_query(query: str) -> int:
        session.detect(query)
        snapshot = session.snapshot()
        assert snapshot.detections, query
        return snapshot.object_id(snapshot.detections[0])

    first = {q: ids_by_query(q) for q in ("red cube", "blue ball", "yellow cylinder")}
    assert len(set(first.values())) == 3
    again = {q: ids_by_query(q) for q in ("yellow cylinder", "red cube", "blue ball")}
    assert again == first
    session.detect("red cube")
    session.select_grasp(next(i for i, g in enumerate(session.grasps) if g.valid))
    outcome = session.execute()
    assert outcome.success
    episode = session.snapshot().episodes[-1]
    assert episode.object_id == first["red cube"] and episode.recording_step is not None
    # The cube is in the tray now, and still the same object (and colour); so are the others.
    after = {q: ids_by_query(q) for q in ("blue ball", "yellow cylinder")}
    assert after == {"blue ball": first["blue ball"], "yellow cylinder": first["yellow cylinder"]}
    assert session.result is not None
    by_id = {session.snapshot().object_ids[p.proposal_id]: p for p in session.result.proposals}
    tray = session.snapshot().regions["tray"]
    cube = by_id[first["red cube"]]
    assert all(tray[0][i] <= cube.center[i] <= tray[1][i] for i in (0, 1)), cube.center
    session.new_scene(session.seed)  # a new scene starts the ids afresh
    ids = set(session.snapshot().object_ids.values())
    assert ids and ids == set(range(len(ids)))


def test_warm_up_runs_once_off_the_record(session: Session) -> None:
    log = EventLog(session)
    assert session.recorder is not None
    step = session.recorder.step
    assert session.warm_up() > 0.0
    assert session.warm_up() == 0.0  # once
    assert session.recorder.step == step and not log.events  # nothing recorded or published
    assert session.snapshot().detections == () and session.query_history == []


def test_warm_up_leaves_the_first_detect_nothing_to_build(session: Session) -> None:
    """The vocabulary check embeds the model's whole vocabulary the first time a query names an
    unfamiliar kind; warm-up does that, so the operator's first Detect embeds its own words only (and a
    query ending in a catalog name, known without a look-up, embeds nothing)."""
    session.warm_up()
    vocabulary = session.pipeline.detector.vocabulary
    assert vocabulary is not None
    batches: list[int] = []
    embed = vocabulary._embed

    def counted(texts: list[str]) -> Any:
        batches.append(len(texts))
        return embed(texts)

    vocabulary._embed = counted
    session.detect("the red cube")
    assert batches == []
    session.detect("the red gadget")
    assert batches and max(batches) == 1
