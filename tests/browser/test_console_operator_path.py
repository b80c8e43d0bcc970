"""The operator's first pick as a newcomer makes it: the console served behind its token with the access
gate on, opened at the URL it prints; type a query, press Enter, press Execute without touching the grasp
list: the object lands in the tray.

Needs Debian's chromium at /usr/bin/chromium (never a downloaded browser); everything on 127.0.0.1.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest

from tests.support.served import recorded_events, served_console

CHROMIUM = Path("/usr/bin/chromium")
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


def field(page, label: str):
    """The input next to a viser GUI label (viser's labels are not linked to their inputs by id)."""
    label_node = page.locator("label").filter(has_text=re.compile(f"^{re.escape(label)}$")).first
    return label_node.locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]//input").first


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
        browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1500, "height": 950})
            page.goto(console.url)  # the URL the console prints, token included
            page.get_by_role("button", name="Execute").wait_for(timeout=60_000)
            page.get_by_text("You are the operator").first.wait_for(timeout=30_000)

            box = field(page, "Query")
            box.fill("the red cube")
            box.press("Enter")
            planned = wait_for_status(page, "Press Execute")
            assert "grasps valid" in planned, planned
            session = console.session
            snapshot = session.snapshot()
            assert snapshot.selected_grasp is not None and snapshot.selected_grasp.valid
            # The grasp list shows the selected grasp: nothing for the operator to choose first.
            assert field(page, "Grasp").input_value().startswith(f"#{snapshot.selected_grasp_index}:")

            page.get_by_role("button", name="Execute").click()
            outcome = wait_for_status(page, "Pick ")
            assert "succeeded" in outcome, outcome
            assert session.last_outcome is not None and session.last_outcome.success
            events = recorded_events(console)
            assert any("detect query='the red cube'" in e for e in events), events[-10:]
            assert not any("refused" in e and "operator" in e for e in events), "the operator was refused"
        finally:
            browser.close()
