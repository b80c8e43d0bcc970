"""The served console in real Chromium tabs: the sign-in page, the token, operator and observer.

Needs Debian's chromium at /usr/bin/chromium (never a downloaded browser); everything on 127.0.0.1.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from console.network import RunningConsole
from tests.support.served import TEST_TOKEN, recorded_events, served_console, wait_until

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


@pytest.fixture()
def console(tmp_path: Path) -> Iterator[RunningConsole]:
    with served_console(tmp_path / "browser-access.rrd") as running:
        yield running


@pytest.fixture()
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        instance = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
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
