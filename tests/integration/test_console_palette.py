"""One palette: the GUI's 3D view and the Rerun recording colour the same objects, segments and grasps alike."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from types import MappingProxyType

import numpy as np
import pytest
import rerun.chunk as rrc
import viser

from console.events import readonly
from console.gui.scene_view import SceneView, annotate_camera_image
from console.snapshot import CameraView, SessionSnapshot
from core.palette import (
    BACKGROUND_COLOUR,
    OBJECT_COLOURS,
    colour_for_object,
    colours_for_objects,
    grasp_score_colour,
)
from manipulation import PandaGripper
from recordings import SessionRecorder
from tests.integration.test_recordings_session import make_frame, make_grasps, make_result


def unpack_rgba(packed: int) -> tuple[int, int, int]:
    """Rerun stores a colour as one 0xRRGGBBAA integer."""
    return (packed >> 24) & 0xFF, (packed >> 16) & 0xFF, (packed >> 8) & 0xFF


def recorded_colours(path: Path) -> dict[str, list[tuple[int, int, int]]]:
    """The colours logged per entity path, in order."""
    reader = rrc.RrdReader(path)
    colours: dict[str, list[tuple[int, int, int]]] = {}
    for chunk in reader.stream(store=reader.recordings()[0]).to_chunks():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.endswith(":colors"):
                rows = batch.column(name).to_pylist()
                colours.setdefault(chunk.entity_path.lstrip("/"), []).extend(
                    unpack_rgba(v) for row in rows if row is not None for v in row
                )
    return colours


def test_palette_functions_agree() -> None:
    ids = np.array([-1, 0, 3, 17, 18, 250])
    assert [tuple(c) for c in colours_for_objects(ids)] == [colour_for_object(int(i)) for i in ids]
    assert colour_for_object(-5) == BACKGROUND_COLOUR
    assert colour_for_object(len(OBJECT_COLOURS)) == colour_for_object(0)
    assert len({tuple(c) for c in OBJECT_COLOURS}) == len(OBJECT_COLOURS)
    assert grasp_score_colour(0.3, valid=False) == grasp_score_colour(0.9, valid=False) != grasp_score_colour(0.9)
    greens = [grasp_score_colour(s)[1] for s in (0.0, 0.5, 1.0)]
    assert greens == sorted(greens)


@pytest.fixture()
def server() -> Iterator[viser.ViserServer]:
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield server
    server.stop()


def test_gui_and_recording_use_the_same_colours(server: viser.ViserServer, tmp_path: Path) -> None:
    frame, result, grasps = make_frame(), make_result(), make_grasps()
    path = tmp_path / "palette.rrd"
    with SessionRecorder(path) as recorder:
        recorder.log_detections(result)
        recorder.log_grasps(grasps)
    recorded = recorded_colours(path)

    snapshot = SessionSnapshot(
        status="", status_is_error=False, busy=None, phase=None, seed=0, threshold=0.5,
        camera=CameraView(readonly(frame.rgb), frame.intrinsics, readonly(frame.cam_to_world)),
        parse=result.parse, detections=tuple(result.detections), detection_threshold=result.threshold,
        relation_notes=(), selected_detection_index=None, grasps=tuple(grasps), selected_grasp_index=None,
        grasp_adjusted=False, scene_points=readonly(result.scene_points), scene_segments=readonly(result.scene_segment),
        episodes=(), query_history=(), regions=MappingProxyType({}), robot_description=Path("no-robot.urdf"), joint_names=(),
        joint_positions=readonly(np.zeros(0)), last_outcome=None,
    )
    view = SceneView(server, on_select_detection=lambda i: None, on_pixel=lambda u, v: None,
                     on_gizmo=lambda phase, pose: None)
    view.draw(snapshot, annotate_camera_image(snapshot))

    # Detection boxes: 3D in both, 2D in the recording.
    pid = result.detections[0].proposal.proposal_id
    gui_box = tuple(int(c) for c in view.object_handles[0].color)
    assert gui_box == colour_for_object(pid)
    assert recorded[f"world/objects/{pid}/box"] == [gui_box]
    assert recorded["world/camera/image/detections"] == [gui_box]

    # The scene cloud, point by point (object points and background).
    assert view.cloud_handle is not None
    gui_cloud = [tuple(int(v) for v in c) for c in np.asarray(view.cloud_handle.colors).reshape(-1, 3)]
    assert gui_cloud == recorded["world/scene/cloud"]
    assert BACKGROUND_COLOUR in gui_cloud and colour_for_object(pid) in gui_cloud

    # Grasp glyphs: every strip of a grasp's glyph in the recording has that grasp's GUI colour.
    strips_per_glyph = len(PandaGripper().glyph_lines(grasps[0].pose, grasps[0].width))
    recorded_grasps = recorded["world/grasps/candidates"]
    for index, handle in enumerate(view.grasp_handles):
        gui_colour = {tuple(int(v) for v in c) for c in np.asarray(handle.colors).reshape(-1, 3)}
        assert gui_colour == {grasp_score_colour(grasps[index].score, valid=grasps[index].valid)}
        mine = recorded_grasps[index * strips_per_glyph:(index + 1) * strips_per_glyph]
        assert set(mine) == gui_colour
    assert grasp_score_colour(grasps[1].score, valid=False) in recorded_grasps  # the refused one is red in both

    # The camera image tints each detection's mask with the object's colour.
    annotated = annotate_camera_image(snapshot)
    inside = np.zeros_like(result.detections[0].proposal.mask)
    inside[14:18, 14:26] = True  # within the mask, clear of the box outline and the score label
    assert np.all(result.detections[0].proposal.mask[inside])
    tint = annotated[inside].astype(float) - 0.55 * frame.rgb[inside].astype(float)
    assert np.allclose(tint, 0.45 * np.array(colour_for_object(pid)), atol=1.0)
