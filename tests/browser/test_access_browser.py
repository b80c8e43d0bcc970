"""The served console in real Chromium tabs: the sign-in page, the token, operator and observer, and
the operator's text reaching the server (Enter in the query box, the first text on a fresh page).

Needs Debian's chromium at /usr/bin/chromium (never a downloaded browser); everything on 127.0.0.1.
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from benchmarks.browser import CHROMIUM, launch_chromium
from console.events import DetectionsFound, Refused
from console.serve import RunningConsole
from tests.integration.test_console_events import EventLog
from tests.support.served import TEST_TOKEN, recorded_events, served_console, wait_until

pytestmark = [
    pytest.mark.slow,
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian chromium not installed (scripts/setup.sh --dev)"),
]


@pytest.fixture()
def console(tmp_path: Path) -> Iterator[RunningConsole]:
    with served_console(tmp_path / "browser-access.rrd") as running:
        yield running


@pytest.fixture()
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        instance = launch_chromium(p)
        yield instance
        instance.close()


def test_sign_in_then_operator_and_observer(console: RunningConsole, browser) -> None:
    context = browser.new_context(viewport={"width": 1400, "height": 900})
    first = context.new_page()
    # Without the token: the sign-in page, and nothing of the console.
    first.goto(f"http://127.0.0.1:{console.port}/")
    assert first.title() == "pick-console: sign in"
    assert first.get_by_role("button", name="Detect").count() == 0
    first.get_by_label("Token").fill("not the token, sorry")
    first.get_by_role("button", name="Open the console").click()
    first.get_by_text("The token was wrong").wait_for(timeout=10_000)
    first.get_by_label("Token").fill(TEST_TOKEN)
    first.get_by_role("button", name="Open the console").click()
    first.get_by_role("button", name="Detect").wait_for(timeout=60_000)
    assert "token" not in first.url  # swapped for the cookie
    first.get_by_text("You are the operator").first.wait_for(timeout=30_000)

    second = context.new_page()  # same browser: the cookie opens it
    second.goto(f"http://127.0.0.1:{console.port}/")
    second.get_by_role("button", name="Detect").wait_for(timeout=60_000)
    second.get_by_text("drives the arm").first.wait_for(timeout=30_000)
    second.get_by_role("button", name="Execute").click(timeout=60_000)
    second.get_by_text("only the operator").first.wait_for(timeout=30_000)
    wait_until(lambda: any("refused 'Execute'" in e for e in recorded_events(console)), what="the refusal recorded")

    second.get_by_role("button", name="Request control").click(timeout=60_000)
    wait_until(lambda: console.gate.control.requests != (), what="the request")
    first.get_by_role("button", name="Hand over to").click(timeout=60_000)
    second.get_by_text("You are the operator").first.wait_for(timeout=30_000)
    first.get_by_text("drives the arm").first.wait_for(timeout=30_000)

    other = browser.new_context().new_page()  # another browser profile: no cookie
    other.goto(f"http://127.0.0.1:{console.port}/")
    assert other.title() == "pick-console: sign in"


# ------------------------------------------------------------------------- the operator's text
QUERIES = ("red cube", "the blue ball", "a yellow cylinder", "the red cube")


def query_box(page: Any) -> Any:
    """The Query text box (found by its label, as an operator finds it)."""
    label = page.locator("label").filter(has_text=re.compile("^Query$")).first
    return label.locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]//input").first


def status_text(page: Any) -> str:
    line = page.locator("p", has_text="Status:").or_(page.locator("p", has_text="Error:")).first
    return str(line.inner_text()) if line.count() else ""


def detect_queries(console: RunningConsole) -> list[str]:
    """The queries of the Detects the session recorded, in order."""
    found = []
    for event in recorded_events(console):
        match = re.match(r"detect query='(.*)' \[", event)
        if match:
            found.append(match.group(1))
    return found


def open_as_operator(console: RunningConsole, browser: Any) -> tuple[Any, Any]:
    """A fresh browser profile on the URL the console prints (with its token); returns (context, page)
    once the Query box shows. The previous pages must be gone, so that this one is the operator."""
    wait_until(lambda: not console.gate.control.clients, what="the previous page to leave")
    context = browser.new_context(viewport={"width": 1400, "height": 900})
    page = context.new_page()
    assert console.url.startswith("http://127.0.0.1:") and "?token=" in console.url
    page.goto(console.url)
    query_box(page).wait_for(timeout=60_000)
    return context, page


def wait_for_detect(console: RunningConsole, log: EventLog, count: int, page: Any, refused_before: int) -> str:
    """Wait for the session's ``count``-th Detect to end and for the page to show it; its status line.
    Fails at once when the session refused a Detect for an empty query since ``refused_before``
    refusals (count them before typing)."""
    deadline = time.monotonic() + 60
    while len(log.of(DetectionsFound)) < count:
        empty = [r.message for r in log.of(Refused)[refused_before:] if "empty" in r.message.lower()]
        assert not empty, f"Detect ran on an empty query while the page showed {query_box(page).input_value()!r}: {empty}"
        assert time.monotonic() < deadline, f"no Detect #{count} within 60 s; the page says {status_text(page)!r}"
        time.sleep(0.05)
    found = log.of(DetectionsFound)[count - 1]
    wait_until(lambda: console.session.busy is None, timeout_s=60, what="the detect to end")
    while found.query not in status_text(page) and "detection" not in status_text(page).lower():
        assert time.monotonic() < deadline, f"the page never showed the detect: {status_text(page)!r}"
        page.wait_for_timeout(50)
    return status_text(page)


def test_enter_in_the_query_box_detects(console: RunningConsole, browser) -> None:
    log = EventLog(console.session)
    context, page = open_as_operator(console, browser)
    try:
        box = query_box(page)
        refused_before = len(log.of(Refused))
        box.fill("red cube")
        box.press("Enter")
        status = wait_for_detect(console, log, 1, page, refused_before)
        assert log.of(DetectionsFound)[0].query == "red cube"
        assert "detection" in status.lower() and "empty" not in status.lower(), status
        assert not any("form" in r.message.lower() for r in log.of(Refused))  # no "forms are not used here"
        assert detect_queries(console)[-1] == "red cube"
    finally:
        context.close()


def test_fresh_pages_never_lose_the_first_text(console: RunningConsole, browser) -> None:
    """20 fresh page loads, each typing a query at once and pressing Enter or Detect: every Detect
    runs on the text the page shows. Every other page also sends a message (a click on "Look at the
    table") just before the text: the text then waits in viser's throttled slot, where the form's
    "dirty" notice used to replace it."""
    log = EventLog(console.session)
    typed: list[str] = []
    started = time.monotonic()
    for index in range(20):
        context, page = open_as_operator(console, browser)
        try:
            query = QUERIES[index % len(QUERIES)]
            box = query_box(page)
            refused_before = len(log.of(Refused))
            if index % 2:
                page.get_by_role("button", name="Look at the table").click()
            box.fill(query)
            typed.append(query)
            if index % 2:
                page.wait_for_timeout(200)  # past the throttle's window: the text, if sent, is there
            if index % 4 < 2:
                box.press("Enter")
            else:
                page.get_by_role("button", name="Detect", exact=True).click()
            status = wait_for_detect(console, log, len(typed), page, refused_before)
            assert "empty" not in status.lower(), (index, query, status)
            assert log.of(DetectionsFound)[-1].query == query, (index, query, status)
        finally:
            context.close()
            console.gui.query_panel.query.value = ""  # the next page starts with an empty box
    assert not [r.message for r in log.of(Refused) if "empty" in r.message.lower()]
    assert detect_queries(console)[-20:] == typed
    assert time.monotonic() - started < 400
