"""The one clock of tkcli: link timeouts, job polls and the sim's session time read it.

Passing a Clock (instead of calling ``time`` everywhere) keeps every wait in one place, so
a caller, a benchmark or a test can supply another notion of time.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds on a monotonic scale (only differences mean anything)."""

    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` pass."""

    def wait(self, cond: threading.Condition, seconds: float) -> None:
        """Wait on ``cond`` (held by the caller) for at most ``seconds``."""


class MonotonicClock:
    """Real time: ``time.monotonic``."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)

    def wait(self, cond: threading.Condition, seconds: float) -> None:
        if seconds > 0:
            cond.wait(seconds)


MONOTONIC = MonotonicClock()
