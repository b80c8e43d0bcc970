"""Crafted work cells for the console tests, a way to hold a call so a second command can race it, and
the motion a sim test runs."""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from console.session import Session
    from core.grasp import PickPlan
    from core.trajectory import PickMotion
    from sim import SimWorld

# A crafted, uncluttered scene: one object per category that the default backend can tell apart by
# colour and shape words, so the tests that use it check the wiring, not the model's limits.
CRAFTED_ENTRIES = ("cube", "ball", "cylinder")
CRAFTED_COLORS = ("red", "blue", "yellow")


def crafted_entry_names() -> tuple[str, ...]:
    """Catalog names of the crafted scene's objects: a red cube, a blue ball, a yellow cylinder."""
    from sim import find_entries

    names: list[str] = []
    for category, color in zip(CRAFTED_ENTRIES, CRAFTED_COLORS, strict=True):
        entries = list(find_entries(category=category, color=color, graspable=True))
        assert entries, f"catalog has no graspable {color} {category}"
        names.append(sorted(entries, key=lambda e: e.name)[0].name)
    return tuple(names)


def crafted_world(seed: int = 3) -> SimWorld:
    """A sim work cell holding the crafted scene (the caller closes it, or the Session that owns it does)."""
    from sim import SceneSpec, SimWorld

    names = crafted_entry_names()
    return SimWorld(SceneSpec(seed=seed, num_objects=len(names), entries=names))


def hold_call(owner: object, name: str) -> tuple[threading.Event, threading.Event]:
    """Make the next call of ``owner.name`` wait at its start: returns (entered, release), so a
    second command can be sent while the first is surely running."""
    entered, release = threading.Event(), threading.Event()
    original = getattr(owner, name)

    def held(*args: Any, **kwargs: Any) -> Any:
        entered.set()
        release.wait(30)
        return original(*args, **kwargs)

    setattr(owner, name, held)
    return entered, release


def hold_execution(session: Session) -> tuple[threading.Event, threading.Event]:
    """Hold the session's next pick at its start (a sim pick takes well under a second of wall time,
    too short to send a second command into reliably)."""
    return hold_call(session.cell, "execute")


def fixtures_only_motion(world: SimWorld, plan: PickPlan, *, without: tuple[str, ...] = ()) -> PickMotion:
    """The motion the pipeline would plan for ``plan`` from where the world's arm is, against the
    fixtures alone (no observed scene; ``without`` names fixtures to leave out): what a test of the
    sim's execution needs, whatever the objects around the target."""
    from manipulation.motion import CollisionScene, PickMotionPlanner, RobotModel

    arm = world.describe_arm()
    robot = RobotModel(arm)
    fixtures = [f for f in world.fixtures() if f.name not in without]
    scene = CollisionScene(robot, fixtures, table_height=world.table_height)
    return PickMotionPlanner(robot, scene).plan(plan, world.joint_positions()[: len(arm.joint_names)])
