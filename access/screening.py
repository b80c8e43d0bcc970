"""Message screening: which browser messages are acceptable at all, before viser handles any of them.

viser's own handlers assert or raise on malformed values (a string where a number goes, a NaN, a
list of the wrong length), so every value is checked here first, against the control it is meant for
and the bounds in :mod:`access.limits`. Each check returns None when the message is fine, else a
sentence saying why not (the gate records it and tells the client). Who may send what (operator or
observer) is the gate's business, not this module's.
"""

from __future__ import annotations

import math
from types import MappingProxyType
from typing import Any

import viser
from viser import _messages as vm

from access.limits import MAX_NUMBER, MAX_POSE_DISTANCE_M, MAX_TEXT_CHARS

BLOCKED_MESSAGES: MappingProxyType[type, str] = MappingProxyType({
    vm.ShareUrlRequest: "sharing the console through a public tunnel is disabled",
    vm.ShareUrlDisconnect: "sharing the console through a public tunnel is disabled",
    vm.FileTransferStartUpload: "uploads are disabled",
    vm.FileTransferPart: "uploads are disabled",
    vm.GuiButtonHoldMessage: "held buttons are not used here",
    vm.SceneNodeDragMessage: "dragging scene nodes is not used here",
    vm.ScenePointerMessage: "scene pointer events are not used here",
})
"""Client messages viser would act on but this console never uses: refused, recorded, and the
client told."""

SILENT_MESSAGES: frozenset[type] = frozenset({vm.GuiFormDirtyMessage})
"""Client messages dropped without a word. A form's "dirty" notice only lights an indicator in the
other pages; it follows the first keystroke in a form, so answering it with a refusal would scold the
operator for typing, and passing it on would let any client make every page redraw."""

TRANSFORM_MESSAGES: tuple[type, ...] = (
    vm.TransformControlsUpdateMessage,
    vm.TransformControlsDragStartMessage,
    vm.TransformControlsDragEndMessage,
)
"""Gizmo messages: screened as poses, and rate-limited as poses."""


def _finite_numbers(values: object, length: int) -> bool:
    if not isinstance(values, (list, tuple)) or len(values) != length:
        return False
    return all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and abs(v) <= MAX_NUMBER
        for v in values
    )


def gui_value_problem(handle: Any, updates: object) -> str | None:
    """Why a GuiUpdateMessage from a browser may not be applied to ``handle`` (None: fine).

    A browser only ever sends ``{"value": ...}``; the value must have the control's type, be finite
    and within its bounds, and a dropdown's value must be one of its options.
    """
    if not isinstance(updates, dict) or set(updates) != {"value"}:
        keys = sorted(map(str, updates)) if isinstance(updates, dict) else type(updates).__name__
        return f"unexpected update of {keys}"
    value = updates["value"]
    if type(handle).__name__ == "GuiProgressBarHandle":  # an output that happens to hold a value
        return "a progress bar is not an input"
    if isinstance(handle, viser.GuiButtonHandle):
        return None if value is True or value is False else "a button press must be true or false"
    current = handle.value
    if isinstance(current, bool):
        return None if isinstance(value, bool) else "a checkbox takes true or false"
    if isinstance(current, str):
        if not isinstance(value, str):
            return "this control takes text"
        if len(value) > MAX_TEXT_CHARS:
            return f"text longer than {MAX_TEXT_CHARS} characters"
        if isinstance(handle, viser.GuiDropdownHandle) and value not in handle.options:
            return "not one of the dropdown's options"
        return None
    if isinstance(current, (int, float)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            return "this control takes a finite number"
        if abs(value) > MAX_NUMBER:
            return "number out of range"
        low, high = getattr(handle, "min", None), getattr(handle, "max", None)
        if (low is not None and value < low) or (high is not None and value > high):
            return f"number outside [{low}, {high}]"
        if isinstance(current, int) and float(value) != int(value):
            return "this control takes a whole number"
        return None
    if isinstance(current, tuple):
        return None if _finite_numbers(value, len(current)) else f"this control takes {len(current)} finite numbers"
    return f"{type(handle).__name__} does not take input here"


def pose_message_problem(message: Any) -> str | None:
    """Why a gizmo pose from a browser is not a pose (None: fine)."""
    if not isinstance(message, vm.TransformControlsUpdateMessage):
        return None
    if not _finite_numbers(message.wxyz, 4) or not _finite_numbers(message.position, 3):
        return "the gizmo pose is not finite"
    norm = math.sqrt(sum(float(v) ** 2 for v in message.wxyz))
    if not 0.5 <= norm <= 1.5:
        return f"the gizmo rotation is not a unit quaternion (norm {norm:.3g})"
    if math.sqrt(sum(float(v) ** 2 for v in message.position)) > MAX_POSE_DISTANCE_M:
        return f"the gizmo is more than {MAX_POSE_DISTANCE_M:g} m away"
    return None


def click_message_problem(message: Any) -> str | None:
    """Why a scene click from a browser is not a click (None: fine)."""
    if not _finite_numbers(message.ray_origin, 3) or not _finite_numbers(message.ray_direction, 3):
        return "the click ray is not finite"
    if sum(float(v) ** 2 for v in message.ray_direction) < 1e-12:
        return "the click ray has no direction"
    if message.instance_index is not None and (
        isinstance(message.instance_index, bool) or not isinstance(message.instance_index, int)
    ):
        return "bad instance index"
    return None


def form_message_problem(message: Any) -> str | None:
    """Why a form submit from a browser does not name a form (None: fine; an unknown form is
    ignored by viser, like a click on a control that is gone)."""
    uuid = getattr(message, "uuid", None)
    if not isinstance(uuid, str) or not uuid or len(uuid) > MAX_TEXT_CHARS:
        return "the form submit names no form"
    return None
