"""Headless Chromium for the benchmarks and tests that open the console as an operator would.

Debian's Chromium (``/usr/bin/chromium``, the ``chromium`` package), driven by Playwright, never a
downloaded browser. The flags keep it off the network (this machine reaches no update or sync
service, and Chromium would otherwise try them at every start) and let it run as root without a GPU.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS: tuple[str, ...] = (
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)
BACKGROUND_TAB_ARGS: tuple[str, ...] = ("--disable-background-timer-throttling", "--disable-renderer-backgrounding")
"""For pages that must keep running while another tab is in front (several tabs of one console)."""


def launch_chromium(playwright: Any, extra_args: Sequence[str] = ()) -> Any:
    """A headless Chromium browser from a ``sync_playwright()`` context."""
    return playwright.chromium.launch(executable_path=str(CHROMIUM), headless=True,
                                      args=[*CHROMIUM_ARGS, *extra_args])


def field_input(page: Any, label: str) -> Any:
    """The input next to a viser GUI label (viser's labels are not linked to their inputs by id, and
    the page's first text box is viser's own websocket URL field)."""
    node = page.locator("label").filter(has_text=re.compile(f"^{re.escape(label)}$")).first
    return node.locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]//input").first
