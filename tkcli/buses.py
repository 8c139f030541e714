"""Named buses (DESIGN §4, §15): open the Link of a bus by its name, or several at once.

A :class:`NamedBus` is one bus of a buses file (``$XDG_CONFIG_HOME/tkcli/buses.yaml``) or
of a robot file's ``buses:`` (:func:`from_spec` takes a robot file's ``BusSpec``). With
``interface: sim`` the bus is the sim bench's bus of the same name (``sim init --bus
NAME:...``); a sim bench without named buses has the one bus ``default``.

:func:`open_bus` opens one; :func:`open_buses` opens several for parallel work (a sim
bench runs all its buses under one lock of its state file); a bus that cannot be opened
is reported as its error while the others open. :func:`on_each` runs one job per bus,
each in a thread of its own on its own Link.
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

from tkcli import bus as connect
from tkcli.clock import MONOTONIC, Clock
from tkcli.errors import TkError, UsageError
from tkcli.link import BusConfig, Link
from tkcli.link.link import SIM_SCAN_BASE

if TYPE_CHECKING:
    from tkcli.device.model import DeviceModel
    from tkcli.ops.robot import BusSpec
    from tkcli.sim.bench import Bench

DEFAULT_BUS = "default"
ALL = "all"
R = TypeVar("R")


@dataclass(frozen=True)
class NamedBus:
    """One named bus: how to reach it. ``interface`` "sim": the sim bench's bus ``name``
    (``channel`` then is the in-process base channel, normally left out)."""

    name: str
    interface: str | None  # None: python-can's own configuration decides
    channel: str | None = None
    bitrate: int | None = None  # None: as the adapter is configured (the sim: the bus's)
    source: str | None = None  # the file that named it
    line: int | None = None

    @property
    def simulated(self) -> bool:
        return self.interface == connect.SIM

    def config(self, timeout: float | None = None) -> BusConfig:
        return connect.resolve(self.interface, self.channel, self.bitrate, timeout,
                               environ={})


def from_spec(spec: BusSpec) -> NamedBus:
    """A robot file's bus (without ``interface`` python-can's configuration decides, as
    with -i left out)."""
    interface = spec.interface.strip().lower() if spec.interface else None
    return NamedBus(spec.name, interface, spec.channel, spec.bitrate, line=spec.line)


def sim_bus(name: str = DEFAULT_BUS, channel: str | None = None,
            bitrate: int | None = None) -> NamedBus:
    """Bus ``name`` of the sim bench (``-i sim --bus NAME``)."""
    return NamedBus(name, connect.SIM, channel, bitrate)


def parse_selection(text: str) -> list[str]:
    """``--bus`` / ``TKCLI_BUS``: ``arm``, ``arm,hand`` or ``all`` (usage error if empty)."""
    names = [p.strip() for p in text.split(",") if p.strip()]
    if not names:
        raise UsageError(f"--bus {text!r}: give a bus name, several as a,b, or all")
    if ALL in names and len(names) > 1:
        raise UsageError(f"--bus {text!r}: 'all' stands alone (every bus)")
    return list(dict.fromkeys(names))


# -- opening -----------------------------------------------------------------------------------


@contextlib.contextmanager
def open_bus(bus: NamedBus, model: DeviceModel, *, timeout: float | None = None,
             sim_state: Path | None = None, clock: Clock = MONOTONIC,
             listen_only: bool = False) -> Iterator[Link]:
    """The open Link of ``bus`` (with a sim bus, its bench runs meanwhile)."""
    config = bus.config(timeout)
    if not bus.simulated:
        with connect.open_link(config, model, clock=clock, listen_only=listen_only) as link:
            yield link
        return
    with open_buses([bus], model, timeout=timeout, sim_state=sim_state, clock=clock,
                    listen_only=listen_only) as opened:
        got = opened[bus.name]
        if isinstance(got, TkError):
            raise got
        yield got


@contextlib.contextmanager
def open_buses(buses: Sequence[NamedBus], model: DeviceModel, *,
               timeout: float | None = None, sim_state: Path | None = None,
               clock: Clock = MONOTONIC, listen_only: bool = False) \
        -> Iterator[dict[str, Link | TkError]]:
    """Every bus of ``buses`` open at once, by name: its Link, or the error that kept it
    from opening (the others open all the same). The sim buses share one session of the
    state file (a UsageError for a bus the bench does not have: nothing is opened)."""
    names = [b.name for b in buses]
    if len(set(names)) != len(names):
        raise UsageError(f"a bus is named twice: {', '.join(names)}")
    sims = [b for b in buses if b.simulated]
    out: dict[str, Link | TkError] = {}
    with contextlib.ExitStack() as stack:
        if sims:
            from tkcli.sim.session import buses_session

            if sim_state is None:
                raise UsageError("-i sim needs a sim state file")
            base = next((b.channel for b in sims if b.channel), None)
            benches = stack.enter_context(buses_session(
                sim_state, model, [b.name for b in sims], name=base, clock=clock))
            for b in sims:
                out[b.name] = _sim_link(stack, b, benches[b.name], model, timeout, clock,
                                        listen_only)
        for b in buses:
            if b.simulated:
                continue
            try:
                out[b.name] = stack.enter_context(connect.open_link(
                    b.config(timeout), model, clock=clock, listen_only=listen_only))
            except TkError as exc:
                out[b.name] = exc
        yield {n: out[n] for n in names}


def _sim_link(stack: contextlib.ExitStack, bus: NamedBus, bench: Bench, model: DeviceModel,
              timeout: float | None, clock: Clock, listen_only: bool) -> Link | TkError:
    from tkcli.sim.session import max_latency

    config = bus.config(timeout)
    cfg = dataclasses.replace(config, channel=bench.name,
                              bitrate=config.bitrate or bench.state.bitrate,
                              scan_window=SIM_SCAN_BASE + 2 * max_latency(bench))
    link = Link(cfg, model, clock)
    link.peer_busy = bench.busy
    link.opener = bench.wire.open_port  # the sim's medium, not a virtual channel
    link.listen_only = listen_only
    try:
        link.open()
    except TkError as exc:
        return exc
    stack.callback(link.close)
    return link


# -- parallel work ------------------------------------------------------------------------------


def on_each(links: Mapping[str, Link | TkError], job: Callable[[str, Link], R]) \
        -> dict[str, R | TkError]:
    """``job(name, link)`` on every open bus at once, a thread per bus: its result, or the
    TkError it raised (or that kept the bus from opening). Another exception (a bug) is
    raised again once every thread has ended."""
    results: dict[str, R | TkError] = {}
    bugs: list[BaseException] = []
    lock = threading.Lock()

    def work(name: str, link: Link) -> None:
        try:
            value: R | TkError = job(name, link)
        except TkError as exc:
            value = exc
        except BaseException as exc:  # re-raised below, in the caller's thread
            with lock:
                bugs.append(exc)
            return
        with lock:
            results[name] = value

    threads = []
    for name, link in links.items():
        if isinstance(link, TkError):
            results[name] = link
            continue
        t = threading.Thread(target=work, args=(name, link), daemon=True,
                             name=f"tkcli-bus-{name}")
        t.start()
        threads.append(t)
    for t in threads:
        t.join()
    if bugs:
        raise bugs[0]
    return {name: results[name] for name in links if name in results}
