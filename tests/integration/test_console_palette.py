"""One palette, one id per object: the GUI and the Rerun recording colour the same objects, segments and
grasps alike, by the object's persistent (track) id, and the tracker keeps that id across frames."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
import pytest
import rerun.chunk as rrc
import viser

from console.events import readonly
from console.gui.scene_view import SceneView, annotate_camera_image, cloud_colours, segment_object_ids
from console.snapshot import CameraView, SessionSnapshot
from console.tracking import MAX_MISSED, ObjectTracker
from core.palette import (
    BACKGROUND_COLOUR,
    OBJECT_COLOURS,
    REFUSED_COLOUR,
    colour_for_object,
    colours_for_objects,
    grasp_score_colour,
)
from recordings import SessionRecorder
from recordings.recorder import CLASS_ID_OFFSET
from tests.integration.test_recordings_session import make_frame, make_grasps, make_proposal, make_result

OBJECT_IDS = {3: 7, 5: 2}
"""The test result's proposal ids -> the track ids a tracker gave them."""


def unpack_rgba(packed: int) -> tuple[int, int, int]:
    """Rerun stores a colour as one 0xRRGGBBAA integer."""
    return (packed >> 24) & 0xFF, (packed >> 16) & 0xFF, (packed >> 8) & 0xFF


def recorded_columns(path: Path, suffix: str) -> dict[str, list[Any]]:
    """The values of every ``*<suffix>`` column per entity path, in order (rows flattened)."""
    reader = rrc.RrdReader(path)
    out: dict[str, list[Any]] = {}
    for chunk in reader.stream(store=reader.recordings()[0]).to_chunks():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.endswith(suffix):
                rows = batch.column(name).to_pylist()
                out.setdefault(chunk.entity_path.lstrip("/"), []).extend(
                    v for row in rows if row is not None for v in row
                )
    return out


def recorded_colours(path: Path) -> dict[str, list[tuple[int, int, int]]]:
    return {k: [unpack_rgba(v) for v in vs] for k, vs in recorded_columns(path, ":colors").items()}


def test_palette_functions_agree() -> None:
    ids = np.array([-1, 0, 3, 17, 18, 250])
    assert [tuple(c) for c in colours_for_objects(ids)] == [colour_for_object(int(i)) for i in ids]
    assert colour_for_object(-5) == BACKGROUND_COLOUR
    assert colour_for_object(len(OBJECT_COLOURS)) == colour_for_object(0)
    assert len({tuple(c) for c in OBJECT_COLOURS}) == len(OBJECT_COLOURS)
    assert grasp_score_colour(0.3, valid=False) == grasp_score_colour(0.9, valid=False) != grasp_score_colour(0.9)
    greens = [grasp_score_colour(s)[1] for s in (0.0, 0.5, 1.0)]
    assert greens == sorted(greens)


# ------------------------------------------------------------------------------------- tracking
def proposals_at(*centres: tuple[float, float, float]) -> list[Any]:
    return [make_proposal(pid, centre) for pid, centre in enumerate(centres)]


def test_tracker_keeps_ids_when_proposals_are_renumbered() -> None:
    tracker = ObjectTracker()
    a, b, c = (0.5, 0.0, 0.025), (0.6, 0.1, 0.025), (0.4, -0.2, 0.025)
    first = tracker.update(proposals_at(a, b, c))
    assert first == {0: 0, 1: 1, 2: 2}
    # The next frame finds the same objects in another order, one of them moved by a centimetre.
    second = tracker.update(proposals_at(c, (0.51, 0.0, 0.025), b))
    assert second == {0: 2, 1: 0, 2: 1}
    # A new object takes the lowest id no live track uses, so ids (and colours) stay distinct.
    third = tracker.update(proposals_at(a, b, c, (0.3, 0.3, 0.025)))
    assert third[3] == 3 and len(set(third.values())) == 4


def test_tracker_follows_a_picked_object_and_forgets_lost_ones() -> None:
    tracker = ObjectTracker()
    cube, ball = (0.5, 0.0, 0.025), (0.6, 0.1, 0.025)
    ids = tracker.update(proposals_at(cube, ball))
    in_tray = (0.22, 0.5, 0.04)
    # Unreported, a 60 cm move makes another object; reported (a pick placed it), it is the same one.
    unaware = ObjectTracker()
    unaware.update(proposals_at(cube, ball))
    assert unaware.update(proposals_at(ball, in_tray)) == {0: 1, 1: 2}
    tracker.relocate(ids[0], (0.21, 0.52, 0.03))
    assert tracker.update(proposals_at(ball, in_tray)) == {0: ids[1], 1: ids[0]}
    # A track unseen for more than MAX_MISSED frames is dropped; its id is free again.
    for _ in range(MAX_MISSED + 1):
        tracker.update(proposals_at(ball))
    assert set(tracker.tracks) == {ids[1]}
    # A proposal of a very different size does not take over a track at the same place.
    big = replace(make_proposal(0, ball), extents=np.array([0.3, 0.3, 0.3]))
    assert tracker.update([big]) != {0: ids[1]}
    tracker.reset()
    assert not tracker.tracks


# ------------------------------------------------------------------------------------- GUI vs recording
@pytest.fixture()
def server() -> Iterator[viser.ViserServer]:
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield server
    server.stop()


def snapshot_of(**changes: Any) -> SessionSnapshot:
    frame, result, grasps = make_frame(), make_result(), make_grasps()
    scene_colours = np.random.default_rng(2).integers(0, 255, (len(result.scene_points), 3), dtype=np.uint8)
    base = SessionSnapshot(
        status="", status_is_error=False, busy=None, phase=None, seed=0, threshold=0.5,
        camera=CameraView(readonly(frame.rgb), frame.intrinsics, readonly(frame.cam_to_world)),
        parse=result.parse, detections=tuple(result.detections), detection_threshold=result.threshold,
        relation_notes=(), selected_detection_index=None, grasps=tuple(grasps), selected_grasp_index=None,
        grasp_adjusted=False, scene_points=readonly(result.scene_points), scene_segments=readonly(result.scene_segment),
        episodes=(), query_history=(), regions=MappingProxyType({}), robot_description=Path("no-robot.urdf"),
        joint_names=(), joint_positions=readonly(np.zeros(0)), last_outcome=None,
        scene_colors=readonly(scene_colours), object_ids=MappingProxyType(dict(OBJECT_IDS)),
    )
    return replace(base, **changes)


def test_gui_and_recording_use_the_same_colours(server: viser.ViserServer, tmp_path: Path) -> None:
    snapshot = snapshot_of()
    result, grasps = make_result(), list(snapshot.grasps)
    result = replace(result, scene_colors=np.asarray(snapshot.scene_colors))
    path = tmp_path / "palette.rrd"
    with SessionRecorder(path) as recorder:
        recorder.log_detections(result, object_ids=OBJECT_IDS)
        recorder.log_grasps(grasps)
    recorded = recorded_colours(path)
    class_ids = recorded_columns(path, ":class_ids")

    view = SceneView(server, on_select_detection=lambda i: None, on_pixel=lambda u, v: None,
                     on_gizmo=lambda phase, pose: None)
    view.draw_objects(snapshot)
    view.draw_cloud(snapshot, "segments")
    view.draw_grasps(snapshot, show_refused=True)

    # Detection boxes, by track id: 3D in both, 2D in the recording; the class id is track id + 1.
    track = OBJECT_IDS[result.detections[0].proposal.proposal_id]
    gui_box = tuple(int(c) for c in view.object_handles[0].color)
    assert gui_box == colour_for_object(track)
    assert recorded[f"world/objects/{track}/box"] == [gui_box]
    assert recorded["world/camera/image/detections"] == [gui_box]
    assert class_ids[f"world/objects/{track}/box"] == [track + CLASS_ID_OFFSET]
    # One annotation context gives each class id the console's colour.
    contexts = recorded_columns(path, "AnnotationContext:context")["world"]
    entries = [e for c in contexts for e in (c if isinstance(c, list) else [c])]
    infos = {entry["class_id"]: entry["class_description"]["info"] for entry in entries}
    assert unpack_rgba(infos[track + CLASS_ID_OFFSET]["color"]) == colour_for_object(track)
    assert infos[0]["label"] == "background"

    # The scene cloud: the GUI's segment colours are the recording's class colours, point by point;
    # the recording keeps the camera's colours (the GUI's default), which the GUI shows in "rgb".
    assert view.cloud_handle is not None
    gui_cloud = [tuple(int(v) for v in c) for c in np.asarray(view.cloud_handle.colors).reshape(-1, 3)]
    recorded_ids = class_ids["world/scene/cloud"]
    assert gui_cloud == [unpack_rgba(infos[i]["color"]) if i else BACKGROUND_COLOUR for i in recorded_ids]
    assert colour_for_object(track) in gui_cloud and BACKGROUND_COLOUR in gui_cloud
    assert recorded["world/scene/cloud"] == [tuple(int(v) for v in c) for c in snapshot.scene_colors]
    assert np.array_equal(cloud_colours(snapshot, "rgb"), snapshot.scene_colors)
    assert set(segment_object_ids(snapshot).tolist()) == {-1, track}

    # Grasp glyphs: the valid ones in their score colour, the refused ones red, in both.
    valid = {grasp_score_colour(g.score, valid=True) for g in grasps if g.valid}
    gui_valid = {tuple(int(v) for v in c) for c in np.asarray(view.grasp_handles["valid"].colors).reshape(-1, 3)}
    gui_refused = {tuple(int(v) for v in c) for c in np.asarray(view.grasp_handles["refused"].colors).reshape(-1, 3)}
    assert gui_valid == valid and gui_refused == {REFUSED_COLOUR}
    assert set(recorded["world/grasps/candidates"]) == valid | {REFUSED_COLOUR}

    # The camera image tints each detection's mask with its object's colour.
    frame = make_frame()
    annotated = annotate_camera_image(snapshot)
    inside = np.zeros_like(result.detections[0].proposal.mask)
    inside[14:18, 14:26] = True  # within the mask, clear of the box outline and the score label
    assert np.all(result.detections[0].proposal.mask[inside])
    tint = annotated[inside].astype(float) - 0.55 * frame.rgb[inside].astype(float)
    assert np.allclose(tint, 0.45 * np.array(colour_for_object(track)), atol=1.0)


def test_each_part_is_sent_only_when_it_changed(server: viser.ViserServer) -> None:
    view = SceneView(server, on_select_detection=lambda i: None, on_pixel=lambda u, v: None,
                     on_gizmo=lambda phase, pose: None)
    snapshot = snapshot_of()
    assert view.draw_cloud(snapshot, "rgb") and view.draw_objects(snapshot) and view.draw_grasps(snapshot, False)
    # The same content again (a new snapshot of an unchanged scene): nothing is sent.
    again = snapshot_of()
    assert not view.draw_cloud(again, "rgb") and not view.draw_objects(again) and not view.draw_grasps(again, False)
    # A colour toggle re-sends the colours only (same cloud node), a refused toggle only visibility.
    cloud = view.cloud_handle
    assert view.draw_cloud(again, "segments") and view.cloud_handle is cloud
    refused = view.grasp_handles["refused"]
    assert view.draw_grasps(again, True) and view.grasp_handles["refused"] is refused and refused.visible
    # A selection re-draws the selected box (and its outline) and the selected glyph.
    selected = snapshot_of(selected_detection_index=0, selected_grasp_index=0)
    assert view.draw_objects(selected) and view.draw_grasps(selected, True)
    assert "selected" in view.grasp_handles and not view.draw_objects(selected)


def test_recorded_grasp_labels_are_short(tmp_path: Path) -> None:
    grasps = make_grasps()
    path = tmp_path / "labels.rrd"
    with SessionRecorder(path) as recorder:
        recorder.log_grasps(grasps)
        recorder.log_chosen_grasp(grasps[0])
    labels = [label for label in recorded_columns(path, ":labels")["world/grasps/chosen"] if label]
    assert labels == [f"{grasps[0].approach} {grasps[0].score:.2f}"]
    details = recorded_columns(path, "summary")["world/grasps/chosen"]
    assert details == [grasps[0].summary()]  # the score parts: shown when the glyph is selected
