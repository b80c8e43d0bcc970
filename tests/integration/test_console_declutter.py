"""Clearing the table from the console session: every object, or every match of a query, one pick after
another, each its own episode; Stop ends it."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from console import Session, SessionConfig
from core.cell import PickOutcome, PickTarget
from core.grasp import PickPlan, same_grasp
from core.trajectory import PickMotion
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


def test_declutter_never_repeats_a_failed_grasp(tmp_path: Path) -> None:
    # the first pick "slips" without the arm moving; the run must choose again, and not the same grasp
    world = crafted_world()
    session = Session(SessionConfig(record=False), cell=world)
    tried: list[np.ndarray] = []
    original = world.execute

    def first_one_slips(plan: PickPlan, target: PickTarget, motion: PickMotion, **kwargs: Any) -> PickOutcome:
        tried.append(np.array(plan.grasp.pose, dtype=np.float64))
        if len(tried) > 1:
            return original(plan, target, motion, **kwargs)
        return PickOutcome(success=False, grasped=False, held_after_carry=False, in_tray=False,
                           failed_phase="lift", reason="slipped on lift (test)", failure="slipped_on_lift",
                           object_final_position=world.object_center(world.target_object(target)))

    world.execute = first_one_slips  # type: ignore[method-assign]
    try:
        report = session.declutter("the red cube")
        assert report.picks == 2 and report.successes == 1 and report.end == "nothing left", report
        assert not same_grasp(tried[1], tried[0]), "the grasp that failed was tried again"
    finally:
        session.close()
