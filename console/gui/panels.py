"""The console's GUI panels: thin views over a :class:`console.snapshot.SessionSnapshot`.

Each panel builds its viser controls once, forwards the operator's input to :class:`ConsoleActions`
(which runs the command off the GUI thread), and redraws itself from a snapshot in ``draw``. Panels
hold no session state of their own beyond what they drew last; they never see the session.

Dropdown choices map to indices through the mapping each draw builds: a label is never parsed back.
Updates the server makes itself (a draw) arrive with ``event.client`` None and are not operator input.
A draw sends only what differs from what the panel drew last (each update is a websocket message
to every tab).
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np
import numpy.typing as npt
import viser
from viser import _messages as vm

from console.snapshot import EpisodeRecord, MotionPreview, SessionSnapshot
from core.grasp import PICK_PHASES, GraspCandidate
from core.palette import colour_for_object

NO_ITEMS: str = "(none)"
EPISODES_SHOWN = 10
CAMERA_PANEL_WIDTH_PX = 600
"""The camera panel, docked on the left: the image is shown at about this width (the frame is 640)."""
MAIN_PANEL_WIDTH_PX = 380
HALF_RESOLUTION_QUERY = "fixedDpr=0.5"
"""viser's page setting (a URL parameter) that draws the 3D view at half the screen's resolution."""
RESOLUTION_LINKS = (
    f"3D view: [full resolution](./) · [half resolution](./?{HALF_RESOLUTION_QUERY}) "
    "(a quarter of the pixels: quicker in a browser without a GPU)"
)
"""Links that reload the page at either resolution (the session goes on; a token is kept by its cookie)."""
CLOUD_COLOUR_LABELS = {"rgb": "Camera colours", "segments": "Object colours"}
PICK_SPEEDS: dict[str, float | None] = {
    "real time": 1.0, "x2": 2.0, "x4": 4.0, "x8": 8.0, "as fast as possible": None,
}
"""The pick speeds the Execute panel offers (sim seconds per wall second)."""


class ConsoleActions(Protocol):
    """What the panels can ask for; each call returns at once (the work runs on a worker)."""

    def detect(self, query: str) -> None: ...

    def set_threshold(self, value: float) -> None: ...

    def select_detection(self, index: int) -> None: ...

    def select_grasp(self, index: int) -> None: ...

    def execute(self) -> None: ...

    def declutter(self) -> None: ...

    def stop(self) -> None: ...

    def new_scene(self, seed: int | None) -> None: ...

    def reset(self) -> None: ...

    def set_pick_speed(self, speed: float | None) -> None: ...

    # The motion preview: where in the planned motion the ghost arm is shown (the GUI's own).
    def scrub_motion(self, time_s: float) -> None: ...

    def play_motion(self) -> None: ...

    # View settings: they change what the GUI shows, never the session.
    def set_cloud_colours(self, mode: str) -> None: ...

    def set_show_refused(self, show: bool) -> None: ...

    def set_arm_silhouette(self, show: bool) -> None: ...

    def look_through_camera(self, client: viser.ClientHandle | None) -> None: ...

    def look_at_table(self, client: viser.ClientHandle | None) -> None: ...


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


def detection_label(snapshot: SessionSnapshot, index: int) -> str:
    detection = snapshot.detections[index]
    return f"#{index}: {detection.query} score {detection.score:.2f} (object {snapshot.object_id(detection)})"


def progress_percent(snapshot: SessionSnapshot) -> float:
    """How far the running pick is, by phase (the middle of the phase it is in)."""
    if snapshot.phase is None:
        return 0.0
    return 100.0 * (PICK_PHASES.index(snapshot.phase) + 0.5) / len(PICK_PHASES)


def episodes_table(episodes: tuple[EpisodeRecord, ...], recording: Path | None = None) -> str:
    """The last episodes, newest first, each with the recording step where a replay finds it."""
    if not episodes:
        return "No episodes yet."
    rows = ["| # | query | object | outcome | step |", "|---|---|---|---|---|"]
    for ep in reversed(episodes[-EPISODES_SHOWN:]):
        outcome = "success" if ep.outcome.success else f"**FAILED** ({ep.outcome.failed_phase})"
        obj = "" if ep.object_id is None else _swatch(ep.object_id) + f" {ep.object_id}"
        step = "" if ep.recording_step is None else str(ep.recording_step)
        rows.append(f"| {ep.episode} | {ep.query} | {obj} | {outcome} | {step} |")
    if recording is not None:
        rows.append("")
        rows.append(
            f"Replay: `pick-console replay {recording}`; put the **step** timeline at an episode's step "
            "(play it on **sim_time** to watch the pick). Failed picks are listed under `session/failures`."
        )
    return "\n".join(rows)


def _swatch(object_id: int) -> str:
    r, g, b = colour_for_object(object_id)
    return f'<span style="color: rgb({r}, {g}, {b})">&#9632;</span>'


class _IndexedDropdown:
    """A dropdown whose options stand for indices (with a "(none)" entry when ``allow_none``)."""

    def __init__(self, gui: viser.GuiApi, label: str, allow_none: bool) -> None:
        self.handle: viser.GuiDropdownHandle[str] = gui.add_dropdown(label, [NO_ITEMS])
        self._allow_none = allow_none
        self._index_of: dict[str, int] = {}

    def show(self, labels: list[str], selected: int | None) -> None:
        options = ([NO_ITEMS] if self._allow_none or not labels else []) + labels
        self._index_of = {label: index for index, label in enumerate(labels)}
        if tuple(self.handle.options) != tuple(options):
            self.handle.options = options
        value = labels[selected] if selected is not None and 0 <= selected < len(labels) else options[0]
        if self.handle.value != value:
            self.handle.value = value

    def chosen(self) -> int | None:
        """The index the shown value stands for (None for "(none)")."""
        return self._index_of.get(self.handle.value)


def keep_form_dirty(gui: viser.GuiApi, form: viser.GuiFormHandle) -> None:
    """Mark ``form`` as holding unsubmitted changes in every page, from now on and again after each
    submit, so that no page ever sends the form's "dirty" notice.

    Why: viser's page sends every GUI message through one throttled slot (one message per 50 ms; a
    message queued while the slot waits replaces the one waiting), and a form sends its "dirty"
    notice right after the first change since the last submit. Text typed within 50 ms of another
    message (a click on Detect, say) waits in the slot, and the notice that follows replaces it: the
    box shows the text, the server never gets it, and Detect answers that the query is empty. A
    page whose form is already marked dirty sends no notice. The mark is a broadcast the server keeps
    for pages that connect later; a submit clears it in every page (viser broadcasts the submit), so
    it is set again after viser's own submit handler has run.
    """
    interface = gui._websock_interface
    uuid = form._impl.uuid
    interface.queue_message(vm.GuiFormDirtyMessage(uuid))

    def mark_again(client_id: int, message: vm.GuiFormSubmitMessage) -> None:
        del client_id
        if message.uuid == uuid:
            interface.queue_message(vm.GuiFormDirtyMessage(uuid))

    interface.register_handler(vm.GuiFormSubmitMessage, mark_again)  # runs after viser's, registered first


class QueryPanel:
    """Query box, history, Detect, the threshold slider and the parsed query."""

    def __init__(self, gui: viser.GuiApi, actions: ConsoleActions, snapshot: SessionSnapshot) -> None:
        # In a form, so that Enter in the query box detects (the form is submitted).
        with gui.add_form(None) as self.form:
            self.query = gui.add_text(
                "Query", "", hint="e.g. the red cube; several at once: red cube; blue ball. Enter detects."
            )
        keep_form_dirty(gui, self.form)
        self.history: viser.GuiDropdownHandle[str] = gui.add_dropdown("History", [NO_ITEMS])
        self.detect_button = gui.add_button("Detect", icon=viser.Icon.SEARCH)
        self.threshold = gui.add_slider(
            "Threshold", 0.0, 1.0, 0.01, round(snapshot.threshold, 2),
            hint="calibrated score a detection must reach (applies at the next Detect)",
        )
        self.parse = gui.add_markdown("")
        self._drawn_threshold = snapshot.threshold

        self.detect_button.on_click(lambda _: actions.detect(self.query.value))
        self.form.on_submit(lambda _: actions.detect(self.query.value))
        self._drawn_history: tuple[str, ...] = ()
        self._drawn_parse = ""

        def on_threshold(event: viser.GuiEvent) -> None:
            if _from_operator(event):
                actions.set_threshold(float(self.threshold.value))

        def on_history(event: viser.GuiEvent) -> None:
            if _from_operator(event) and self.history.value != NO_ITEMS:
                self.query.value = self.history.value

        self.threshold.on_update(on_threshold)
        self.history.on_update(on_history)

    def draw(self, snapshot: SessionSnapshot) -> None:
        if snapshot.query_history != self._drawn_history:
            self._drawn_history = snapshot.query_history
            self.history.options = [NO_ITEMS, *snapshot.query_history]
            self.history.value = NO_ITEMS
        if snapshot.threshold != self._drawn_threshold:  # set in another tab: show it here
            self._drawn_threshold = snapshot.threshold
            self.threshold.value = round(snapshot.threshold, 2)
        parse = describe_parse(snapshot)
        if parse != self._drawn_parse:
            self._drawn_parse = parse
            self.parse.content = parse
        self.draw_busy(snapshot)

    def draw_busy(self, snapshot: SessionSnapshot) -> None:
        disabled = snapshot.busy is not None
        if self.detect_button.disabled != disabled:
            self.detect_button.disabled = disabled


class StatusPanel:
    """The session's status line (a GUI-side failure is shown here too) and the pick's progress."""

    def __init__(self, gui: viser.GuiApi) -> None:
        self.status = gui.add_markdown("")
        self.progress = gui.add_progress_bar(0.0, visible=False)

    def draw(self, snapshot: SessionSnapshot, progress: float | None = None) -> None:
        """progress: percent done of the running pick (default: by phase)."""
        prefix = "**Error:** " if snapshot.status_is_error else "**Status:** "
        content = prefix + snapshot.status
        if self.status.content != content:
            self.status.content = content
        if snapshot.busy == "execute":
            value = round(progress_percent(snapshot) if progress is None else progress, 1)
            if self.progress.value != value:
                self.progress.value = value
            if not self.progress.visible:
                self.progress.visible = True
        elif self.progress.visible:
            self.progress.visible = False

    def show_error(self, message: str) -> None:
        self.status.content = "**Error:** " + message


class CameraPanel:
    """The annotated camera image, large, in a panel of its own docked on the left of the 3D view
    (live during a pick), and the list of detections (in the main panel)."""

    def __init__(self, gui: viser.GuiApi, actions: ConsoleActions) -> None:
        self.panel = gui.add_panel()
        self.tab = self.panel.add_tab("Camera", viser.Icon.CAMERA)
        """The camera panel's tab: more may be placed under the image (``with camera_panel.tab:``)."""
        with self.tab:
            self.image = gui.add_image(np.zeros((480, 640, 3), np.uint8), label=None, format="jpeg", jpeg_quality=80)
            self.caption = gui.add_markdown("")
        self.panel.dock_left()
        self.panel.set_width(CAMERA_PANEL_WIDTH_PX)
        self.detections = _IndexedDropdown(gui, "Detection", allow_none=False)
        self._selected: int | None = None
        self._caption = ""

        def on_choice(event: viser.GuiEvent) -> None:
            index = self.detections.chosen()
            if _from_operator(event) and index is not None and index != self._selected:
                actions.select_detection(index)

        self.detections.handle.on_update(on_choice)

    def draw(self, snapshot: SessionSnapshot, annotated: npt.NDArray[np.uint8] | None) -> None:
        """annotated: the new camera image, or None when it has not changed."""
        if annotated is not None:
            self.image.image = annotated
        caption = camera_caption(snapshot)
        if caption != self._caption:
            self._caption = caption
            self.caption.content = caption
        self.draw_list(snapshot)

    def draw_list(self, snapshot: SessionSnapshot) -> None:
        self._selected = snapshot.selected_detection_index
        labels = [detection_label(snapshot, i) for i in range(len(snapshot.detections))]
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
        details = grasp_details(snapshot.selected_grasp) if snapshot.grasps else ""
        if details and snapshot.selected_detection is not None:  # whose grasps: in the object's colour
            oid = snapshot.object_id(snapshot.selected_detection)
            details = f"{_swatch(oid)} object {oid}: {details}"
        if self.details.content != details:
            self.details.content = details


class ExecutePanel:
    """Execute, Clear the table, Stop, and how fast a pick runs (so it can be watched, live)."""

    def __init__(self, gui: viser.GuiApi, actions: ConsoleActions) -> None:
        self.execute_button = gui.add_button("Execute", color="green", icon=viser.Icon.PLAYER_PLAY)
        self.declutter_button = gui.add_button(
            "Clear the table", icon=viser.Icon.STACK_POP,
            hint="pick every object (or every match of the query) into the tray, one after another; Stop ends it",
        )
        self.stop_button = gui.add_button("Stop", color="red", icon=viser.Icon.PLAYER_STOP)
        self.speed: viser.GuiDropdownHandle[str] = gui.add_dropdown(
            "Pick speed", list(PICK_SPEEDS), initial_value="as fast as possible",
            hint="how fast the arm runs, against real time (the outcome is the same)",
        )
        self._drawn_speed: float | None = None
        self.execute_button.on_click(lambda _: actions.execute())
        self.declutter_button.on_click(lambda _: actions.declutter())
        self.stop_button.on_click(lambda _: actions.stop())

        def on_speed(event: viser.GuiEvent) -> None:
            if _from_operator(event) and self.speed.value in PICK_SPEEDS:
                actions.set_pick_speed(PICK_SPEEDS[self.speed.value])

        self.speed.on_update(on_speed)

    def draw(self, snapshot: SessionSnapshot) -> None:
        disabled = snapshot.busy is not None
        for button in (self.execute_button, self.declutter_button):
            if button.disabled != disabled:
                button.disabled = disabled
        label = speed_label(snapshot.pick_speed)
        if self.speed.value != label:
            self.speed.value = label


MOTION_TIME_STEP_S = 0.05
"""The Motion panel's slider moves in steps of this many seconds of the planned motion."""


def motion_text(snapshot: SessionSnapshot) -> str:
    """What the Motion panel says: the verdict, or that a motion is being planned."""
    preview = snapshot.motion
    if preview is None:
        return "Planning the motion and checking it in the twin..." if snapshot.motion_planning else ""
    mark = "**Clear**" if preview.ok else "**Refused**"
    text = f"{mark}: {preview.verdict}"
    if preview.has_samples:
        text += f" ({len(preview.joint_names)} joints, {preview.duration_s:.1f} s; the ghost arm shows it)"
    return text


def motion_caption(preview: MotionPreview, time_s: float) -> str:
    """Where the ghost is: the phase of the planned motion at ``time_s``, and the gripper."""
    if not preview.has_samples:
        return ""
    gripper = "holding" if preview.closed_at(time_s) else "open"
    return f"t = {time_s:.2f} s of {preview.duration_s:.1f} s: {preview.phase_at(time_s)}, gripper {gripper}"


class MotionPanel:
    """The selected grasp's planned motion: its verdict, a slider through its time (the ghost arm
    follows) and Play (once through, at real time). Hidden while there is no preview."""

    def __init__(self, gui: viser.GuiApi, actions: ConsoleActions) -> None:
        self.folder = gui.add_folder("Motion", expand_by_default=True, visible=False)
        with self.folder:
            self.verdict = gui.add_markdown("")
            self.time = gui.add_slider(
                "Motion time", 0.0, 1.0, MOTION_TIME_STEP_S, 0.0,
                hint="scrub through the planned motion: the ghost arm shows where the arm will be",
            )
            self.play_button = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY,
                                              hint="play the planned motion once with the ghost arm")
            self.caption = gui.add_markdown("")

        def on_time(event: viser.GuiEvent) -> None:
            if _from_operator(event):
                actions.scrub_motion(float(self.time.value))

        self.time.on_update(on_time)
        self.play_button.on_click(lambda _: actions.play_motion())

    def draw(self, snapshot: SessionSnapshot, time_s: float, playing: bool) -> None:
        """The verdict and the slider at ``time_s`` of the snapshot's preview (hidden with none)."""
        preview = snapshot.motion
        visible = preview is not None or snapshot.motion_planning
        if self.folder.visible != visible:
            self.folder.visible = visible
        text = motion_text(snapshot)
        if self.verdict.content != text:
            self.verdict.content = text
        scrubbable = preview is not None and preview.has_samples and snapshot.busy is None
        duration = max(preview.duration_s, MOTION_TIME_STEP_S) if preview is not None and preview.has_samples else 1.0
        if self.time.max != round(duration, 2):
            self.time.max = round(duration, 2)
        value = round(min(max(time_s, 0.0), duration), 2)
        if self.time.value != value:
            self.time.value = value
        if self.time.disabled == scrubbable:
            self.time.disabled = not scrubbable
        play_disabled = not scrubbable or playing
        if self.play_button.disabled != play_disabled:
            self.play_button.disabled = play_disabled
        caption = motion_caption(preview, time_s) if preview is not None else ""
        if self.caption.content != caption:
            self.caption.content = caption


def speed_label(speed: float | None) -> str:
    """The Pick speed choice that shows ``speed`` (the nearest one offered)."""
    if speed is None:
        return "as fast as possible"
    offered = [(abs(v - speed), k) for k, v in PICK_SPEEDS.items() if v is not None]
    return min(offered)[1]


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
    """The last outcomes, each with the recording step a replay finds it at."""

    def __init__(self, gui: viser.GuiApi, *, expand: bool = False) -> None:
        with gui.add_folder("Episodes", expand_by_default=expand):
            self.table = gui.add_markdown("No episodes yet.")

    def draw(self, snapshot: SessionSnapshot) -> None:
        table = episodes_table(snapshot.episodes, snapshot.recording)
        if self.table.content != table:
            self.table.content = table


def camera_caption(snapshot: SessionSnapshot) -> str:
    """The line under the camera image: live or not, and how to select."""
    camera = snapshot.camera
    if camera is None:
        return "No camera frame yet."
    if camera.live:
        return f"**Live** (sim time {camera.sim_time_s:.1f} s): the arm at work."
    silhouette = "" if snapshot.arm_silhouette is None else " " + snapshot.arm_silhouette.describe()
    return _still_caption(snapshot) + silhouette


def _still_caption(snapshot: SessionSnapshot) -> str:
    if snapshot.detections:
        return "Tinted: the detections, in each object's colour. Click an object on the image in 3D (or its box) to select it."
    return "The camera's last frame. Type what to pick and press Enter."


class ViewPanel:
    """How the 3D view is drawn: cloud colours, refused grasps, the viewpoint; and the calibration
    check: the arm's silhouette over the camera image, and the camera pose the session works with."""

    def __init__(self, gui: viser.GuiApi, actions: ConsoleActions) -> None:
        with gui.add_folder("View", expand_by_default=True):
            self.colours: viser.GuiDropdownHandle[str] = gui.add_dropdown(
                "Cloud", list(CLOUD_COLOUR_LABELS.values()), initial_value=CLOUD_COLOUR_LABELS["rgb"],
                hint="the scene cloud in the camera's colours, or each object in its colour (key C)",
            )
            self.refused = gui.add_checkbox(
                "Refused grasps", False, hint="also draw the refused grasp candidates, in red (key G)"
            )
            self.silhouette = gui.add_checkbox(
                "Arm silhouette", False,
                hint="draw the arm's model over the camera image at its joints: off the arm means a wrong camera pose (key O)",
            )
            self.calibration = gui.add_markdown("")
            self.camera_button = gui.add_button("Look through the camera", icon=viser.Icon.CAMERA)
            self.home_button = gui.add_button("Look at the table", icon=viser.Icon.HOME)
            self.resolution = gui.add_markdown(RESOLUTION_LINKS)
        mode_of = {label: mode for mode, label in CLOUD_COLOUR_LABELS.items()}

        def on_colours(event: viser.GuiEvent) -> None:
            if _from_operator(event):
                actions.set_cloud_colours(mode_of[self.colours.value])

        def on_refused(event: viser.GuiEvent) -> None:
            if _from_operator(event):
                actions.set_show_refused(bool(self.refused.value))

        def on_silhouette(event: viser.GuiEvent) -> None:
            if _from_operator(event):
                actions.set_arm_silhouette(bool(self.silhouette.value))

        self.colours.on_update(on_colours)
        self.refused.on_update(on_refused)
        self.silhouette.on_update(on_silhouette)
        self.camera_button.on_click(lambda event: actions.look_through_camera(event.client))
        self.home_button.on_click(lambda event: actions.look_at_table(event.client))

    def draw(self, cloud_colours: str, show_refused: bool, snapshot: SessionSnapshot | None = None) -> None:
        """The GUI's own settings, and (with a snapshot) the session's calibration check."""
        label = CLOUD_COLOUR_LABELS.get(cloud_colours, CLOUD_COLOUR_LABELS["rgb"])
        if self.colours.value != label:
            self.colours.value = label
        if self.refused.value != show_refused:
            self.refused.value = show_refused
        if snapshot is None:
            return
        if self.silhouette.value != snapshot.show_arm_silhouette:  # set in another tab, or refused
            self.silhouette.value = snapshot.show_arm_silhouette
        line = calibration_text(snapshot)
        if self.calibration.content != line:
            self.calibration.content = line


def calibration_text(snapshot: SessionSnapshot) -> str:
    """The View panel's calibration line: the camera pose the session works with."""
    return f"Calibration: {snapshot.calibration}"
