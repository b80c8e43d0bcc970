"""Shared test setup: offline model loading, the test groups, and the fixtures several test files use.

Groups (markers are registered in pyproject.toml; ``--strict-markers`` rejects unknown ones):

- ``tests/unit``: fast, no physics loop and no browser;
- ``tests/integration``: pybullet scenes, sessions and recordings (the heavy ones are marked ``slow``);
- ``tests/browser``: the console in headless Chromium, marked ``browser`` and ``slow`` here by path.

The quick edit-test loop is ``.venv/bin/python -m pytest -m "not slow"``.

Helpers that are plain functions (crafted clouds and cells, holding a call) live in ``tests/support``;
this file turns the ones that many tests build the same way into fixtures.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

# Set when pytest loads this file, before any test module imports transformers: models load from
# local files, never from the hub.
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

if TYPE_CHECKING:
    from console.session import Session
    from sim import SimWorld

TESTS = Path(__file__).resolve().parent
BROWSER = TESTS / "browser"


@pytest.hookimpl(tryfirst=True)  # before -m deselects: `-m 'not slow'` must see the marks
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Everything under tests/browser drives Chromium: mark it ``browser`` and ``slow``."""
    for item in items:
        if item.path.is_relative_to(BROWSER):
            item.add_marker(pytest.mark.browser)
            item.add_marker(pytest.mark.slow)


@pytest.fixture()
def tmp_recording(tmp_path: Path) -> Path:
    """Where a test's session recording goes (not created yet)."""
    return tmp_path / "session.rrd"


@pytest.fixture()
def crafted_cell() -> Iterator[SimWorld]:
    """The crafted sim cell (a red cube, a blue ball, a yellow cylinder; seed 3), closed afterwards."""
    from tests.support.cells import crafted_world

    cell = crafted_world()
    try:
        yield cell
    finally:
        cell.close()


@pytest.fixture()
def crafted_session(crafted_cell: SimWorld, tmp_recording: Path) -> Iterator[Session]:
    """A headless Session on ``crafted_cell`` with the default model, recording to ``tmp_recording``."""
    from console.session import Session, SessionConfig

    session = Session(SessionConfig(record_path=tmp_recording), cell=crafted_cell)
    try:
        yield session
    finally:
        session.close()  # closes the recorder and the cell (closing a SimWorld twice is harmless)
