"""A sim session: lock the state file, run the bench, save it back (atomically) if it changed."""

from __future__ import annotations

import contextlib
import itertools
import os
from collections.abc import Iterator
from pathlib import Path

from tkcli.clock import MONOTONIC, Clock
from tkcli.device.model import DeviceModel
from tkcli.sim import store
from tkcli.sim.bench import Bench

_names = itertools.count(1)


def unique_channel() -> str:
    """A channel name no other bench in this process uses."""
    return f"tkcli-sim-{os.getpid()}-{next(_names)}"


@contextlib.contextmanager
def sim_session(path: Path, model: DeviceModel, *, name: str | None = None,
                clock: Clock = MONOTONIC, wire: str | None = None) -> Iterator[Bench]:
    """The bench of ``path`` running in this process for the duration of the block
    (``wire``: the medium's mode instead of the state file's)."""
    with store.locked(path):
        state = store.load(path, model)
        before = store.fingerprint(state)
        bench = Bench(state, model, name=name or unique_channel(), clock=clock, wire=wire)
        bench.start()
        try:
            yield bench
        finally:
            bench.stop()
            # only a change is written: a read-only command leaves the file as it was
            store.save_if_changed(path, bench.state, before)


def max_latency(bench: Bench) -> float:
    return max((a.state.latency_ms for a in bench.actuators), default=0.0) / 1000.0
