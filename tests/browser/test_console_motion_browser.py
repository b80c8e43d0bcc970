"""The motion preview in headless Chromium: after Detect, the auto-selected grasp's whole motion is
planned and checked, the ghost arm appears in the 3D view and the Motion panel says the verdict;
scrubbing moves the ghost.

Needs Debian's chromium at /usr/bin/chromium (never a downloaded browser); everything on 127.0.0.1.
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import viser

from benchmarks.browser import CHROMIUM, field_input, launch_chromium
from console.gui import ConsoleGui, serve
from console.session import Session, SessionConfig
from tests.support.cells import crafted_world

pytestmark = [
    pytest.mark.slow,
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian chromium not installed (scripts/setup.sh --dev)"),
]


@pytest.fixture()
def console(tmp_path: Path) -> Iterator[tuple[Session, ConsoleGui, viser.ViserServer, str]]:
    session = Session(SessionConfig(record_path=tmp_path / "motion-browser.rrd"), cell=crafted_world())
    server, gui = serve(session, host="127.0.0.1", port=0, verbose=False)
    try:
        yield session, gui, server, f"http://127.0.0.1:{server.get_port()}"
    finally:
        gui.close()
        server.stop()
        session.close()


def wait_for(condition, what: str, timeout_s: float = 60.0, page=None) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        if page is not None:
            page.wait_for_timeout(100)
        else:
            time.sleep(0.1)


def test_detect_shows_the_ghost_arm_and_the_motion_verdict(console) -> None:
    from playwright.sync_api import sync_playwright

    session, gui, server, url = console
    with sync_playwright() as p:
        browser = launch_chromium(p)
        try:
            page = browser.new_page(viewport={"width": 1500, "height": 950})
            page.goto(url)
            page.get_by_role("button", name="Detect").wait_for(timeout=60_000)
            box = field_input(page, "Query")
            box.fill("the red cube")
            wait_for(lambda: gui.query_panel.query.value == "the red cube", "the query to reach the server", 10, page)
            page.get_by_role("button", name="Detect").click()

            # The auto-selected grasp's motion is planned and checked, and the page says so.
            verdict = page.get_by_text(re.compile(r"Motion (planned and checked|refused)")).first
            verdict.wait_for(timeout=120_000)
            preview = session.snapshot().motion
            assert preview is not None, session.status
            assert preview.grasp_index == session.snapshot().selected_grasp_index
            panel_text = page.get_by_text(re.compile(r"^(Clear|Refused): Motion")).first
            panel_text.wait_for(timeout=30_000)
            assert preview.verdict in panel_text.inner_text()
            page.get_by_text("Motion time", exact=True).first.wait_for(timeout=10_000)
            page.get_by_role("button", name="Play").wait_for(timeout=10_000)

            # The ghost arm: its scene node exists and is shown, with the arm's links under it.
            ghost = server.scene._handle_from_node_name.get("/world/ghost")
            assert ghost is not None, "the ghost arm is not in the scene"
            wait_for(lambda: ghost.visible, "the ghost arm to be shown", 20, page)
            links = [n for n in server.scene._handle_from_node_name if n.startswith("/world/ghost/")]
            assert len(links) > 10, links

            # Scrubbing to the start moves the ghost (what the operator drags in the panel).
            def pose() -> list[tuple[float, ...]]:
                return [tuple(np.round(np.asarray(server.scene._handle_from_node_name[n].wxyz), 5)) for n in links]

            before = pose()
            gui.scrub_motion(0.0)
            assert gui.wait_drawn()
            assert pose() != before
            page.screenshot(path=str(Path(session.snapshot().recording or ".").parent / "motion-preview.png"))
        finally:
            browser.close()
