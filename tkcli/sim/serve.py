"""``tkcli sim serve``: the virtual actuators on a python-can-remote server (127.0.0.1).

One process runs a :class:`~tkcli.sim.bench.Bench` and an in-process
``can_remote.RemoteServer`` whose clients each get a virtual bus on the bench's channel of
the bitrate they ask for (``-b``; default the bench's), so ``tkcli -i remote -c
ws://127.0.0.1:N/ ...`` and python-can's own tools in other processes talk to the
simulated actuators. Nothing periodic crosses the server (canopen-notes §5.2): the bench
sends its own heartbeats, and tkcli's Link keeps its cyclic tasks on the client side.

The state file stays shared with ``tkcli sim ...`` in other processes: the server never
holds the file lock while serving. Every ``poll`` seconds :meth:`SimServer.sync` takes the
lock briefly; if someone else replaced the file since our last write, their changes are
merged into the live bench (a three-way merge against what we last wrote, so a client's
SDO write from the last few milliseconds survives a concurrent ``sim inject``); then the
bench is written back if it changed.
"""

from __future__ import annotations

import json
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tkcli.clock import MONOTONIC, Clock
from tkcli.device.model import SERVED_SIM_CHANNEL, DeviceModel, sim_channel
from tkcli.errors import BusError, UsageError
from tkcli.files import write_atomic
from tkcli.sim import buses, store
from tkcli.sim.bench import Bench, bench_clock
from tkcli.sim.buses import BusBenches
from tkcli.sim.state import DEFAULT_BUS, BenchState, new_bench

LOCAL_HOST = "127.0.0.1"
DEFAULT_PORT = 54701  # python-can-remote's default
POLL = 0.05  # s between state-file checks
IDLE_SAVE = 1.0  # s: with only the clock moving, write the file at most this often

# keys of an actuator that the physics changes all the time (not a reason to write the file)
_DRIFT = {"position", "velocity", "torque", "winding_temp", "housing_temp"}


def check_host(host: str, allow_remote: bool) -> str:
    """The address to bind: 127.0.0.1 unless the user explicitly allows another one."""
    if host == LOCAL_HOST or allow_remote:
        return host
    raise UsageError(f"--host {host}: the sim server binds to {LOCAL_HOST} only",
                     hint="add --allow-remote-host to expose the virtual actuators to "
                          "other machines; there is no authentication")


class _Clock:
    """The bench's clock, re-based when the state file's time moves (``sim advance``)."""

    def __init__(self, state: BenchState, clock: Clock) -> None:
        self._clock = clock
        self._fn = bench_clock(state, clock)

    def rebase(self, state: BenchState) -> None:
        self._fn = bench_clock(state, self._clock)

    def __call__(self) -> float:
        return self._fn()


@dataclass(frozen=True)
class _Stamp:
    ino: int
    size: int
    mtime_ns: int


def _stamp(path: Path) -> _Stamp | None:
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    return _Stamp(st.st_ino, st.st_size, st.st_mtime_ns)


def _merge_value(base: Any, ours: Any, theirs: Any) -> Any:
    if theirs == base:
        return ours
    if isinstance(base, dict) and isinstance(ours, dict) and isinstance(theirs, dict):
        keys = list(dict.fromkeys([*theirs, *ours]))
        out = {}
        for k in keys:
            if k not in theirs and k in base:
                continue  # they removed it
            if k not in theirs:
                out[k] = ours[k]
            elif k not in ours:
                out[k] = theirs[k]
            else:
                out[k] = _merge_value(base.get(k), ours[k], theirs[k])
        return out
    return theirs


def merge(base: dict[str, Any], ours: dict[str, Any], theirs: dict[str, Any]) \
        -> dict[str, Any]:
    """Three-way merge of bench documents: their changes since ``base`` win, ours stay.

    A different set of actuators (``sim init``, ``sim reset``) replaces the bench.
    Simulated time keeps both: ours plus however far they moved it (``sim advance``).
    """
    def ids(d: dict[str, Any]) -> list[tuple[Any, Any]]:
        return [(a.get("uid"), a.get("serial")) for a in d.get("actuators", [])]

    if ids(theirs) != ids(base) or ids(ours) != ids(base):
        return theirs
    out: dict[str, Any] = {}
    for key in dict.fromkeys([*theirs, *ours]):
        if key == "actuators":
            out[key] = [_merge_value(b, o, t) for b, o, t in
                        zip(base["actuators"], ours["actuators"], theirs["actuators"])]
        elif key in ("sim_time", "clock_offset"):
            out[key] = float(ours.get(key, 0.0)) + (float(theirs.get(key, 0.0)) -
                                                    float(base.get(key, 0.0)))
        else:
            out[key] = _merge_value(base.get(key), ours.get(key), theirs.get(key))
    return out


def _settled(doc: dict[str, Any]) -> dict[str, Any]:
    """The document without what changes on every tick (time and physics drift)."""
    out = {k: v for k, v in doc.items() if k not in ("sim_time", "actuators")}
    out["actuators"] = [{k: v for k, v in a.items() if k not in _DRIFT}
                        for a in doc.get("actuators", [])]
    return out


def _remote_server(host: str, port: int,
                   channel_for: Callable[[int | None, str], str]) -> Any:
    """A ``can_remote.RemoteServer`` that puts each client on the channel of its bitrate.

    python-can's virtual bus ignores bitrates, so (like the in-process ``-i sim``) each
    bitrate is its own channel: a client that asks for ``-b 500k`` hears only the nodes
    at 500 kbit/s, and a tool that reopens at a new bitrate after ``set-baud`` finds the
    nodes there. can_remote has no hook for this, so the handler's websocket start is
    re-implemented (can_remote 0.3.0, server.py ``start_websocket``) with a protocol that
    rewrites the client's bus request.
    """
    from can_remote.server import ClientRequestHandler, RemoteServer, RemoteServerProtocol
    from can_remote.websocket import WebSocket, get_accept_key

    class Protocol(RemoteServerProtocol):  # type: ignore[misc]
        def __init__(self, config: dict[str, Any], websocket: Any, path: str) -> None:
            self._first = True
            self._path = path  # ws://HOST:PORT/BUS: the bus of a bench of several
            super().__init__(config, websocket)

        def recv(self, timeout: float | None = None) -> Any:
            event = super().recv(timeout)
            if self._first:  # RemoteServerProtocol.__init__ reads the bus request first
                self._first = False
                if isinstance(event, dict) and event.get("type") == "bus_request":
                    cfg = event.setdefault("payload", {}).setdefault("config", {})
                    rate = cfg.pop("bitrate", None)
                    cfg["channel"] = channel_for(int(rate) if rate else None, self._path)
            return event

    class Handler(ClientRequestHandler):  # type: ignore[misc]
        def start_websocket(self) -> None:
            self.send_response(101)
            self.send_header("Upgrade", "WebSocket")
            self.send_header("Connection", "Upgrade")
            self.send_header("Sec-WebSocket-Accept",
                             get_accept_key(self.headers["Sec-WebSocket-Key"]))
            offered = self.headers.get("Sec-WebSocket-Protocol", "can.json.v1")
            names = [p.strip() for p in offered.split(",")]
            chosen = "can.binary+json.v1" if "can.binary+json.v1" in names else "can.json.v1"
            self.send_header("Sec-WebSocket-Protocol", chosen)
            self.end_headers()
            protocol = Protocol(self.server.config, WebSocket(None, chosen, sock=self.request),
                                self.path)
            self.server.clients.append(protocol)
            try:
                protocol.run()
            finally:
                self.server.clients.remove(protocol)

    class Server(RemoteServer):  # type: ignore[misc]
        def handle_error(self, request: Any, client_address: Any) -> None:
            # a client that drops mid-handshake is its own problem: no traceback here
            import logging

            logging.getLogger(__name__).debug("client %s failed", client_address,
                                              exc_info=True)

    # interface= rather than bustype= (python-can's deprecation); the channel is chosen per
    # client, and can_remote merges the client's config under this forced one
    server = Server(host, port, interface="virtual")
    server.RequestHandlerClass = Handler
    return server


def _check_writable(path: Path) -> None:
    """The server writes the state file back as it changes: refuse one it cannot write."""
    from tkcli.files import check_replaceable

    try:
        check_replaceable(path)
    except OSError as exc:
        raise UsageError(f"{exc.filename or path}: the sim state file {exc.strerror or exc}",
                         hint="make it writable (chmod u+w), or give another --sim-state")\
            from None


class SimServer:
    """A bench from ``path`` served to other processes over python-can-remote."""

    def __init__(self, path: Path, model: DeviceModel, *, host: str = LOCAL_HOST,
                 port: int = DEFAULT_PORT, bitrate: int | None = None,
                 name: str | None = None, poll: float = POLL, clock: Clock = MONOTONIC) \
            -> None:
        self.path = path
        self.model = model
        self.clock = clock
        self.host = host
        self.port = port
        self.poll = poll
        self.name = name or f"{SERVED_SIM_CHANNEL}{os.getpid()}"
        self._requested_bitrate = bitrate
        self.bitrate = 0
        self.bench: Bench | BusBenches | None = None
        self._clock: _Clock | None = None
        self._server: Any = None
        self._thread: threading.Thread | None = None
        self._base: dict[str, Any] = {}
        self._text = ""
        self._stamp: _Stamp | None = None
        self._last_write = 0.0
        self.reloads = 0
        self.writes = 0

    # -- lifetime --------------------------------------------------------------------------

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}/"

    @property
    def channel(self) -> str:
        """The channel of clients that ask for no bitrate."""
        return sim_channel(self.name, self.bitrate)

    def channel_for(self, bitrate: int | None, path: str = "/") -> str:
        """The channel of a client at ``bitrate`` on the bus the URL's path names (``/``:
        the first bus; an unknown name: a channel where nobody answers)."""
        bus = path.strip("/").split("?")[0]
        if not isinstance(self.bench, BusBenches):
            return sim_channel(self.name, bitrate or self.bitrate) if not bus \
                else sim_channel(f"{self.name}/{bus}", bitrate or self.bitrate)
        bus = bus or buses.names(self.bench.state)[0]
        return sim_channel(buses.channel_of(self.name, bus), bitrate or self.bitrate_of(bus))

    def bitrate_of(self, bus: str) -> int:
        """The bitrate of a client of ``bus`` that asks for none."""
        if not isinstance(self.bench, BusBenches):
            return self.bitrate
        return self._requested_bitrate or buses.bitrate_of(self.bench.state, bus)

    def urls(self) -> dict[str, str]:
        """Per bus, the URL of a client of that bus (one URL without named buses)."""
        if not isinstance(self.bench, BusBenches):
            return {DEFAULT_BUS: self.url}
        return {n: f"{self.url}{n}" for n in self.bench.benches}

    def start(self) -> str:
        """Load the bench, start it, and listen; returns the URL clients connect to."""
        try:
            import can_remote  # noqa: F401
        except ImportError:
            raise BusError("python-can-remote is not installed",
                           hint='pip install "tkcli[sim]" (or python-can-remote)') from None
        from tkcli.sim import ordered_virtual

        ordered_virtual.install()  # before the bench's taps: cause before effect for clients
        with store.locked(self.path):
            state = self._read_state()
            _check_writable(self.path)
            self._clock = _Clock(state, self.clock)
            if state.buses:
                self.bench = BusBenches(state, self.model, name=self.name, clock=self.clock,
                                        sim_time=self._clock)
            else:
                self.bench = Bench(state, self.model, name=self.name, clock=self.clock,
                                   sim_time=self._clock)
            self.bitrate = self._requested_bitrate or state.bitrate
            self._write_locked(force=True)
        self.bench.start()
        try:
            self._server = _remote_server(self.host, self.port, self.channel_for)
        except OSError as exc:
            self.bench.stop()
            self.bench = None
            raise BusError(f"cannot listen on {self.host}:{self.port}: {exc.strerror or exc}",
                           hint="choose another --port, or --port 0 for a free one") from None
        self.port = int(self._server.server_address[1])
        self._thread = threading.Thread(target=self._server.serve_forever,
                                        kwargs={"poll_interval": 0.1}, daemon=True,
                                        name="tkcli-sim-serve")
        self._thread.start()
        return self.url

    def run(self, stop: threading.Event) -> None:
        """Serve and keep the state file in step until ``stop`` is set."""
        while not stop.wait(self.poll):
            self.sync(wait=False)

    def stop(self) -> None:
        """Stop listening, stop the bench, and write its final state."""
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self.bench is not None:
            self.bench.stop()
            self.sync(force=True)
            self.bench = None

    @property
    def actuator_count(self) -> int:
        return len(self.bench.actuators) if self.bench is not None else 0

    # -- the shared state file -------------------------------------------------------------

    def sync(self, force: bool = False, wait: bool = True) -> bool:
        """Take in other processes' changes to the file, then write ours if there are any.

        With ``wait=False`` a lock held elsewhere (a long ``-i sim`` session) skips this
        round instead of blocking the server; returns whether the round ran.
        """
        if self.bench is None:
            return False
        with store.locked(self.path, wait) as got:
            if not got:
                return False
            stamp = _stamp(self.path)
            if stamp != self._stamp:
                text = self._read_text()
                if text is None:
                    force = True  # deleted: put the live bench back
                elif text != self._text:
                    self._take_in(text)
                    force = True
            self._write_locked(force=force)
        return True

    def _read_text(self) -> str | None:
        """The file's text; None when it is gone or (replaced meanwhile by something that
        is not a regular UTF-8 file) unreadable: then the live bench is written back."""
        from tkcli.files import read_text

        if not self.path.exists():
            return None
        try:
            return read_text(self.path, limit=store.MAX_SIZE)
        except UsageError:
            return None

    def _read_state(self) -> BenchState:
        if not self.path.exists():
            return new_bench(self.model, list(range(1, 7)))
        state = store.load(self.path, self.model)
        self._base = state.to_dict()
        return state

    def _take_in(self, text: str) -> None:
        """Merge the file someone else wrote into the live bench."""
        bench = self.bench
        assert bench is not None and self._clock is not None
        try:
            theirs = json.loads(text)
            BenchState.from_dict(theirs)
        except (ValueError, TypeError, KeyError):
            return  # not ours to judge; the next write replaces it with the live bench
        with bench.lock:
            bench.catch_up()
            ours = bench.state.to_dict()
            state = BenchState.from_dict(merge(self._base, ours, theirs))
            self._clock.rebase(state)
            bench.replace(state)
        self.reloads += 1

    def _write_locked(self, force: bool = False) -> None:
        bench = self.bench
        assert bench is not None
        with bench.lock:
            bench.catch_up()
            doc = bench.state.to_dict()
        now = self.clock.now()
        changed = _settled(doc) != _settled(self._base) if self._base else True
        if not (force or changed or (doc != self._base and now - self._last_write > IDLE_SAVE)):
            return
        text = json.dumps(doc, indent=1, sort_keys=True)
        if text == self._text and self.path.exists():
            return
        write_atomic(self.path, text)  # the same bytes store.save writes
        self._base, self._text = doc, text
        self._stamp = _stamp(self.path)
        self._last_write = now
        self.writes += 1

