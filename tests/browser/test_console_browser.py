"""The console in headless Chromium, driven by Playwright: the whole operator loop, bad input, the
keyboard, the help, the colour toggle, the live camera during a pick and one colour per object.

Takes the screenshots the README shows (console.png, the layout: camera docked left, 3D in the
middle, controls right; console-gizmo-refused.png): into pytest's temporary folder, or into docs/ when
``PICK_CONSOLE_SCREENSHOTS=docs`` asks to refresh them (a test run leaves the checkout as it was).
Needs Debian's chromium at /usr/bin/chromium (scripts/setup.sh --dev
installs it); never downloads a browser.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import viser

from benchmarks.browser import CHROMIUM, launch_chromium
from benchmarks.browser import field_input as field
from console.events import CameraUpdated, GraspsPlanned
from console.gui import ConsoleGui, serve
from console.gui.panels import detection_label
from console.gui.scene_view import GIZMO_SCALE_M as GIZMO_SCALE
from console.gui.scene_view import HOME_VIEW_POSITION, IMAGE_PLANE_DEPTH_M
from console.session import Session, SessionConfig
from core.geometry import pose_matrix
from core.palette import BACKGROUND_COLOUR, colour_for_object
from manipulation import rescore
from recordings import read_recording
from tests.integration.test_console_events import EventLog
from tests.support.cells import crafted_world, hold_execution

DOCS = Path(__file__).resolve().parents[2] / "docs"


@pytest.fixture()
def screenshots(tmp_path: Path) -> Path:
    """Where this test's screenshots go: docs/ when asked for (``PICK_CONSOLE_SCREENSHOTS=docs``)."""
    return DOCS if os.environ.get("PICK_CONSOLE_SCREENSHOTS") == "docs" else tmp_path

pytestmark = [
    pytest.mark.slow,
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian chromium not installed (scripts/setup.sh --dev)"),
]


@pytest.fixture()
def console(tmp_path: Path) -> Iterator[tuple[Session, str, viser.ViserServer]]:
    session = Session(SessionConfig(record_path=tmp_path / "browser.rrd"), cell=crafted_world())
    server, gui = serve(session, host="127.0.0.1", port=0, verbose=False)
    _GUIS.append(gui)
    try:
        yield session, f"http://127.0.0.1:{server.get_port()}", server
    finally:
        _GUIS.remove(gui)
        gui.close()
        server.stop()
        session.close()


@pytest.fixture()
def page(console):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = launch_chromium(p)
        page = browser.new_page(viewport={"width": 1500, "height": 950})
        page.goto(console[1])
        page.get_by_role("button", name="Detect").wait_for(timeout=30_000)
        yield page
        browser.close()


def status_text(page) -> str:
    locator = page.locator("p", has_text="Status:").or_(page.locator("p", has_text="Error:"))
    return locator.first.inner_text()


def wait_status(page, needle: str, timeout_s: float = 60.0) -> str:
    deadline = time.monotonic() + timeout_s
    text = ""
    while time.monotonic() < deadline:
        text = status_text(page)
        if needle.lower() in text.lower():
            return text
        page.wait_for_timeout(100)
    raise AssertionError(f"status never showed {needle!r}; last: {text!r}; {server_side()}")


def server_side() -> str:
    """What the session itself says (tells a stuck command from a page that was not redrawn)."""
    if not _GUIS:
        return "no console GUI"
    gui = _GUIS[-1]
    snap = gui.session.snapshot()
    threads = sorted(t.name for t in threading.enumerate())
    return (
        f"server: status {snap.status!r}, busy {snap.busy}, phase {snap.phase}, "
        f"redraw settled {gui.wait_drawn(2.0)}, threads {threads}"
    )


_GUIS: list[ConsoleGui] = []
"""The GUI the current test's page shows (set by the console fixture)."""


def type_query(page, text: str) -> None:
    """Type into the query box (no Enter: that would detect) and wait until the server has it.
    viser's client sends input through one throttled slot (one message per 50 ms, the latest wins):
    a key or a click that follows too soon replaces the text's update, and on a busy page (software
    WebGL) "too soon" can be hundreds of milliseconds."""
    field(page, "Query").fill(text)
    deadline = time.monotonic() + 10
    while _GUIS and _GUIS[-1].query_panel.query.value != text and time.monotonic() < deadline:
        page.wait_for_timeout(20)
    page.wait_for_timeout(60)


def press_enter_in_query(page) -> None:
    field(page, "Query").press("Enter")


def detect_with_enter(page, session: Session, query: str, timeout_s: float = 60.0) -> str:
    """Enter in the query box detects: wait until the session has this query's detections and the page
    lists them (the status line alone cannot tell one detection's "grasps valid" from the last's)."""
    press_enter_in_query(page)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        snapshot = session.snapshot()
        index = snapshot.selected_detection_index
        if session.busy is None and snapshot.query_history[:1] == (query,) and index is not None:
            label = detection_label(snapshot, index)
            if field(page, "Detection").input_value() == label:
                return wait_status(page, "grasps valid", max(1.0, deadline - time.monotonic()))
        page.wait_for_timeout(100)
    raise AssertionError(f"the page never listed the detections for {query!r}; status: {status_text(page)!r}")


def press_key(page, key: str) -> None:
    """A shortcut key, with the focus out of any text box (keys typed into inputs are ignored)."""
    page.locator("p", has_text="Status:").or_(page.locator("p", has_text="Error:")).first.click()
    page.keyboard.press(key)


def dismiss_notifications(page) -> None:
    """Close viser's "software WebGL" notice (this machine has no GPU) before a screenshot."""
    for button in page.locator(".mantine-Notification-closeButton").all():
        with contextlib.suppress(Exception):  # gone meanwhile
            button.click(timeout=2_000)


def set_slider(page, label: str, value: float) -> None:
    """viser sliders come with a number box beside them: type the value there."""
    label_node = page.locator("label").filter(has_text=re.compile(f"^{re.escape(label)}$")).first
    row = label_node.locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]")
    box = row.locator("input:not([type=hidden])").last
    box.fill(f"{value:.2f}")
    box.press("Enter")


def choose(page, label: str, option: str | re.Pattern[str]) -> None:
    """Pick the first option of a dropdown that contains ``option`` (text or pattern)."""
    field(page, label).click()
    page.get_by_role("option").filter(has_text=option).first.click()


def test_full_loop_in_browser(console, page, screenshots: Path) -> None:
    session, *_ = console
    # Bad input first: each gives a clear message and the console keeps working.
    type_query(page, "")
    page.get_by_role("button", name="Detect").click()
    wait_status(page, "empty")
    type_query(page, "y" * 10_000)
    page.get_by_role("button", name="Detect").click()
    wait_status(page, "too long")
    page.get_by_role("button", name="Execute").click()
    wait_status(page, "Nothing selected")

    # A query that matches nothing (threshold raised to the top, so no score can pass).
    default_threshold = session.threshold
    set_slider(page, "Threshold", 1.0)
    wait_status(page, "Threshold set to 1.00")
    type_query(page, "the red cube")
    page.get_by_role("button", name="Detect").click()
    wait_status(page, "Nothing matches")
    set_slider(page, "Threshold", default_threshold)
    wait_status(page, f"Threshold set to {default_threshold:.2f}")

    # Detect click -> detections drawn and grasps planned, five times (an empty query in between
    # resets the status instantly, so each wait sees only its own Detect).
    detect_to_drawn_s = []
    for query in ("the red cube", "red cube", "the red block", "a red cube", "red cube"):
        type_query(page, "")
        page.get_by_role("button", name="Detect").click()
        wait_status(page, "empty")
        type_query(page, query)
        started = time.perf_counter()
        page.get_by_role("button", name="Detect").click()
        wait_status(page, "grasps valid")
        detect_to_drawn_s.append(time.perf_counter() - started)
    assert session.result is not None and session.result.detections
    assert field(page, "Detection").input_value().startswith("#0")

    choose(page, "Grasp", "#0:")
    wait_status(page, "Press Execute")
    assert session.selected_grasp is session.grasps[0]
    # The README's screenshot: the detection tinted in its colour in the large camera view and in 3D,
    # its valid grasps, the selected one with its gizmo and score parts.
    dismiss_notifications(page)
    page.wait_for_timeout(1500)
    page.screenshot(path=str(screenshots / "console.png"), full_page=False)
    # Hold the pick at its start so the browser is seen showing the run (a sim pick takes well under
    # a second of wall time: polling alone can miss every phase), then let it go.
    entered, release = hold_execution(session)
    page.get_by_role("button", name="Execute").click()
    try:
        assert entered.wait(30)
        wait_status(page, "Executing")
        progress = page.locator(".mantine-Progress-root")
        progress.first.wait_for(state="visible", timeout=10_000)
    finally:
        release.set()
    outcome_text = wait_status(page, "Pick ", timeout_s=120)
    assert "succeeded" in outcome_text, outcome_text
    assert session.last_outcome is not None and session.last_outcome.success
    # Reported, not asserted: the console-complete issue tracks this number.
    print(json.dumps({
        "detect_click_to_drawn_s_median": round(float(np.median(detect_to_drawn_s)), 3),
        "detect_click_to_drawn_s": [round(v, 3) for v in detect_to_drawn_s],
        "model": session.detector.backend,
    }))


def test_unreachable_grasp_refused_in_browser(console, page) -> None:
    session, *_ = console
    type_query(page, "blue ball")
    page.get_by_role("button", name="Detect").click()
    wait_status(page, "grasps valid")
    detection = session.selected_detection
    assert detection is not None
    far = pose_matrix([2.5, 0.0, 0.3], np.diag([1.0, -1.0, -1.0]))
    assert session.result is not None
    candidate = rescore(far, detection.proposal.points, session.result.scene_points, session.cell.table_height,
                        reachability=session.cell.reachability_check)
    session.grasps.append(candidate)
    valid = sum(g.valid for g in session.grasps)
    session._publish(GraspsPlanned(detection=0, valid=valid, total=len(session.grasps),
                                   message="An out-of-reach grasp was added for this test."))
    choose(page, "Grasp", f"#{len(session.grasps) - 1}:")
    wait_status(page, "refused")
    page.get_by_role("button", name="Execute").click()
    wait_status(page, "Grasp refused")
    # Still working: a valid grasp can be chosen afterwards.
    choose(page, "Grasp", "#0:")
    wait_status(page, "Press Execute")


def project_to_page(page, server, points: np.ndarray) -> np.ndarray:
    """World points -> page pixels of the 3D canvas, through the browser client's own camera
    (viser reports it in OpenCV convention: +Z forward, +Y down)."""
    from viser import transforms as tf

    client = next(iter(server.get_clients().values()))
    camera = client.camera
    rotation = tf.SO3(np.asarray(camera.wxyz)).as_matrix()
    in_camera = (np.asarray(points, np.float64) - camera.position) @ rotation
    width, height = camera.image_width, camera.image_height
    focal = (height / 2.0) / np.tan(camera.fov / 2.0)
    u = width / 2.0 + focal * in_camera[:, 0] / in_camera[:, 2]
    v = height / 2.0 + focal * in_camera[:, 1] / in_camera[:, 2]
    canvases = page.locator("canvas")
    boxes = [canvases.nth(i).bounding_box() for i in range(canvases.count())]
    box = max((b for b in boxes if b), key=lambda b: b["width"] * b["height"])
    return np.stack([box["x"] + u * box["width"] / width, box["y"] + v * box["height"] / height], axis=1)


def test_gizmo_drag_turns_grasp_invalid_and_back(console, page, tmp_path: Path, screenshots: Path) -> None:
    session, _, server = console
    type_query(page, "red cube")
    page.get_by_role("button", name="Detect").click()
    wait_status(page, "grasps valid")
    choose(page, "Grasp", "#0:")
    wait_status(page, "Press Execute")
    grasp = session.selected_grasp
    assert grasp is not None and grasp.valid
    start_position = grasp.position.copy()
    approach = grasp.pose[:3, 2]
    # Bring the view close to the grasp, seen from the side, so that centimetres are many pixels.
    client = next(iter(server.get_clients().values()))
    client.camera.position = start_position + np.array([0.0, -0.45, 0.12])
    page.wait_for_timeout(500)
    client.camera.look_at = start_position  # after the position: setting the position shifts look_at
    page.wait_for_timeout(1500)
    # Grab the gizmo's approach (local +Z, blue) arrow near its tip (nearer its middle the object's
    # clickable 3D box is in front of it) and pull it 6 cm further along the approach: the fingers
    # go into the table, the grasp is refused. Then back to where it was.
    grab_at = start_position + 0.9 * GIZMO_SCALE * approach
    pushed = grab_at + 0.06 * approach
    dismiss_notifications(page)
    (x0, y0), (x1, y1) = project_to_page(page, server, np.stack([grab_at, pushed]))
    page.mouse.move(x0, y0)
    page.wait_for_timeout(300)
    page.mouse.down()
    try:
        for t in np.linspace(0.0, 1.0, 12)[1:]:
            page.mouse.move(x0 + t * (x1 - x0), y0 + t * (y1 - y0))
            page.wait_for_timeout(60)
        refused = wait_status(page, "refused", timeout_s=20)
        assert session.selected_grasp is not None and not session.selected_grasp.valid
        moved = session.selected_grasp.position - start_position
        assert float(moved @ approach) > 0.03, f"gizmo moved the grasp by {moved} ({refused})"
        page.screenshot(path=str(screenshots / "console-gizmo-refused.png"), full_page=False)
        for t in np.linspace(1.0, 0.0, 12)[1:]:
            page.mouse.move(x0 + t * (x1 - x0), y0 + t * (y1 - y0))
            page.wait_for_timeout(60)
        wait_status(page, "valid, score", timeout_s=20)
    finally:
        page.mouse.up()
    page.wait_for_timeout(500)
    back = session.selected_grasp
    assert back is not None and back.valid, back.refusal if back is not None else None
    assert np.linalg.norm(back.position - start_position) < 0.01
    assert session.grasp_adjusted
    # Execute still accepts the dragged-back grasp.
    page.get_by_role("button", name="Execute").click()
    assert "succeeded" in wait_status(page, "Pick ", timeout_s=120)


def test_two_tabs_share_state_and_a_second_execute_is_refused(console, page) -> None:
    session, url, _ = console
    other = page.context.browser.new_page(viewport={"width": 1500, "height": 950})
    other.goto(url)
    other.get_by_role("button", name="Detect").wait_for(timeout=30_000)
    type_query(page, "blue ball")
    page.get_by_role("button", name="Detect").click()
    wait_status(page, "grasps valid")
    # The other tab sees the same detections and status without doing anything.
    wait_status(other, "grasps valid")
    assert field(other, "Detection").input_value() == field(page, "Detection").input_value()
    choose(other, "Grasp", "#0:")
    wait_status(page, "Press Execute")  # a choice made in one tab shows in the other
    # Hold the pick at its start until the other tab has been checked.
    entered, release = hold_execution(session)
    page.get_by_role("button", name="Execute").click()
    assert entered.wait(30)
    try:
        # The other tab sees the run too: its Execute is disabled and its status says so. (If two
        # clicks still cross on the wire, the session refuses the second with "Busy": see
        # tests/test_console_actions.py.)
        wait_status(other, "Executing")
        other_execute = other.get_by_role("button", name="Execute")
        deadline = time.monotonic() + 10
        while not other_execute.is_disabled() and time.monotonic() < deadline:
            other.wait_for_timeout(100)
        assert other_execute.is_disabled()
    finally:
        release.set()
    assert "succeeded" in wait_status(page, "Pick ", timeout_s=120)
    assert len(session.episodes) == 1, "the refused Execute did not run a second pick"
    wait_status(other, "Pick ")
    other.close()


# ------------------------------------------------------------------------------------- the operator's view
IMAGE_PROBE = """
() => {
  const probe = { src: [], captions: [] };
  window.__probe = probe;
  new MutationObserver((records) => {
    for (const r of records) {
      if (r.type === "attributes" && r.target.tagName === "IMG") probe.src.push(performance.now());
    }
    for (const p of document.querySelectorAll("p")) {
      if ((p.innerText || "").startsWith("Live")) { probe.captions.push(p.innerText); break; }
    }
  }).observe(document.body, { subtree: true, childList: true, attributes: true, attributeFilter: ["src"] });
}
"""

PIXEL_AT = """
async ([u, v]) => {
  const img = [...document.querySelectorAll("img")].find((i) => i.naturalWidth === 640);
  if (!img) return null;
  await img.decode();
  const canvas = document.createElement("canvas");
  canvas.width = img.naturalWidth; canvas.height = img.naturalHeight;
  const ctx = canvas.getContext("2d");
  ctx.drawImage(img, 0, 0);
  return Array.from(ctx.getImageData(u, v, 1, 1).data.slice(0, 3));
}
"""


def detected_object(page, session: Session) -> tuple[int, tuple[int, int], np.ndarray]:
    """The first detection's object id as the page lists it, a pixel deep inside its mask, and the
    colour the page's camera image shows there."""
    label = field(page, "Detection").input_value()
    match = re.search(r"\(object (\d+)\)", label)
    assert match, label
    snapshot = session.snapshot()
    mask = snapshot.detections[0].proposal.mask
    import cv2

    inner = cv2.erode(mask.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    ys, xs = np.nonzero(inner if inner.any() else mask)
    k = int(np.argmin((ys - ys.mean()) ** 2 + (xs - xs.mean()) ** 2))
    u, v = int(xs[k]), int(ys[k])
    page.wait_for_timeout(500)
    shown = np.array(page.evaluate(PIXEL_AT, [u, v]), dtype=float)
    return int(match.group(1)), (u, v), shown


def expected_tint(session: Session, pixel: tuple[int, int], object_id: int) -> np.ndarray:
    camera = session.snapshot().camera
    assert camera is not None
    raw = camera.rgb[pixel[1], pixel[0]].astype(float)
    return 0.55 * raw + 0.45 * np.array(colour_for_object(object_id), dtype=float)


def test_live_camera_and_one_colour_per_object_across_a_pick(console, page) -> None:
    session, *_ = console
    log = EventLog(session)
    # The blue ball's id and the colour the page tints it in, before the pick.
    type_query(page, "blue ball")
    detect_with_enter(page, session, "blue ball")
    ball, pixel, shown = detected_object(page, session)
    assert np.abs(shown - expected_tint(session, pixel, ball)).max() < 30, (shown, expected_tint(session, pixel, ball))

    # Pick the red cube, counting the camera images the page shows meanwhile.
    type_query(page, "red cube")
    detect_with_enter(page, session, "red cube")
    cube, *_ = detected_object(page, session)
    assert cube != ball
    choose(page, "Grasp", re.compile(r"\bok\b"))
    wait_status(page, "Press Execute")
    page.evaluate(IMAGE_PROBE)
    page.get_by_role("button", name="Execute").click()
    wait_status(page, "Executing")
    outcome = wait_status(page, "Pick ", timeout_s=120)
    assert "succeeded" in outcome, outcome
    probe = page.evaluate("() => window.__probe")
    sent = log.of(CameraUpdated)
    assert len(sent) >= 5, f"only {len(sent)} live frames taken"
    assert len(probe["src"]) >= 3, f"the page showed {len(probe['src'])} camera images during the pick"
    assert any(c.startswith("Live") for c in probe["captions"])
    print(json.dumps({"live_frames_sent": len(sent), "camera_images_shown_in_page": len(probe["src"])}))

    # After the pick: the ball has the same id and the page tints it in the same colour.
    type_query(page, "blue ball")
    detect_with_enter(page, session, "blue ball")
    again, pixel, shown = detected_object(page, session)
    assert again == ball
    assert np.abs(shown - expected_tint(session, pixel, ball)).max() < 30
    # The cube, in the tray now, kept its id too (whatever the model makes of it there).
    snapshot = session.snapshot()
    assert snapshot.episodes[-1].object_id == cube
    assert session.result is not None
    tray_lo, tray_hi = snapshot.regions["tray"]
    in_tray = [snapshot.object_ids[p.proposal_id] for p in session.result.proposals
               if all(tray_lo[i] <= p.center[i] <= tray_hi[i] for i in (0, 1))]
    assert in_tray == [cube]


def test_shortcuts_and_help_panel(console, page) -> None:
    session, *_ = console
    help_text = page.get_by_text("Keys (when not typing)", exact=False).first
    assert help_text.is_visible()
    press_key(page, "h")
    help_text.wait_for(state="hidden", timeout=10_000)
    press_key(page, "h")
    help_text.wait_for(state="visible", timeout=10_000)
    # Keys typed into the query box are text, not shortcuts.
    type_query(page, "hx")
    assert help_text.is_visible() and session.busy is None

    # Enter detects, X executes, Escape stops.
    type_query(page, "red cube")
    detect_with_enter(page, session, "red cube")
    choose(page, "Grasp", re.compile(r"\bok\b"))
    wait_status(page, "Press Execute")
    entered, release = hold_execution(session)
    press_key(page, "x")
    try:
        assert entered.wait(30), "X did not execute"
        wait_status(page, "Executing")
        press_key(page, "Escape")
        wait_status(page, "Stopping")
    finally:
        release.set()
    outcome = wait_status(page, "Pick ", timeout_s=120)
    assert "failed" in outcome and session.last_outcome is not None
    assert session.last_outcome.failure == "stopped"
    # The recording marks the failure, so a replay finds it.
    assert session.recorder is not None
    session.recorder.flush()
    recording = read_recording(session.recorder.path, allow_incomplete=True)
    assert any("stopped" in text for text in recording.texts["session/failures"])
    # The episode list marks the failure and says where the replay finds it.
    page.get_by_text("Episodes", exact=True).first.wait_for()
    table = page.locator("table").filter(has_text="outcome").first
    assert "FAILED" in table.inner_text()
    assert str(session.snapshot().episodes[-1].recording_step) in table.inner_text()


def test_cloud_colour_toggle(console, page) -> None:
    session, _, server = console
    type_query(page, "blue ball")
    detect_with_enter(page, session, "blue ball")
    snapshot = session.snapshot()
    cloud = None
    for _ in range(50):
        gui_cloud = [h for name, h in server.scene._handle_from_node_name.items() if name == "/world/scene/cloud"]
        if gui_cloud:
            cloud = gui_cloud[0]
            break
        page.wait_for_timeout(100)
    assert cloud is not None
    assert field(page, "Cloud").input_value() == "Camera colours"
    rgb = np.asarray(cloud.colors).copy()
    assert len({tuple(c) for c in rgb}) > 100, "camera colours: many shades"

    press_key(page, "c")
    deadline = time.monotonic() + 20
    while field(page, "Cloud").input_value() != "Object colours" and time.monotonic() < deadline:
        page.wait_for_timeout(100)
    assert field(page, "Cloud").input_value() == "Object colours"
    page.wait_for_timeout(500)
    segments = {tuple(int(v) for v in c) for c in np.asarray(cloud.colors)}
    ball = snapshot.object_id(snapshot.detections[0])
    assert colour_for_object(ball) in segments and BACKGROUND_COLOUR in segments
    assert len(segments) <= 1 + len(snapshot.object_ids)  # one colour per object, plus the background

    choose(page, "Cloud", "Camera colours")  # and back, from the dropdown
    deadline = time.monotonic() + 20
    while not np.array_equal(np.asarray(cloud.colors), rgb) and time.monotonic() < deadline:
        page.wait_for_timeout(100)
    assert np.array_equal(np.asarray(cloud.colors), rgb)


CANVAS_SCALE = """() => {
  const canvas = [...document.querySelectorAll("canvas")].find((c) => c.clientWidth > 0 && c.width > 0);
  return canvas ? canvas.width / canvas.clientWidth : null;
}"""
"""The 3D canvas's backing store against its size on the page (1.0 at full resolution here)."""


def test_resolution_links_draw_the_3d_view_at_half_and_back(console, page) -> None:
    session, url, _ = console
    type_query(page, "red cube")
    detect_with_enter(page, session, "red cube")
    full = page.evaluate(CANVAS_SCALE)
    assert full is not None and full > 0.7  # viser's own adaptive setting may take it to 0.75
    page.get_by_role("link", name="half resolution").click()
    page.wait_for_url(re.compile(r"\?fixedDpr=0\.5$"), timeout=30_000)
    page.get_by_role("button", name="Detect").wait_for(timeout=30_000)
    deadline = time.monotonic() + 20
    while (page.evaluate(CANVAS_SCALE) or 0) > 0.6 and time.monotonic() < deadline:
        page.wait_for_timeout(100)
    assert abs(page.evaluate(CANVAS_SCALE) - 0.5) < 0.01
    # The page came back to the same session: its detections are still listed.
    listed = detection_label(session.snapshot(), 0)
    deadline = time.monotonic() + 10
    while field(page, "Detection").input_value() != listed and time.monotonic() < deadline:
        page.wait_for_timeout(100)
    assert field(page, "Detection").input_value() == listed
    page.get_by_role("link", name="full resolution").click()
    page.wait_for_url(url.rstrip("/") + "/", timeout=30_000)
    page.get_by_role("button", name="Detect").wait_for(timeout=30_000)
    deadline = time.monotonic() + 20
    while (page.evaluate(CANVAS_SCALE) or 0) < 0.7 and time.monotonic() < deadline:
        page.wait_for_timeout(100)
    assert page.evaluate(CANVAS_SCALE) > 0.7


def test_look_through_the_camera_and_click_an_object(console, page) -> None:
    """V puts the 3D view where the camera is, so the (clickable) camera image fills it; a click on
    an object in that image selects it (viser 1.1's GUI image itself takes no clicks)."""
    session, _, server = console
    type_query(page, "red cube; blue ball")
    detect_with_enter(page, session, "red cube; blue ball")
    snapshot = session.snapshot()
    ball = next(i for i, d in enumerate(snapshot.detections) if "ball" in d.query)
    assert snapshot.selected_detection_index != ball
    press_key(page, "v")
    client = next(iter(server.get_clients().values()))
    camera = snapshot.camera
    assert camera is not None
    deadline = time.monotonic() + 20
    while np.linalg.norm(client.camera.position - camera.cam_to_world[:3, 3]) > 0.05 and time.monotonic() < deadline:
        page.wait_for_timeout(100)
    page.wait_for_timeout(1500)
    # The ball's centre pixel, on the image plane in 3D, then where the page shows that point.
    ys, xs = np.nonzero(snapshot.detections[ball].proposal.mask)
    u, v = float(np.median(xs)), float(np.median(ys))
    k, depth = camera.intrinsics, IMAGE_PLANE_DEPTH_M
    on_plane = camera.cam_to_world @ np.array([(u - k.cx) / k.fx * depth, (v - k.cy) / k.fy * depth, depth, 1.0])
    (x, y), = project_to_page(page, server, on_plane[None, :3])
    page.mouse.click(x, y)
    wait_status(page, f"Detection {ball} selected")
    assert session.snapshot().selected_detection_index == ball
    press_key(page, "v")  # and back to the table
    deadline = time.monotonic() + 20
    while np.linalg.norm(client.camera.position - np.array(HOME_VIEW_POSITION)) > 0.05 and time.monotonic() < deadline:
        page.wait_for_timeout(100)
    assert np.linalg.norm(client.camera.position - np.array(HOME_VIEW_POSITION)) <= 0.05


def test_clear_the_table_runs_pick_after_pick_and_stop_ends_it(console, page) -> None:
    session, *_ = console
    page.get_by_role("button", name="Clear the table").click()
    wait_status(page, "Executing", timeout_s=60)
    first = len(session.episodes)
    page.get_by_role("button", name="Stop").click()
    ended = wait_status(page, "Clearing the table ended", timeout_s=60)
    assert "(stopped)" in ended, ended
    assert len(session.episodes) == first + 1 and not session.episodes[-1].outcome.success
    assert session.busy is None
