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

from console.gui import serve
from console.session import Session, SessionConfig
from manipulation import rescore
from perception.geometry import pose_matrix
from tests.test_console_session import crafted_world

CHROMIUM = Path("/usr/bin/chromium")
SCREENSHOT = Path(__file__).resolve().parent.parent / "docs" / "console.png"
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
def console(tmp_path: Path) -> Iterator[tuple[Session, str]]:
    session = Session(SessionConfig(record_path=tmp_path / "browser.rrd"), world=crafted_world())
    server, gui = serve(session, host="127.0.0.1", port=0, verbose=False)
    try:
        yield session, f"http://127.0.0.1:{server.get_port()}"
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
    session, _ = console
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

    type_query(page, "the red cube")
    started = time.perf_counter()
    page.get_by_role("button", name="Detect").click()
    wait_status(page, "grasps valid")
    detect_to_drawn_s = time.perf_counter() - started
    assert session.result is not None and session.result.detections
    assert field(page, "Detection").input_value().startswith("#0")

    choose(page, "Grasp", "#0:")
    wait_status(page, "Press Execute")
    assert session.selected_grasp is session.grasps[0]
    page.get_by_role("button", name="Execute").click()
    wait_status(page, "Executing")
    outcome_text = wait_status(page, "Pick ", timeout_s=120)
    assert "succeeded" in outcome_text, outcome_text
    assert session.last_outcome is not None and session.last_outcome.success
    SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SCREENSHOT), full_page=False)
    # Reported, not asserted: the console-complete issue tracks this number.
    print(json.dumps({"detect_click_to_drawn_s": round(detect_to_drawn_s, 3)}))


def test_unreachable_grasp_refused_in_browser(console, page) -> None:
    session, _ = console
    type_query(page, "blue ball")
    page.get_by_role("button", name="Detect").click()
    wait_status(page, "grasps valid")
    detection = session.selected_detection
    assert detection is not None
    far = pose_matrix([2.5, 0.0, 0.3], np.diag([1.0, -1.0, -1.0]))
    candidate = rescore(far, detection.proposal.points, session.result.scene_points, session.world.table_height,
                        reachability=session.world.reachability_check)
    session.grasps.append(candidate)
    session._publish("grasps", "An out-of-reach grasp was added for this test.")
    choose(page, "Grasp", f"#{len(session.grasps) - 1}:")
    wait_status(page, "refused")
    page.get_by_role("button", name="Execute").click()
    wait_status(page, "Grasp refused")
    # Still working: a valid grasp can be chosen afterwards.
    choose(page, "Grasp", "#0:")
    wait_status(page, "Press Execute")
