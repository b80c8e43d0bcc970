"""Clearing the table from the console session: every object, or every match of a query, one pick after
another, each its own episode; Stop ends it."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from console import Session, SessionConfig
from recordings import read_episodes
from tests.support.cells import crafted_world, hold_execution

pytestmark = pytest.mark.slow


def test_declutter_clears_the_crafted_table_into_the_tray(tmp_path: Path) -> None:
    path = tmp_path / "declutter.rrd"
    session = Session(SessionConfig(record_path=path), cell=crafted_world())
    try:
        report = session.declutter()
        assert report.end == "nothing left"
        assert report.successes == 3 and report.picks >= 3
        assert [e.outcome.success for e in session.episodes].count(True) == 3
        assert len({e.object_id for e in session.episodes if e.outcome.success}) == 3, "each object picked once"
        assert "Clearing the table ended (nothing left)" in session.status
        episodes = len(session.episodes)
    finally:
        session.close()
    assert len(read_episodes(path)) == episodes, "each pick is its own episode in the recording"


def test_declutter_with_a_query_picks_only_its_matches(tmp_path: Path) -> None:
    session = Session(SessionConfig(record=False), cell=crafted_world())
    try:
        report = session.declutter("the red cube")
        assert report.successes == 1 and report.end == "nothing left"
        assert all("cube" in e.object_label for e in session.episodes)
        # the other two are still on the table
        assert len(session.detect("object").detections) >= 2
    finally:
        session.close()


def test_stop_ends_a_declutter_run(tmp_path: Path) -> None:
    session = Session(SessionConfig(record=False), cell=crafted_world())
    try:
        entered, release = hold_execution(session)
        reports = []
        runner = threading.Thread(target=lambda: reports.append(session.declutter()))
        runner.start()
        assert entered.wait(60), "the first pick never started"
        session.stop()
        release.set()
        runner.join(120)
        assert not runner.is_alive()
        assert reports and reports[0].end == "stopped"
        assert reports[0].picks <= 1 and reports[0].successes == 0
        assert "Clearing the table ended (stopped)" in session.status
    finally:
        session.close()
