"""Limits: how much a client may send, how big a value from outside may be, how wrong tokens are slowed.

Input bounds (one definition each; the gate's screening and the session's input checks import them):
:data:`MAX_TEXT_CHARS`, :data:`MAX_NUMBER`, :data:`MAX_POSE_DISTANCE_M`, :data:`MAX_PIXEL`.

Message rates: :class:`GateLimits` (per client, per kind of message) enforced with :class:`TokenBucket`.

Sign-in (:class:`SignInLimits`, kept per address by :class:`WrongTokenDelays`). The rules, each with
its reason:

1. A valid token or cookie is checked before anything else and always served at once, whatever other
   clients did. Behind a reverse proxy every browser has the proxy's address, so any penalty that
   follows an address (or everyone) would let a stranger lock the operator out.
2. A wrong token is answered after a delay that doubles with each wrong token in a row from its
   address: :attr:`SignInLimits.first_delay_s`, twice that, ... up to :attr:`SignInLimits.max_delay_s`.
   A typo costs a fraction of a second; guessing costs seconds per try (and a 192-bit token is out of
   reach of guessing anyway: the delay keeps the noise and the work small).
3. An address's streak is forgotten after :attr:`SignInLimits.forget_after_s` without a wrong token
   from it, so a user who mistyped once starts fresh next time.
4. At most :attr:`SignInLimits.max_waiting` wrong attempts are held back at once; beyond that a wrong
   attempt is answered at once with 429 (only a wrong one: rule 1 still holds). Each held-back answer
   is a parked connection, so this bounds what a flood can hold.
5. At most :attr:`SignInLimits.max_addresses` streaks are remembered; past that the one quiet longest
   is dropped first. A flood from many addresses cannot grow memory without bound.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

MAX_TEXT_CHARS = 2000
"""The longest text a client may put in a control (a query is a few words)."""
MAX_NUMBER = 1e9
"""No number from a client is larger in magnitude than this (past it, float maths loses meaning)."""
MAX_POSE_DISTANCE_M = 10.0
"""A pose (a gizmo's, a grasp's) farther than this from the world origin is not a pose in the work cell."""
MAX_PIXEL = 1e5
"""A pixel coordinate from outside is within this many pixels of the image (no camera is wider)."""


class TokenBucket:
    """``rate`` events per second with bursts up to ``burst``."""

    def __init__(self, rate: float, burst: float) -> None:
        self.rate, self.burst = float(rate), float(burst)
        self._tokens, self._stamp = float(burst), time.monotonic()

    def allow(self) -> bool:
        now = time.monotonic()
        self._tokens = min(self.burst, self._tokens + (now - self._stamp) * self.rate)
        self._stamp = now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False


@dataclass(frozen=True)
class GateLimits:
    """Per client: GUI inputs (clicks, choices, typing, form submits) and gizmo poses per second, with bursts."""

    inputs_per_s: float = 20.0
    inputs_burst: float = 40.0
    poses_per_s: float = 120.0
    poses_burst: float = 240.0


@dataclass(frozen=True)
class SignInLimits:
    """How wrong tokens are slowed (the rules and their reasons: the module docstring)."""

    first_delay_s: float = 0.25
    max_delay_s: float = 5.0
    """Below the proxy's handshake timeout (10 s), so a delayed answer still reaches the client."""
    forget_after_s: float = 60.0
    max_waiting: int = 32
    max_addresses: int = 4096

    def __post_init__(self) -> None:
        if not 0.0 <= self.first_delay_s <= self.max_delay_s:
            raise ValueError(f"need 0 <= first_delay_s <= max_delay_s, got {self.first_delay_s}, {self.max_delay_s}")
        if self.forget_after_s <= 0.0:
            raise ValueError(f"forget_after_s must be positive, got {self.forget_after_s}")
        if self.max_waiting < 1 or self.max_addresses < 1:
            raise ValueError(f"max_waiting and max_addresses must be at least 1, got {self.max_waiting}, {self.max_addresses}")

    def delay_s(self, streak: int) -> float:
        """Seconds before answering the ``streak``-th wrong token in a row from one address (1: the first)."""
        if streak < 1:
            return 0.0
        return min(self.max_delay_s, self.first_delay_s * 2.0 ** min(streak - 1, 64))


@dataclass(frozen=True)
class WrongAttempt:
    """What to do with one wrong token: wait ``delay_s`` then refuse it, or (not ``admitted``:
    too many are waiting already) refuse it at once with 429. ``streak``: wrong tokens in a row
    from its address, this one included."""

    streak: int
    delay_s: float
    admitted: bool


@dataclass
class _Streak:
    count: int
    last: float


class WrongTokenDelays:
    """Wrong-token streaks per address and the count of answers held back (thread-safe).

    :meth:`attempt` counts a wrong token and says how long to hold its answer; every admitted
    attempt must be followed by :meth:`done` once its answer is sent.
    """

    def __init__(self, limits: SignInLimits | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        self.limits = limits or SignInLimits()
        self._clock = clock
        self._lock = threading.Lock()
        self._streaks: dict[str, _Streak] = {}  # oldest last-attempt first (re-inserted on each attempt)
        self._waiting = 0

    @property
    def waiting(self) -> int:
        """Wrong attempts being held back now."""
        return self._waiting

    @property
    def addresses(self) -> int:
        """Addresses with a streak remembered."""
        return len(self._streaks)

    def streak(self, address: str) -> int:
        """Wrong tokens in a row from ``address`` (0 when forgotten)."""
        with self._lock:
            entry = self._streaks.get(address)
            if entry is None or self._clock() - entry.last > self.limits.forget_after_s:
                return 0
            return entry.count

    def attempt(self, address: str) -> WrongAttempt:
        """Count one wrong token from ``address``."""
        limits = self.limits
        with self._lock:
            now = self._clock()
            entry = self._streaks.pop(address, None)
            count = 0 if entry is None or now - entry.last > limits.forget_after_s else entry.count
            self._forget(now)
            self._streaks[address] = _Streak(count + 1, now)
            admitted = self._waiting < limits.max_waiting
            if admitted:
                self._waiting += 1
            return WrongAttempt(count + 1, limits.delay_s(count + 1) if admitted else 0.0, admitted)

    def done(self) -> None:
        """An admitted attempt's answer was sent (or its client went away)."""
        with self._lock:
            self._waiting = max(0, self._waiting - 1)

    def _forget(self, now: float) -> None:
        """Drop forgotten streaks, then the quietest ones, until one more fits (lock held)."""
        streaks = self._streaks
        while streaks:
            oldest = next(iter(streaks))
            if now - streaks[oldest].last > self.limits.forget_after_s or len(streaks) >= self.limits.max_addresses:
                del streaks[oldest]
            else:
                break
