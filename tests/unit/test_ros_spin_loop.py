"""The commands' spin loop: a shutdown signal ends it cleanly wherever it lands in the loop, since
the SIGTERM handler raises KeyboardInterrupt in whatever the main thread is running at the time."""

from __future__ import annotations

import pytest

from ros.launch import _spin


class _Context:
    def __init__(self, interrupt_on_ok_call: int | None = None) -> None:
        self.ok_calls = 0
        self.interrupt_on_ok_call = interrupt_on_ok_call

    def ok(self) -> bool:
        self.ok_calls += 1
        if self.ok_calls == self.interrupt_on_ok_call:
            raise KeyboardInterrupt
        return True


class _Executor:
    def __init__(self, interrupt_on_spin: int | None = None, error: Exception | None = None) -> None:
        self.spins = 0
        self.interrupt_on_spin = interrupt_on_spin
        self.error = error

    def spin_once(self, timeout_sec: float) -> None:
        self.spins += 1
        if self.spins == self.interrupt_on_spin:
            raise KeyboardInterrupt
        if self.error is not None:
            raise self.error


def test_a_signal_between_spins_ends_the_loop() -> None:
    context, executor = _Context(interrupt_on_ok_call=3), _Executor()
    _spin(executor, context, duration_s=None)
    assert executor.spins == 2


def test_a_signal_in_the_stop_condition_ends_the_loop() -> None:
    calls = []

    def until() -> bool:
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return False

    executor = _Executor()
    _spin(executor, _Context(), duration_s=None, until=until)
    assert executor.spins == 1


def test_a_signal_in_a_spin_ends_the_loop() -> None:
    executor = _Executor(interrupt_on_spin=4)
    _spin(executor, _Context(), duration_s=None)
    assert executor.spins == 4


def test_an_error_that_is_not_a_shutdown_is_raised() -> None:
    with pytest.raises(RuntimeError, match="broken"):
        _spin(_Executor(error=RuntimeError("broken")), _Context(), duration_s=None)


def test_the_duration_ends_the_loop() -> None:
    executor = _Executor()
    _spin(executor, _Context(), duration_s=0.0)
    assert executor.spins == 0
