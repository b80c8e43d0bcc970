"""The console's GUI panels: thin views over a :class:`console.snapshot.SessionSnapshot`.

Each panel builds its viser controls once, forwards the operator's input to :class:`ConsoleActions`
(which runs the command off the GUI thread), and redraws itself from a snapshot in ``draw``. Panels
hold no session state of their own beyond what they drew last; they never see the session.

Dropdown choices map to indices through the mapping each draw builds: a label is never parsed back.
Updates the server makes itself (a draw) arrive with ``event.client`` None and are not operator input.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import numpy.typing as npt
import viser

from console.snapshot import EpisodeRecord, SessionSnapshot
from core.grasp import PICK_PHASES, GraspCandidate

NO_ITEMS: str = "(none)"
EPISODES_SHOWN = 10


class ConsoleActions(Protocol):
    """What the panels can ask for; each call returns at once (the work runs on a worker)."""

    def detect(self, query: str) -> None: ...

    def set_threshold(self, value: float) -> None: ...

    def select_detection(self, index: int) -> None: ...

    def select_grasp(self, index: int) -> None: ...

    def execute(self) -> None: ...

    def stop(self) -> None: ...

    def new_scene(self, seed: int | None) -> None: ...

    def reset(self) -> None: ...


def _from_operator(event: viser.GuiEvent) -> bool:
    """True for input from a browser; False for the server's own updates (its draws)."""
    return event.client is not None


def describe_parse(snapshot: SessionSnapshot) -> str:
    """The parsed-query line under the query box ('' before the first Detect)."""
    if snapshot.parse is None:
        return ""
    text = f"Parsed — {snapshot.parse.describe()}"
    if snapshot.detection_threshold is not None:
        text += f" | threshold {snapshot.detection_threshold:.2f}"
    if snapshot.relation_notes:
        text += " | " + "; ".join(snapshot.relation_notes)
    return text


def grasp_details(grasp: GraspCandidate | None) -> str:
    if grasp is None:
        return "Select a grasp to see its score parts."
    parts = " · ".join(f"{name} {value:.2f}" for name, value in grasp.score_parts.items())
    state = "valid" if grasp.valid else f"refused: {grasp.refusal}"
    return f"Score {grasp.score:.2f} ({state}) — {parts}"


def grasp_label(index: int, grasp: GraspCandidate) -> str:
    return f"#{index}: {grasp.approach} {'ok' if grasp.valid else 'refused'} score {grasp.score:.2f}"


def progress_percent(snapshot: SessionSnapshot) -> float:
    """How far the running pick is, by phase (the middle of the phase it is in)."""
    if snapshot.phase is None:
        return 0.0
    return 100.0 * (PICK_PHASES.index(snapshot.phase) + 0.5) / len(PICK_PHASES)


def episodes_table(episodes: tuple[EpisodeRecord, ...]) -> str:
    if not episodes:
        return "No episodes yet."
    rows = ["| # | query | outcome |", "|---|---|---|"]
    for ep in reversed(episodes[-EPISODES_SHOWN:]):
        outcome = "success" if ep.outcome.success else f"failed ({ep.outcome.failed_phase})"
        rows.append(f"| {ep.episode} | {ep.query} | {outcome} |")
    return "\n".join(rows)


class _IndexedDropdown:
    """A dropdown whose options stand for indices (with a "(none)" entry when ``allow_none``)."""

    def __init__(self, gui: viser.GuiApi, label: str, allow_none: bool) -> None:
        self.handle: viser.GuiDropdownHandle[str] = gui.add_dropdown(label, [NO_ITEMS])
        self._allow_none = allow_none
        self._index_of: dict[str, int] = {}

    def show(self, labels: list[str], selected: int | None) -> None:
        options = ([NO_ITEMS] if self._allow_none or not labels else []) + labels
        self._index_of = {label: index for index, label in enumerate(labels)}
        self.handle.options = options
        if selected is not None and 0 <= selected < len(labels):
            self.handle.value = labels[selected]
        else:
            self.handle.value = options[0]

    def chosen(self) -> int | None:
        """The index the shown value stands for (None for "(none)")."""
        return self._index_of.get(self.handle.value)


class QueryPanel:
    """Query box, history, Detect, the threshold slider and the parsed query."""

    def __init__(self, gui: viser.GuiApi, actions: ConsoleActions, snapshot: SessionSnapshot) -> None:
        self.query = gui.add_text("Query", "", hint="e.g. the red cube; several at once: red cube; blue ball")
        self.history: viser.GuiDropdownHandle[str] = gui.add_dropdown("History", [NO_ITEMS])
        self.detect_button = gui.add_button("Detect", icon=viser.Icon.SEARCH)
        self.threshold = gui.add_slider(
            "Threshold", 0.0, 1.0, 0.01, round(snapshot.threshold, 2),
            hint="calibrated score a detection must reach (applies at the next Detect)",
        )
        self.parse = gui.add_markdown("")
        self._drawn_threshold = snapshot.threshold

        self.detect_button.on_click(lambda _: actions.detect(self.query.value))

        def on_threshold(event: viser.GuiEvent) -> None:
            if _from_operator(event):
                actions.set_threshold(float(self.threshold.value))

        def on_history(event: viser.GuiEvent) -> None:
            if _from_operator(event) and self.history.value != NO_ITEMS:
                self.query.value = self.history.value

        self.threshold.on_update(on_threshold)
        self.history.on_update(on_history)

    def draw(self, snapshot: SessionSnapshot) -> None:
        history = list(snapshot.query_history)
        self.history.options = [NO_ITEMS, *history]
        self.history.value = NO_ITEMS
        if snapshot.threshold != self._drawn_threshold:  # set in another tab: show it here
            self._drawn_threshold = snapshot.threshold
            self.threshold.value = round(snapshot.threshold, 2)
        self.parse.content = describe_parse(snapshot)
        self.draw_busy(snapshot)

    def draw_busy(self, snapshot: SessionSnapshot) -> None:
        self.detect_button.disabled = snapshot.busy is not None


class StatusPanel:
    """The session's status line (a GUI-side failure is shown here too) and the pick's progress."""

    def __init__(self, gui: viser.GuiApi) -> None:
        self.status = gui.add_markdown("")
        self.progress = gui.add_progress_bar(0.0, visible=False)

    def draw(self, snapshot: SessionSnapshot) -> None:
        prefix = "**Error:** " if snapshot.status_is_error else "**Status:** "
        self.status.content = prefix + snapshot.status
        if snapshot.busy == "execute":
            self.progress.visible = True
            self.progress.value = progress_percent(snapshot)
        else:
            self.progress.visible = False

    def show_error(self, message: str) -> None:
        self.status.content = "**Error:** " + message


class CameraPanel:
    """The annotated camera image and the list of detections."""

    def __init__(self, gui: viser.GuiApi, actions: ConsoleActions) -> None:
        self.image = gui.add_image(np.zeros((480, 640, 3), np.uint8), label="Camera", format="jpeg")
        self.detections = _IndexedDropdown(gui, "Detection", allow_none=False)
        self._selected: int | None = None

        def on_choice(event: viser.GuiEvent) -> None:
            index = self.detections.chosen()
            if _from_operator(event) and index is not None and index != self._selected:
                actions.select_detection(index)

        self.detections.handle.on_update(on_choice)

    def draw(self, snapshot: SessionSnapshot, annotated: npt.NDArray[np.uint8]) -> None:
        self.image.image = annotated
        self._selected = snapshot.selected_detection_index
        labels = [f"#{i}: {d.query} score {d.score:.2f}" for i, d in enumerate(snapshot.detections)]
        self.detections.show(labels, self._selected if self._selected is not None else 0)


class GraspPanel:
    """The grasp list (each with its verdict and score) and the selected grasp's score parts."""

    def __init__(self, gui: viser.GuiApi, actions: ConsoleActions) -> None:
        self.grasps = _IndexedDropdown(gui, "Grasp", allow_none=True)
        self.details = gui.add_markdown("")
        self._selected: int | None = None

        def on_choice(event: viser.GuiEvent) -> None:
            index = self.grasps.chosen()
            if _from_operator(event) and index is not None and index != self._selected:
                actions.select_grasp(index)

        self.grasps.handle.on_update(on_choice)

    def draw(self, snapshot: SessionSnapshot) -> None:
        self._selected = snapshot.selected_grasp_index
        self.grasps.show([grasp_label(i, g) for i, g in enumerate(snapshot.grasps)], self._selected)
        self.draw_details(snapshot)

    def draw_details(self, snapshot: SessionSnapshot) -> None:
        self.details.content = grasp_details(snapshot.selected_grasp) if snapshot.grasps else ""


class ExecutePanel:
    """Execute and Stop."""

    def __init__(self, gui: viser.GuiApi, actions: ConsoleActions) -> None:
        self.execute_button = gui.add_button("Execute", color="green", icon=viser.Icon.PLAYER_PLAY)
        self.stop_button = gui.add_button("Stop", color="red", icon=viser.Icon.PLAYER_STOP)
        self.execute_button.on_click(lambda _: actions.execute())
        self.stop_button.on_click(lambda _: actions.stop())

    def draw(self, snapshot: SessionSnapshot) -> None:
        self.execute_button.disabled = snapshot.busy is not None


class ScenePanel:
    """Seed, New scene, Random scene, Reset."""

    def __init__(self, gui: viser.GuiApi, actions: ConsoleActions, snapshot: SessionSnapshot) -> None:
        with gui.add_folder("Scene", expand_by_default=False):
            self.seed = gui.add_number("Seed", snapshot.seed, min=0, step=1)
            self.new_button = gui.add_button("New scene")
            self.random_button = gui.add_button("Random scene")
            self.reset_button = gui.add_button("Reset scene")
            self.note = gui.add_markdown("")
        self._drawn_seed = snapshot.seed
        self.new_button.on_click(lambda _: actions.new_scene(int(self.seed.value)))
        self.random_button.on_click(lambda _: actions.new_scene(None))
        self.reset_button.on_click(lambda _: actions.reset())

    def draw(self, snapshot: SessionSnapshot) -> None:
        if snapshot.seed != self._drawn_seed:  # a random scene, or one built from another tab
            self._drawn_seed = snapshot.seed
            self.seed.value = snapshot.seed

    def show_note(self, text: str) -> None:
        """A remark about the scene view (e.g. why the robot is not drawn)."""
        self.note.content = text


class EpisodesPanel:
    """The last outcomes."""

    def __init__(self, gui: viser.GuiApi) -> None:
        with gui.add_folder("Episodes", expand_by_default=False):
            self.table = gui.add_markdown("No episodes yet.")

    def draw(self, snapshot: SessionSnapshot) -> None:
        self.table.content = episodes_table(snapshot.episodes)
