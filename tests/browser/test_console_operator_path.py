"""The operator's first pick as a newcomer makes it: the console served behind its token with the access
gate on, opened at the URL it prints; type a query, press Enter, press Execute without touching the grasp
list: the object lands in the tray.

Needs Debian's chromium at /usr/bin/chromium (never a downloaded browser); everything on 127.0.0.1.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from benchmarks.browser import CHROMIUM, field_input, launch_chromium
from tests.support.served import recorded_events, served_console

pytestmark = [
    pytest.mark.slow,
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian chromium not installed (scripts/setup.sh --dev)"),
]


def wait_for_status(page, needle: str, timeout_s: float = 120.0) -> str:
    deadline = time.monotonic() + timeout_s
    text = ""
    while time.monotonic() < deadline:
        locator = page.locator("p", has_text="Status:")
        text = locator.first.inner_text() if locator.count() else ""
        if needle.lower() in text.lower():
            return text
        page.wait_for_timeout(100)
    raise AssertionError(f"the status never said {needle!r}; last: {text!r}")


def test_query_enter_then_execute_is_a_pick(tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    with served_console(tmp_path / "operator-path.rrd") as console, sync_playwright() as p:
        browser = launch_chromium(p)
        try:
            page = browser.new_page(viewport={"width": 1500, "height": 950})
            page.goto(console.url)  # the URL the console prints, token included
            page.get_by_role("button", name="Execute").wait_for(timeout=60_000)
            page.get_by_text("You are the operator").first.wait_for(timeout=30_000)

            box = field_input(page, "Query")
            box.fill("the red cube")
            box.press("Enter")
            planned = wait_for_status(page, "Press Execute")
            assert "grasps valid" in planned, planned
            session = console.session
            snapshot = session.snapshot()
            assert snapshot.selected_grasp is not None and snapshot.selected_grasp.valid
            # The grasp list shows the selected grasp: nothing for the operator to choose first.
            assert field_input(page, "Grasp").input_value().startswith(f"#{snapshot.selected_grasp_index}:")

            page.get_by_role("button", name="Execute").click()
            outcome = wait_for_status(page, "Pick ")
            assert "succeeded" in outcome, outcome
            assert session.last_outcome is not None and session.last_outcome.success
            events = recorded_events(console)
            assert any("detect query='the red cube'" in e for e in events), events[-10:]
            assert not any("refused" in e and "operator" in e for e in events), "the operator was refused"
        finally:
            browser.close()
