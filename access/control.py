"""Who may drive the arm: one operator holds control, every other client observes.

The rule, pure and thread-safe (no viser, no clock): the first client to arrive while nobody holds
control takes it; any other client is an observer who sees everything and may ask for control.
Control passes only when the holder releases it (to the first client that asked, if any), confirms a
handover, or disconnects (then to the first that asked, else nobody: any client may then take it).
Why: an arm must never change hands without the holder knowing, and a holder who leaves must not
leave it held. :class:`access.gate.AccessGate` enforces this rule on a viser server.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Literal

Role = Literal["operator", "observer"]
ChangeKind = Literal["joined", "left", "took", "requested", "released", "handed over", "kept"]
ControlAction = Literal["take", "request", "release", "hand over", "keep"]
"""What a client's Control panel asks for (:meth:`ControlState.act`)."""


class AccessDenied(Exception):
    """A control request that the rule refuses; the message says why."""


@dataclass(frozen=True)
class ControlChange:
    """One change of who holds control. text: what to record and show."""

    kind: ChangeKind
    client: int
    holder: int | None
    previous: int | None
    text: str


class ControlState:
    """Who holds control among the connected clients (see the module docstring)."""

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._labels: dict[int, str] = {}
        self._holder: int | None = None
        self._requests: list[int] = []

    # -- reading
    @property
    def holder(self) -> int | None:
        return self._holder

    @property
    def requests(self) -> tuple[int, ...]:
        with self._lock:
            return tuple(self._requests)

    @property
    def clients(self) -> tuple[int, ...]:
        with self._lock:
            return tuple(self._labels)

    def role(self, client: int) -> Role:
        return "operator" if client == self._holder else "observer"

    def label(self, client: int | None) -> str:
        if client is None:
            return "nobody"
        with self._lock:
            return self._labels.get(client, f"client {client}")

    def actor(self, client: int) -> str:
        """How a recorded action names its client: "client 3 from 10.0.0.5, operator"."""
        return f"{self.label(client)}, {self.role(client)}"

    def connected(self, client: int) -> bool:
        return client in self._labels

    # -- changes
    def join(self, client: int, label: str | None = None) -> list[ControlChange]:
        with self._lock:
            self._labels[client] = label or f"client {client}"
            changes = [ControlChange("joined", client, self._holder, self._holder, f"{self.label(client)} connected")]
            if self._holder is None:
                changes.append(self._give(client, "took", f"{self.label(client)} took control (nobody held it)"))
            return changes

    def leave(self, client: int) -> list[ControlChange]:
        with self._lock:
            if client not in self._labels:
                return []
            label = self.label(client)
            if client in self._requests:
                self._requests.remove(client)
            changes = [ControlChange("left", client, self._holder, self._holder, f"{label} disconnected")]
            if self._holder == client:
                self._holder = None
                if self._requests:
                    nxt = self._requests.pop(0)
                    changes.append(
                        self._give(nxt, "handed over", f"control passed from {label} (disconnected) to {self.label(nxt)}")
                    )
                else:
                    changes.append(ControlChange("released", client, None, client, f"control is free ({label} left)"))
            del self._labels[client]
            return changes

    def take(self, client: int) -> ControlChange:
        """Take control when nobody holds it."""
        with self._lock:
            self._require(client)
            if self._holder == client:
                raise AccessDenied("You already hold control.")
            if self._holder is not None:
                raise AccessDenied(f"{self.label(self._holder)} holds control: ask for it instead.")
            return self._give(client, "took", f"{self.label(client)} took control")

    def request(self, client: int) -> ControlChange:
        """Ask the holder for control (takes it at once when nobody holds it)."""
        with self._lock:
            self._require(client)
            if self._holder is None:
                return self.take(client)
            if self._holder == client:
                raise AccessDenied("You already hold control.")
            if client in self._requests:
                raise AccessDenied("You have already asked; waiting for the operator to answer.")
            self._requests.append(client)
            return ControlChange(
                "requested", client, self._holder, self._holder,
                f"{self.label(client)} asked {self.label(self._holder)} for control",
            )

    def release(self, client: int) -> ControlChange:
        """The holder gives control up: to the first client that asked, else to nobody."""
        with self._lock:
            self._require_holder(client)
            label = self.label(client)
            self._holder = None
            if self._requests:
                nxt = self._requests.pop(0)
                return self._give(nxt, "handed over", f"{label} released control to {self.label(nxt)}")
            return ControlChange("released", client, None, client, f"{label} released control; it is free")

    def hand_over(self, client: int, to: int) -> ControlChange:
        """The holder confirms a request: ``to`` holds control from now on."""
        with self._lock:
            self._require_holder(client)
            if to not in self._requests:
                raise AccessDenied(f"{self.label(to)} has not asked for control.")
            self._requests.remove(to)
            return self._give(to, "handed over", f"{self.label(client)} handed control over to {self.label(to)}")

    def keep(self, client: int, requester: int) -> ControlChange:
        """The holder turns a request down."""
        with self._lock:
            self._require_holder(client)
            if requester not in self._requests:
                raise AccessDenied(f"{self.label(requester)} has not asked for control.")
            self._requests.remove(requester)
            return ControlChange(
                "kept", requester, client, client, f"{self.label(client)} kept control (asked by {self.label(requester)})"
            )

    def _give(self, client: int, kind: Literal["took", "handed over"], text: str) -> ControlChange:
        previous, self._holder = self._holder, client
        if client in self._requests:
            self._requests.remove(client)
        return ControlChange(kind, client, client, previous, text)

    def _require(self, client: int) -> None:
        if client not in self._labels:
            raise AccessDenied(f"client {client} is not connected.")

    def _require_holder(self, client: int) -> None:
        self._require(client)
        if self._holder != client:
            raise AccessDenied("Only the operator who holds control can do that.")

    def act(self, client: int, action: ControlAction) -> ControlChange:
        """Apply a click in ``client``'s Control panel ("hand over" / "keep" answer the first request)."""
        with self._lock:
            if action == "take":
                return self.take(client)
            if action == "request":
                return self.request(client)
            if action == "release":
                return self.release(client)
            requests = self._requests
            if not requests:
                raise AccessDenied("Nobody has asked for control.")
            if action == "hand over":
                return self.hand_over(client, requests[0])
            if action == "keep":
                return self.keep(client, requests[0])
            raise AccessDenied(f"unknown action {action!r}")
