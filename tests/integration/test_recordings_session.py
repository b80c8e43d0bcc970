"""SessionRecorder writes a verifiable .rrd; read_recording gets texts and entities back; bad files fail clearly."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import recordings
from core.detection import Detection, DetectionResult, ObjectProposal, QueryParse
from core.frames import CameraIntrinsics, RGBDFrame
from core.geometry import pose_matrix
from manipulation import GraspCandidate
from recordings import Recording, RecordingError, SessionRecorder, read_recording, summarize_recording, verify_recording

H, W = 48, 64
QUERY = "the red mug"
OUTCOME = {"success": True, "phase": "retreat", "lift_height_m": np.float64(0.2), "object_id": np.int64(3),
           "final_position": np.array([0.3, 0.4, 0.1])}

EXPECTED_PATHS = {
    "world",
    "world/camera",
    "world/camera/image",
    "world/camera/depth",
    "world/camera/image/detections",
    "world/scene/cloud",
    "world/objects/3/cloud",
    "world/objects/3/box",
    "world/objects/5/box",
    "world/grasps/candidates",
    "world/grasps/chosen",
    "world/robot/joints/panda_joint1",
    "world/robot/joints/panda_joint2",
    "world/robot/gripper_width",
    "world/robot/ee",
    "session/query",
    "session/query/parse",
    "session/events",
    "session/outcome",
}


def make_frame() -> RGBDFrame:
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    depth = np.full((H, W), 0.8, np.float32)
    depth[0, 0] = np.nan
    cam = pose_matrix([0.5, 0.0, 1.0], np.diag([1.0, -1.0, -1.0]))  # looking straight down
    return RGBDFrame(rgb, depth, CameraIntrinsics.from_fov(W, H, 60.0), cam)


def make_proposal(pid: int, center, n=50) -> ObjectProposal:
    rng = np.random.default_rng(pid)
    mask = np.zeros((H, W), bool)
    mask[10:20, 10:30] = True
    points = np.asarray(center) + rng.uniform(-0.025, 0.025, (n, 3))
    return ObjectProposal(
        proposal_id=pid,
        mask=mask,
        box_xyxy=(10, 10, 30, 20),
        points=points,
        colors=np.full((n, 3), [200, 30, 30], np.uint8),
        center=np.asarray(center, float),
        extents=np.array([0.05, 0.05, 0.05]),
        rotation=np.eye(3),
    )


def make_result() -> DetectionResult:
    target, other = make_proposal(3, [0.5, 0.0, 0.025]), make_proposal(5, [0.6, 0.1, 0.025], n=0)
    parse = QueryParse(QUERY, "red mug", [])
    detection = Detection(target, QUERY, 0.91, 0.33)
    scene = np.vstack([target.points, np.random.default_rng(1).uniform(0, 1, (100, 3))])
    segment = np.r_[np.full(len(target.points), 3), np.full(100, -1)].astype(np.int32)
    return DetectionResult(parse, [detection], [target, other], scene, np.zeros((len(scene), 3), np.uint8), segment,
                           0.5, "test")


def make_grasps() -> list[GraspCandidate]:
    down = pose_matrix([0.5, 0.0, 0.02], np.diag([1.0, -1.0, -1.0]))
    ok = GraspCandidate(down, 0.06, "top", 0.9, {"width_fit": 1.0}, None, 3)
    bad = GraspCandidate(down.copy(), 0.08, "side", 0.4, {"width_fit": 0.0}, "object is 9.5 cm across", 3)
    return [ok, bad]


@pytest.fixture(scope="module")
def recording_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "session.rrd"
    recorder = SessionRecorder(path)
    recorder.send_blueprint()
    recorder.log_event("new scene seed=0")
    recorder.log_frame(make_frame())
    recorder.log_query(QUERY, QueryParse(QUERY, "red mug", []))
    recorder.log_event(f"detect query={QUERY!r}")
    recorder.log_detections(make_result())
    grasps = make_grasps()
    recorder.log_grasps(grasps)
    recorder.log_chosen_grasp(grasps[0])
    recorder.log_event("select grasp 0")
    recorder.log_event("execute")
    names = ["panda_joint1", "panda_joint2"]
    for i in range(5):
        recorder.log_joint_state(names, [0.1 * i, -0.2 * i], i / 240.0, 0.08 - 0.01 * i,
                                 ee_position=[0.5, 0.0, 0.3 - 0.01 * i])
    recorder.log_outcome(OUTCOME)
    recorder.log_event("outcome: success")
    recorder.flush()
    recorder.close()
    recorder.close()  # idempotent
    return path


def test_verify_passes(recording_file):
    verify_recording(recording_file)


def test_read_back_texts_and_entities(recording_file):
    rec = read_recording(recording_file)
    assert isinstance(rec, Recording)
    assert rec.application_id == "pick_console"
    assert rec.complete
    assert rec.num_blueprints >= 1
    missing = EXPECTED_PATHS - rec.entity_paths
    assert not missing, f"missing entities: {sorted(missing)}"
    assert rec.texts["session/query"] == [QUERY]
    assert rec.query_texts == [QUERY]
    assert rec.texts["session/query/parse"] == ["target: 'red mug' | relations: none"]
    assert rec.events == [
        "new scene seed=0",
        f"detect query={QUERY!r}",
        "select grasp 0",
        "execute",
        "outcome: success",
    ]
    outcome = json.loads(rec.texts["session/outcome"][0])
    assert outcome == {"success": True, "phase": "retreat", "lift_height_m": 0.2, "object_id": 3,
                       "final_position": [0.3, 0.4, 0.1]}
    assert rec.outcome == outcome
    assert {"step", "sim_time"} <= rec.timelines
    assert rec.rows_per_entity["world/robot/joints/panda_joint1"] == 5
    assert rec.num_rows > 0
    text = summarize_recording(rec, verbose=True)
    assert QUERY in text and '"success": true' in text and "world/robot/joints/panda_joint1" in text


def test_two_recorders_do_not_share_state(tmp_path):
    a, b = SessionRecorder(tmp_path / "a.rrd"), SessionRecorder(tmp_path / "b.rrd", application_id="other")
    a.log_event("only in a")
    b.log_event("only in b")
    a.close()
    b.close()
    assert read_recording(tmp_path / "a.rrd").events == ["only in a"]
    rb = read_recording(tmp_path / "b.rrd")
    assert rb.events == ["only in b"] and rb.application_id == "other"


def test_closed_recorder_refuses(tmp_path):
    rec = SessionRecorder(tmp_path / "c.rrd")
    rec.close()
    with pytest.raises(RuntimeError, match="closed"):
        rec.log_event("late")


def test_missing_file(tmp_path):
    with pytest.raises(RecordingError, match="not found"):
        read_recording(tmp_path / "nope.rrd")
    with pytest.raises(RecordingError, match="not found"):
        verify_recording(tmp_path / "nope.rrd")


def test_text_file_renamed_rrd(tmp_path):
    bad = tmp_path / "notes.rrd"
    bad.write_text("these are my notes, not a recording\n" * 20)
    with pytest.raises(RecordingError, match="not a Rerun recording"):
        read_recording(bad)
    with pytest.raises(RecordingError, match="verify failed"):
        verify_recording(bad)


def test_truncated_file(recording_file, tmp_path):
    data = recording_file.read_bytes()
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError, match="truncated"):
        read_recording(cut)
    with pytest.raises(RecordingError, match="verify failed"):
        verify_recording(cut)


def test_empty_file_and_directory(tmp_path):
    empty = tmp_path / "empty.rrd"
    empty.write_bytes(b"")
    with pytest.raises(RecordingError, match="empty"):
        read_recording(empty)
    with pytest.raises(RecordingError, match="not a file"):
        read_recording(tmp_path)


def test_a_bad_file_is_refused_as_bad_input(tmp_path):
    """Callers that refuse bad input (the CLI, the bag export) catch ValueError: a file that is no
    recording must arrive as one, with the file named."""
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(b"not a rerun file at all" * 10)
    with pytest.raises(ValueError, match=r"junk\.rrd"):
        read_recording(junk)


def test_no_sim_imports():
    import subprocess
    import sys

    code = "import sys, recordings; bad = {'pybullet', 'viser'} & set(sys.modules); print(sorted(bad))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
    assert hasattr(recordings, "SessionRecorder")
