"""python-can's virtual bus, with each frame handed to every receiver in one step.

``VirtualBus.send`` (python-can 4.6.1) puts a frame into the queue of each bus on the
channel one after another, without a lock. A receiver early in that list (the bench's tap
of ``sim serve``) can take a request, answer it, and have its answer put into a third
client's queue (a ``can.logger``) before the request itself got there: that client logs
the answer before the request, which no real bus does. Sending under one lock per channel
keeps cause before effect for every client. ``sim serve`` installs it as its process's
``virtual`` backend, so the bench's taps and every served client's bus use it.
"""

from __future__ import annotations

import threading
from collections.abc import Hashable

from can import Message
from can.interfaces.virtual import VirtualBus

_locks: dict[Hashable, threading.Lock] = {}
_guard = threading.Lock()


def _lock(channel: Hashable) -> threading.Lock:
    with _guard:
        lock = _locks.get(channel)
        if lock is None:
            lock = _locks[channel] = threading.Lock()
        return lock


class OrderedVirtualBus(VirtualBus):
    def send(self, msg: Message, timeout: float | None = None) -> None:
        # the receivers' queues are unbounded (rx_queue_size 0), so no put blocks here
        with _lock(self.channel_id):
            super().send(msg, timeout)


def install() -> None:
    """Make ``interface="virtual"`` this bus in this process (python-can looks the class up
    in BACKENDS at every bus creation)."""
    from can import interfaces

    interfaces.BACKENDS["virtual"] = (__name__, OrderedVirtualBus.__name__)


__all__ = ["OrderedVirtualBus", "install"]
