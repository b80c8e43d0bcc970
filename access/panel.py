"""One client's own Control panel: its role in words, and the buttons to take, ask for, release, hand
over or keep control.

The panel lives in the client's own GUI scope, so only that client sees it (an observer is never sent
the holder's Hand over button, so it cannot press it). A click only reports the action to the gate
(``on_action``); the gate applies the rule and redraws every panel from :class:`ControlState`.
"""

from __future__ import annotations

from collections.abc import Callable

import viser

from access.control import ControlAction, ControlState


class ClientPanel:
    """The Control panel of ``client`` (build it inside the gate's Control folder)."""

    def __init__(self, client: viser.ClientHandle, on_action: Callable[[int, ControlAction], None]) -> None:
        self.client = client
        gui = client.gui
        self.role = gui.add_markdown("")
        self.take = gui.add_button("Take control", icon=viser.Icon.HAND_GRAB)
        self.request = gui.add_button("Request control", icon=viser.Icon.HAND_FINGER)
        self.release = gui.add_button("Release control", icon=viser.Icon.HAND_OFF)
        self.hand_over = gui.add_button("Hand over control", color="green")
        self.keep = gui.add_button("Keep control")
        cid = client.client_id
        self.take.on_click(lambda _: on_action(cid, "take"))
        self.request.on_click(lambda _: on_action(cid, "request"))
        self.release.on_click(lambda _: on_action(cid, "release"))
        self.hand_over.on_click(lambda _: on_action(cid, "hand over"))
        self.keep.on_click(lambda _: on_action(cid, "keep"))

    def draw(self, control: ControlState) -> None:
        cid = self.client.client_id
        holder, requests = control.holder, control.requests
        is_holder = holder == cid
        if is_holder:
            text = "**You are the operator**: your commands drive the arm."
            if requests:
                text += f" {control.label(requests[0])} asks for control."
        elif holder is None:
            text = "**Observing.** Nobody holds control: take it to drive the arm."
        elif cid in requests:
            text = f"**Observing.** You asked {control.label(holder)} for control; waiting for an answer."
        else:
            text = f"**Observing**: {control.label(holder)} drives the arm. Stop works for everyone."
        self.role.content = text
        self.take.visible = holder is None
        self.request.visible = holder is not None and not is_holder and cid not in requests
        self.release.visible = is_holder
        self.hand_over.visible = is_holder and bool(requests)
        self.keep.visible = is_holder and bool(requests)
        if is_holder and requests:
            self.hand_over.label = f"Hand over to {control.label(requests[0])}"
