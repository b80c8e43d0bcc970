"""The console in headless Chromium, driven by Playwright: the whole operator loop and bad input.

Saves docs/console.png, the screenshot the README shows. Needs Debian's chromium at
/usr/bin/chromium (scripts/setup.sh --dev installs it); never downloads a browser.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import viser

from console.events import GraspsPlanned
from console.gui import serve
from console.gui.scene_view import GIZMO_SCALE_M as GIZMO_SCALE
from console.session import Session, SessionConfig
from core.geometry import pose_matrix
from manipulation import rescore
from tests.support.cells import crafted_world, hold_execution

CHROMIUM = Path("/usr/bin/chromium")
SCREENSHOT = Path(__file__).resolve().parents[2] / "docs" / "console.png"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]

pytestmark = [
    pytest.mark.slow,
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian chromium not installed (scripts/setup.sh --dev)"),
]


@pytest.fixture()
def console(tmp_path: Path) -> Iterator[tuple[Session, str, viser.ViserServer]]:
    session = Session(SessionConfig(record_path=tmp_path / "browser.rrd"), cell=crafted_world())
    server, gui = serve(session, host="127.0.0.1", port=0, verbose=False)
    try:
        yield session, f"http://127.0.0.1:{server.get_port()}", server
    finally:
        gui.close()
        server.stop()
        session.close()


@pytest.fixture()
def page(console):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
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
    raise AssertionError(f"status never showed {needle!r}; last: {text!r}")


def field(page, label: str):
    """The input next to a viser GUI label (viser's labels are not linked to their inputs by id)."""
    label_node = page.locator("label").filter(has_text=re.compile(f"^{re.escape(label)}$")).first
    return label_node.locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]//input").first


def type_query(page, text: str) -> None:
    box = field(page, "Query")
    box.fill(text)
    box.press("Enter")


def set_slider(page, label: str, value: float) -> None:
    """viser sliders come with a number box beside them: type the value there."""
    label_node = page.locator("label").filter(has_text=re.compile(f"^{re.escape(label)}$")).first
    row = label_node.locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]")
    box = row.locator("input:not([type=hidden])").last
    box.fill(f"{value:.2f}")
    box.press("Enter")


def choose(page, label: str, option_prefix: str) -> None:
    field(page, label).click()
    page.get_by_role("option").filter(has_text=option_prefix).first.click()


def test_full_loop_in_browser(console, page) -> None:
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
    SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SCREENSHOT), full_page=False)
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


def test_gizmo_drag_turns_grasp_invalid_and_back(console, page, tmp_path: Path) -> None:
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
        page.screenshot(path=str(SCREENSHOT.with_name("console-gizmo-refused.png")), full_page=False)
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
