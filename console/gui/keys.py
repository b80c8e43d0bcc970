"""Keyboard shortcuts and the short help panel.

viser 1.1.1 has no raw key events; it offers *commands* with hotkeys (``gui.add_command``: a letter,
a digit or one of enter / escape / space / arrows..., listed in the command palette, Ctrl+K). The
client registers them with Mantine's ``useHotkeys``, which ignores keys typed into an input, a
textarea or a select: so these keys act whenever the focus is not in a text box, and typing a query
never triggers them. viser's own camera keys (W A S D Q E and the arrows move the 3D view) are left
alone, so Execute is X. Enter in the query box is not a hotkey: the box sits in a form, and the
browser submits the form on Enter (see ``panels.QueryPanel``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, cast

import viser

if TYPE_CHECKING:
    from viser._messages import HotkeyKey

from console.gui.panels import ConsoleActions


class ShortcutActions(ConsoleActions, Protocol):
    """The panels' actions plus what only a key does."""

    def toggle_help(self) -> None: ...

    def toggle_cloud_colours(self) -> None: ...

    def toggle_refused(self) -> None: ...

    def toggle_arm_silhouette(self) -> None: ...

    def toggle_viewpoint(self, client: viser.ClientHandle | None) -> None: ...


@dataclass(frozen=True)
class Shortcut:
    key: str
    """A viser hotkey: an upper-case letter, a digit, or a key name such as "escape"."""
    label: str
    description: str
    run: Callable[[ShortcutActions, viser.CommandEvent], None]


SHORTCUTS: tuple[Shortcut, ...] = (
    Shortcut("X", "Execute", "execute the selected grasp", lambda a, _: a.execute()),
    Shortcut("escape", "Stop", "stop the arm at the next control step", lambda a, _: a.stop()),
    Shortcut("C", "Cloud colours", "cloud in camera colours / object colours", lambda a, _: a.toggle_cloud_colours()),
    Shortcut("G", "Refused grasps", "show / hide the refused grasps", lambda a, _: a.toggle_refused()),
    Shortcut("O", "Arm silhouette", "show / hide the arm's model over the camera image (a calibration check)",
             lambda a, _: a.toggle_arm_silhouette()),
    Shortcut("V", "Viewpoint", "look through the camera / at the table", lambda a, e: a.toggle_viewpoint(e.client)),
    Shortcut("H", "Help", "show / hide this help", lambda a, _: a.toggle_help()),
)


def _key_name(key: str) -> str:
    return {"escape": "Esc", "enter": "Enter", "space": "Space"}.get(key, key)


def help_markdown() -> str:
    """The short help: the keys, and how to select."""
    keys = " · ".join(f"**{_key_name(s.key)}** {s.description}" for s in SHORTCUTS)
    return (
        f"**Keys** (when not typing): **Enter** in Query: detect · {keys} · **Ctrl+K** every command "
        "(W A S D Q E and the arrows move the 3D view). Click an object on the camera image in 3D, or its "
        "box, to select it; drag the gizmo to adjust a grasp."
    )


class Shortcuts:
    """The commands (with hotkeys) for every browser tab; each runs an action on the GUI's side."""

    def __init__(self, gui: viser.GuiApi, actions: ShortcutActions) -> None:
        self.commands: dict[str, viser.CommandHandle] = {}
        for shortcut in SHORTCUTS:
            handle = gui.add_command(
                shortcut.label, description=shortcut.description, hotkey=cast("HotkeyKey", shortcut.key)
            )
            handle.on_trigger(lambda event, s=shortcut: s.run(actions, event))
            self.commands[shortcut.key] = handle


class HelpPanel:
    """The short help, at the top of the controls; H hides and shows it."""

    def __init__(self, gui: viser.GuiApi) -> None:
        self.text = gui.add_markdown(help_markdown())
        self.shown = True

    def toggle(self) -> bool:
        self.shown = not self.shown
        self.text.visible = self.shown
        return self.shown
