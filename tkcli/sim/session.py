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
                clock: Clock = MONOTONIC, wire: str | None = None,
                bus: str | None = None) -> Iterator[Bench]:
    """The bench of ``path`` running in this process for the duration of the block
    (``wire``: the medium's mode instead of the state file's). A bench of several buses
    runs the one named ``bus`` (None: the only one; several: UsageError naming them)."""
    with buses_session(path, model, [bus] if bus else None, name=name, clock=clock,
                       wire=wire) as benches:
        yield next(iter(benches.values()))


@contextlib.contextmanager
def buses_session(path: Path, model: DeviceModel, wanted: list[str] | None, *,
                  name: str | None = None, clock: Clock = MONOTONIC, wire: str | None = None) \
        -> Iterator[dict[str, Bench]]:
    """One running bench per bus of ``wanted`` (``["all"]``: every bus; None: the only
    one, a UsageError naming them when there are several), all under the state file's one
    lock, saved once at the end. Bus NAME's medium is the channel
    ``buses.channel_of(name or unique, NAME)``."""
    from tkcli.sim import buses

    with store.locked(path):
        state = store.load(path, model)
        before = store.fingerprint(state)
        chosen = [buses.pick(state, None)] if wanted is None else buses.check(state, wanted)
        base = name or unique_channel()
        benches: dict[str, Bench] = {}
        try:
            for bus in chosen:
                benches[bus] = Bench(buses.view(state, bus), model,
                                     name=buses.channel_of(base, bus), clock=clock, wire=wire)
            for b in benches.values():
                b.start()
            yield benches
        finally:
            for b in benches.values():
                b.stop()
            buses.settle_time(state, [b.state for b in benches.values()])
            # only a change is written: a read-only command leaves the file as it was
            store.save_if_changed(path, state, before)


def max_latency(bench: Bench) -> float:
    return max((a.state.latency_ms for a in bench.actuators), default=0.0) / 1000.0
