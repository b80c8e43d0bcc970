"""The console's calibration check: the session says which camera pose it works with, and the arm's
silhouette over the camera image fits the arm with a right pose and leaves it with a wrong one; the
View panel shows both; the recording keeps both."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import cast

import numpy as np
import pytest

from console import Session, SessionConfig
from console.events import OverlayChanged
from console.gui import serve
from console.gui.panels import calibration_text
from console.gui.scene_view import annotate_camera_image
from console.snapshot import NOT_CALIBRATED
from core.camera_pose import CameraPose
from core.palette import ARM_SILHOUETTE_COLOUR
from pipeline.silhouette import silhouette_miss, silhouette_outline
from recordings import paths, read_recording
from recordings.recorder import ARM_SILHOUETTE_CLASS_ID
from sim import SimWorld
from tests.integration.test_console_events import EventLog
from tests.integration.test_console_gui import GuardedSession, wait_until
from tests.integration.test_console_palette import recorded_columns, unpack_rgba
from tests.integration.test_sim_arm_silhouette import WRONG_BY
from tests.support.cells import crafted_world


def calibration_of(world: SimWorld) -> CameraPose:
    """A calibration whose answer is the world's true camera pose (the base at the world origin)."""
    return CameraPose(
        setup="eye_to_hand", parent_frame="panda_link0", camera_in_parent=world.true_camera_pose,
        parent_in_world=np.eye(4), method="park", poses_used=12, calibrated_at="2026-12-24T09:30:00+00:00",
        residuals={"reprojection_rms_px": 0.31, "translation_rms_mm": 0.82}, source="sim seed 3",
    )


def recorded(session: Session) -> dict[str, list[str]]:
    assert session.recorder is not None
    session.recorder.flush()
    return read_recording(session.recorder.path, allow_incomplete=True).texts


@pytest.fixture()
def calibrated(tmp_path: Path) -> Iterator[tuple[Session, CameraPose]]:
    world = crafted_world()
    pose = calibration_of(world)
    session = Session(SessionConfig(record_path=tmp_path / "calibrated.rrd"), cell=world, camera_pose=pose)
    yield session, pose
    session.close()


def test_the_session_shows_and_records_its_calibration(calibrated: tuple[Session, CameraPose]) -> None:
    session, pose = calibrated
    snapshot = session.snapshot()
    assert snapshot.calibration == pose.summary()
    assert "0.31 px" in snapshot.calibration and "park" in snapshot.calibration  # the file's own numbers
    assert calibration_text(snapshot) == f"Calibration: {pose.summary()}"
    (document,) = recorded(session)[paths.CALIBRATION]
    written = json.loads(document)
    assert written["summary"] == pose.summary()
    assert written["camera_pose"]["residuals"] == pose.residuals
    assert written["camera_pose"]["calibrated_at"] == pose.calibrated_at


def test_a_session_without_calibration_says_the_pose_is_the_cells_own(crafted_session: Session) -> None:
    assert crafted_session.snapshot().calibration == NOT_CALIBRATED
    (document,) = recorded(crafted_session)[paths.CALIBRATION]
    assert json.loads(document) == {"summary": NOT_CALIBRATED, "camera_pose": None}


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # read while the session still writes it
def test_the_toggle_draws_the_silhouette_on_the_arm(crafted_session: Session, crafted_cell: SimWorld) -> None:
    session = crafted_session
    log = EventLog(session)
    off = session.snapshot()
    assert not off.show_arm_silhouette and off.arm_silhouette is None  # off by default
    plain = annotate_camera_image(off)

    view = session.set_arm_silhouette(True)
    assert view is not None
    assert log.wait_for(OverlayChanged).shown
    snapshot = session.snapshot()
    assert snapshot.show_arm_silhouette and snapshot.arm_silhouette is view
    # It lies on the arm: by the sim's ground truth, and by the camera's depth (what the operator reads).
    assert silhouette_miss(view.mask, crafted_cell.true_arm_mask()) <= 0.1
    assert view.on_arm is not None and view.on_arm >= 0.9
    assert "fits" in view.describe() and "does not" not in view.describe()
    assert view.describe() in session.status
    # The camera image shows it: its outline in the silhouette's colour, nothing changed off the arm.
    drawn = annotate_camera_image(snapshot)
    outline = silhouette_outline(view.mask)
    assert outline.any() and (drawn[outline] == ARM_SILHOUETTE_COLOUR).all()
    assert np.array_equal(drawn[~view.mask], plain[~view.mask])
    # The recording keeps it under the camera's image, in a class of its own in the one annotation context.
    assert session.recorder is not None
    session.recorder.flush()
    assert paths.ARM_SILHOUETTE in read_recording(session.recorder.path, allow_incomplete=True).entity_paths
    contexts = recorded_columns(session.recorder.path, "AnnotationContext:context")[paths.WORLD]
    infos = {e["class_id"]: e["class_description"]["info"] for c in contexts for e in (c if isinstance(c, list) else [c])}
    assert infos[ARM_SILHOUETTE_CLASS_ID]["label"] == "arm silhouette"
    assert unpack_rgba(infos[ARM_SILHOUETTE_CLASS_ID]["color"]) == ARM_SILHOUETTE_COLOUR

    assert session.set_arm_silhouette(False) is None
    hidden = session.snapshot()
    assert not hidden.show_arm_silhouette and hidden.arm_silhouette is None
    assert np.array_equal(annotate_camera_image(hidden), plain)
    assert not log.of(OverlayChanged)[-1].shown
    log.unsubscribe()


def test_a_wrong_camera_pose_shows_as_a_silhouette_off_the_arm(tmp_path: Path) -> None:
    world = crafted_world()
    world.report_camera_pose(world.true_camera_pose @ WRONG_BY)  # the cell believes a wrong extrinsic
    session = Session(SessionConfig(record=False), cell=world)
    try:
        view = session.set_arm_silhouette(True)
        assert view is not None and view.on_arm is not None
        assert view.on_arm <= 0.7 and "does not fit" in view.describe()
        assert silhouette_miss(view.mask, world.true_arm_mask()) >= 0.3
    finally:
        session.close()


def test_the_view_panel_toggles_the_silhouette(tmp_path: Path) -> None:
    world = crafted_world()
    session = Session(SessionConfig(record=False), cell=world, camera_pose=calibration_of(world))
    guard = GuardedSession(session)
    server, gui = serve(cast(Session, guard), host="127.0.0.1", port=0, verbose=False, warm=False)
    try:
        assert gui.wait_drawn()
        panel = gui.view_panel
        assert panel.silhouette.value is False
        assert panel.calibration.content == calibration_text(session.snapshot())
        first_key = gui._camera_key

        gui.set_arm_silhouette(True)  # what the checkbox calls
        wait_until(lambda: session.snapshot().arm_silhouette is not None and gui.wait_drawn())
        assert panel.silhouette.value is True
        assert gui._camera_key != first_key  # the camera image was drawn again, with the silhouette
        assert "on the arm" in gui.camera_panel.caption.content

        gui.toggle_arm_silhouette()  # key O
        wait_until(lambda: not session.snapshot().show_arm_silhouette and gui.wait_drawn())
        assert panel.silhouette.value is False
        assert guard.violations == []
    finally:
        gui.close()
        server.stop()
        session.close()
