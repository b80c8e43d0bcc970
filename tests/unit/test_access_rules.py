"""The access rules without a server: who holds control, the wrong-token delays, the value checks."""

from __future__ import annotations

import math

import pytest

from access import (
    AccessDenied,
    ControlState,
    SignInLimits,
    TokenBucket,
    WrongTokenDelays,
    acting_as,
    cookie_value,
    current_actor,
    gui_value_problem,
    pose_message_problem,
    with_actor,
)
from console.guards import rigid_transform_problem, text_problem


def test_first_comer_holds_control_and_others_observe() -> None:
    control = ControlState()
    changes = control.join(1, "client 1")
    assert [c.kind for c in changes] == ["joined", "took"] and control.holder == 1
    control.join(2)
    assert control.holder == 1 and control.role(2) == "observer" and control.role(1) == "operator"
    with pytest.raises(AccessDenied):
        control.take(2)  # held: ask instead
    with pytest.raises(AccessDenied):
        control.release(2)  # only the holder releases
    with pytest.raises(AccessDenied):
        control.hand_over(2, 2)


def test_control_passes_only_by_release_confirmation_or_disconnect() -> None:
    control = ControlState()
    for client in (1, 2, 3):
        control.join(client)
    control.request(2)
    control.request(3)
    assert control.holder == 1 and control.requests == (2, 3)
    with pytest.raises(AccessDenied):
        control.request(2)  # asked already
    control.keep(1, 2)  # the holder says no to 2
    assert control.holder == 1 and control.requests == (3,)
    change = control.hand_over(1, 3)
    assert change.kind == "handed over" and control.holder == 3 and control.requests == ()
    control.request(1)
    changes = control.leave(3)  # the holder goes away: the first who asked gets it
    assert control.holder == 1 and any(c.kind == "handed over" for c in changes)
    control.release(1)
    assert control.holder is None  # nobody asked: free
    control.take(2)
    assert control.holder == 2
    control.leave(2)
    assert control.holder is None and control.clients == (1,)


class _Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_wrong_tokens_are_slowed_by_a_doubling_delay_up_to_a_cap() -> None:
    limits = SignInLimits(first_delay_s=0.25, max_delay_s=5.0, forget_after_s=60.0)
    assert [limits.delay_s(n) for n in range(0, 8)] == [0.0, 0.25, 0.5, 1.0, 2.0, 4.0, 5.0, 5.0]
    assert limits.delay_s(10_000) == 5.0  # no overflow far into a flood
    clock = _Clock()
    delays = WrongTokenDelays(limits, clock=clock)
    seen = []
    for _ in range(4):
        attempt = delays.attempt("10.0.0.1")
        seen.append((attempt.streak, attempt.delay_s, attempt.admitted))
        delays.done()
        clock.now += 1.0
    assert seen == [(1, 0.25, True), (2, 0.5, True), (3, 1.0, True), (4, 2.0, True)]
    assert delays.attempt("10.0.0.2").delay_s == 0.25  # another address has its own streak
    delays.done()
    clock.now += 59.0  # quiet, but not for a whole minute yet
    assert delays.attempt("10.0.0.1").streak == 5
    delays.done()
    clock.now += 61.0  # a quiet minute: the streak is forgotten
    assert delays.streak("10.0.0.1") == 0
    assert delays.attempt("10.0.0.1").delay_s == 0.25
    delays.done()
    with pytest.raises(ValueError):
        SignInLimits(first_delay_s=2.0, max_delay_s=1.0)


def test_only_so_many_wrong_tokens_wait_at_once() -> None:
    delays = WrongTokenDelays(SignInLimits(max_waiting=2))
    first, second, third = (delays.attempt(f"10.0.0.{i}") for i in range(3))
    assert first.admitted and second.admitted and not third.admitted and third.delay_s == 0.0
    assert delays.waiting == 2
    delays.done()
    assert delays.attempt("10.0.0.9").admitted  # one answered: room for one more
    assert delays.waiting == 2


def test_a_flood_from_many_addresses_keeps_memory_bounded() -> None:
    clock = _Clock()
    delays = WrongTokenDelays(SignInLimits(max_addresses=100, max_waiting=10**6), clock=clock)
    for i in range(5000):
        delays.attempt(f"10.{i // 65536}.{i // 256 % 256}.{i % 256}")
        clock.now += 0.001
    assert delays.addresses <= 100
    assert delays.streak("10.0.19.135") == 1  # the latest are kept (i = 4999)
    assert delays.streak("10.0.0.0") == 0  # the quietest went first


def test_token_bucket() -> None:
    bucket = TokenBucket(rate=0.0, burst=3)
    assert [bucket.allow() for _ in range(5)] == [True, True, True, False, False]


def test_cookie_is_not_the_token() -> None:
    token = "t" * 32
    assert token not in cookie_value(token) and cookie_value(token) == cookie_value(token)
    assert cookie_value(token) != cookie_value("u" * 32)


class _Number:
    def __init__(self, value: float, low: float | None, high: float | None) -> None:
        self.value, self.min, self.max = value, low, high


class _Text:
    value = "red cube"


def test_gui_value_checks() -> None:
    slider = _Number(0.5, 0.0, 1.0)
    assert gui_value_problem(slider, {"value": 0.7}) is None
    for bad in (math.nan, math.inf, "0.5", None, [0.5], 2.0, True):
        assert gui_value_problem(slider, {"value": bad}) is not None, bad
    assert gui_value_problem(slider, {"value": 0.5, "label": "x"}) is not None
    assert gui_value_problem(slider, ["value"]) is not None
    seed = _Number(3, 0, None)
    assert gui_value_problem(seed, {"value": 4}) is None
    assert gui_value_problem(seed, {"value": 4.5}) is not None and gui_value_problem(seed, {"value": -1}) is not None
    assert gui_value_problem(_Text(), {"value": "x" * 5000}) is not None
    assert gui_value_problem(_Text(), {"value": 5}) is not None


def test_pose_checks() -> None:
    from viser import _messages as vm

    assert pose_message_problem(vm.TransformControlsUpdateMessage("g", (1.0, 0, 0, 0), (0.4, 0, 0.1))) is None
    assert pose_message_problem(vm.TransformControlsUpdateMessage("g", (0.0, 0, 0, 0), (0.4, 0, 0.1))) is not None
    assert pose_message_problem(vm.TransformControlsUpdateMessage("g", (1.0, 0, 0, 0), (1e6, 0, 0))) is not None
    assert rigid_transform_problem([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]) is None
    assert "mirror" in (rigid_transform_problem([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]]) or "")


def test_text_checks() -> None:
    assert text_problem("the red mug") is None and text_problem("tasse à café ☕") is None
    assert text_problem("multi\nline\ttext") is None
    for bad in ("a\x00b", "\u202eabc", "zero\u200bwidth", "\x1b[31m", 7):
        assert text_problem(bad) is not None, repr(bad)


def test_actor_scopes() -> None:
    assert current_actor() is None and with_actor("x") == "x"
    with acting_as("client 3, operator"):
        assert with_actor("execute") == "execute [client 3, operator]"
    assert current_actor() is None
