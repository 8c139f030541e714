"""Shared fixtures and helpers: isolation, the CLI, the sim, a bus recorder, a foreign device.

Every helper a test module needs lives here; test modules do not import each other.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, settings

from tkcli.cli.main import run

if TYPE_CHECKING:
    from tkcli.link import Link
    from tkcli.ops.job import Event, JobContext
    from tkcli.sim.bench import Bench

# the suite must pass on a loaded 2-core machine: no per-example deadline, no "too slow"
settings.register_profile("tkcli", deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("tkcli")

_channels = itertools.count(1)
BITRATES = (250_000, 500_000, 1_000_000)
DATA = Path(__file__).parent / "data"
SAVE_BYTES = bytes([0x23, 0x10, 0x10, 0x01, 0x73, 0x61, 0x76, 0x65])
LOAD_BYTES = bytes([0x23, 0x11, 0x10, 0x01, 0x6C, 0x6F, 0x61, 0x64])
FOREIGN_ID = 18


@pytest.fixture(autouse=True)
def isolated(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """No test sees the user's CAN configuration, state directory or environment."""
    for key in list(os.environ):
        if key.startswith(("TKCLI_", "CAN_", "XDG_")) or key == "NO_COLOR":
            monkeypatch.delenv(key, raising=False)
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.setenv("XDG_STATE_HOME", str(home / "state"))
    monkeypatch.setenv("XDG_CONFIG_HOME", str(home / "config"))
    monkeypatch.chdir(tmp_path)  # python-can also reads ./can.ini
    return home


@dataclass
class Result:
    exit_code: int
    stdout: str
    stderr: str

    @property
    def json(self) -> Any:
        return json.loads(self.stdout)

    def lines(self) -> list[str]:
        return self.stdout.splitlines()


def invoke(*args: str | int, input: str | None = None) -> Result:
    """Run the real CLI entry point (error boundary included) with captured streams;
    ``input`` is its stdin."""
    runner = CliRunner()
    with runner.isolation(input=input) as (out, err, _):
        code = run([str(a) for a in args])
    return Result(code, out.getvalue().decode(), err.getvalue().decode())


# -- frames on the simulated bus -------------------------------------------------------------


Frame = tuple[int, int, bytes]  # (bitrate, cob_id, data)


class Recorder:
    """Every frame on the simulated bus (all bitrates), in the order they were sent.

    python-can's virtual bus puts a frame into every other bus's queue as it is sent, so
    once a command has returned, all of its frames are in the recorder's queues: reading
    them is deterministic (no listener thread, no sleep)."""

    def __init__(self, channel: str) -> None:
        import can

        self._buses = {r: can.Bus(interface="virtual", channel=f"{channel}@{r}")
                       for r in BITRATES}
        self._frames: list[Frame] = []

    @property
    def frames(self) -> list[Frame]:
        fresh: list[tuple[float, int, Frame]] = []
        for rate, bus in self._buses.items():
            while True:
                msg = bus.recv(0)
                if msg is None:
                    break
                fresh.append((msg.timestamp, len(fresh),
                              (rate, msg.arbitration_id, bytes(msg.data))))
        # the send time orders frames across bitrates; within one rate the queue order
        # is kept (the sort is stable on equal times)
        fresh.sort(key=lambda t: t[0])
        self._frames += [f for _, _, f in fresh]
        return list(self._frames)

    def tool_frames(self) -> list[Frame]:
        """Frames a master sends: NMT (0x000) and SDO requests (0x601-0x67F)."""
        return [f for f in self.frames if f[1] == 0 or 0x601 <= f[1] <= 0x67F]

    def downloads(self, node: int | None = None, index: int | None = None) -> list[Frame]:
        """SDO download requests (initiate frames: the writes), optionally of one node or
        object."""
        out = []
        for f in self.tool_frames():
            if f[1] == 0 or f[2][0] & 0xE0 != 0x20:
                continue
            if node is not None and f[1] != 0x600 + node:
                continue
            if index is not None and int.from_bytes(f[2][1:3], "little") != index:
                continue
            out.append(f)
        return out

    def requests(self, node: int) -> list[Frame]:
        return [f for f in self.tool_frames() if f[1] == 0x600 + node]

    def nmt(self) -> list[Frame]:
        return [f for f in self.tool_frames() if f[1] == 0]

    def sent(self) -> list[str]:
        """The tool's writes, saves and NMT commands as candump text (the plan's frames)."""
        return [f"{f[1]:03X}#{f[2].hex().upper()}" for f in self.tool_frames()
                if f[1] == 0 or f[2][0] & 0xE0 in (0x20, 0x00)]

    def clear(self) -> None:
        _ = self.frames
        self._frames.clear()

    def close(self) -> None:
        for b in self._buses.values():
            b.shutdown()


# -- the simulated actuators -----------------------------------------------------------------


@dataclass
class Sim:
    """The CLI against the virtual actuators on a channel of this test's own."""

    channel: str
    state: Path

    def __call__(self, *args: str | int, input: str | None = None) -> Result:
        return invoke("-i", "sim", "-c", self.channel, *args, input=input)

    def sim(self, *args: str | int) -> Result:
        return invoke("sim", *args)

    def node(self, node_id: int) -> dict[str, Any]:
        """The hidden state of the simulated actuator now at ``node_id``."""
        r = self.sim("status", "--json")
        assert r.exit_code == 0, r.stderr
        for a in r.json["actuators"]:
            if a["node_id"] == node_id:
                return dict(a)
        raise AssertionError(f"no simulated actuator at {node_id}")

    def nodes(self) -> list[dict[str, Any]]:
        r = self.sim("status", "--json")
        assert r.exit_code == 0, r.stderr
        return list(r.json["actuators"])

    def set(self, nodes: str | int, *assignments: str) -> None:
        r = self.sim("set", nodes, *assignments)
        assert r.exit_code == 0, r.stderr

    def on(self, bus: str) -> SimBus:
        """The CLI against bus ``bus`` (or ``a,b``, ``all``) of a bench of several buses
        (``sim init --bus NAME:NODES[@RATE] ...``, or the ``two_buses`` fixture)."""
        return SimBus(self, bus)

    def bus_channel(self, bus: str) -> str:
        """The in-process channel of bus ``bus`` (a Recorder of that bus listens there)."""
        from tkcli.sim.buses import channel_of

        return channel_of(self.channel, bus)

    @contextlib.contextmanager
    def link(self, bus: str | None = None) -> Iterator[Link]:
        """The library's own Link to these actuators (on ``bus`` of a bench of several),
        opened as the CLI opens it."""
        from tkcli import bus as connect
        from tkcli.device.model import load_model

        config = connect.resolve("sim", self.channel, environ={})
        with connect.open_link(config, load_model(), sim_state=self.state, bus=bus) as link:
            yield link

    @contextlib.contextmanager
    def session(self, bitrate: int | None = None, timeout: float = 0.3,
                bus: str | None = None) -> Iterator[tuple[Link, Bench]]:
        """As ``link`` (the CLI's way of opening the sim), with the running bench too, so a
        test can pull an actuator's cable (``bench.unplug``) while a job runs."""
        from tkcli.device.model import load_model
        from tkcli.link import BusConfig, Link
        from tkcli.sim.session import max_latency, sim_session

        model = load_model()
        with sim_session(self.state, model, name=self.channel, bus=bus) as bench:
            config = BusConfig("sim", bench.name, bitrate or bench.state.bitrate, timeout,
                               simulated=True, scan_window=0.02 + 2 * max_latency(bench))
            link = Link(config, model)
            link.peer_busy = bench.busy
            link.opener = bench.wire.open_port  # as tkcli.bus.open_link does
            link.open()
            try:
                yield link, bench
            finally:
                link.close()


@dataclass
class SimBus:
    """``sim.on("hand")``: the CLI with ``-i sim -c CHANNEL --bus hand``."""

    sim: Sim
    bus: str

    def __call__(self, *args: str | int, input: str | None = None) -> Result:
        return invoke("-i", "sim", "-c", self.sim.channel, "--bus", self.bus, *args,
                      input=input)

    def node(self, node_id: int) -> dict[str, Any]:
        """The hidden state of the simulated actuator at ``node_id`` on this bus."""
        r = self.sim.sim("status", "--bus", self.bus, "--json")
        assert r.exit_code == 0, r.stderr
        for a in r.json["actuators"]:
            if a["node_id"] == node_id:
                return dict(a)
        raise AssertionError(f"no simulated actuator at {node_id} on bus {self.bus}")

    def set(self, nodes: str | int, *assignments: str) -> None:
        r = self.sim.sim("set", "--bus", self.bus, nodes, *assignments)
        assert r.exit_code == 0, r.stderr


TWO_BUSES = ("arm:1-6", "hand:1-3@500k")


def stop_at(phase: str, backup_dir: Path | None = None) -> JobContext:
    """A job context whose stop event (the library's Ctrl-C) is set when the job tells that
    it enters ``phase`` (an event's ``data["phase"]``): a deterministic interrupt."""
    import threading

    from tkcli.ops.job import JobContext

    stop = threading.Event()

    def events(event: Event) -> None:
        if event.data.get("phase") == phase:
            stop.set()

    return JobContext(events=events, backup_dir=backup_dir, stop=stop)


@pytest.fixture
def sim(isolated: Path) -> Sim:
    """6 simulated actuators at IDs 1-6 (a fresh state file per test)."""
    return Sim(f"test-{os.getpid()}-{next(_channels)}",
               isolated / "state" / "tkcli" / "sim-state.json")


@pytest.fixture
def recorder(sim: Sim) -> Iterator[Recorder]:
    rec = Recorder(sim.channel)
    yield rec
    rec.close()


@pytest.fixture
def two_buses(sim: Sim) -> Sim:
    """A bench of two buses: ``arm`` (IDs 1-6, 1 Mbit/s) and ``hand`` (IDs 1-3, 500 kbit/s),
    on the instant wire; reach one with ``sim.on("hand")(...)``."""
    args = [a for spec in TWO_BUSES for a in ("--bus", spec)]
    r = sim.sim("init", *args, "--wire", "instant")
    assert r.exit_code == 0, r.stderr
    return sim


@pytest.fixture
def bus_recorders(two_buses: Sim) -> Iterator[dict[str, Recorder]]:
    """A Recorder per bus of ``two_buses``, by name."""
    recs = {name: Recorder(two_buses.bus_channel(name)) for name in ("arm", "hand")}
    yield recs
    for rec in recs.values():
        rec.close()


class Foreign:
    """Another vendor's CiA 301 device (canopen LocalNode) whose 0x2000-0x2040 collide."""

    def __init__(self, channel: str, node_id: int = FOREIGN_ID,
                 bitrate: int = 1_000_000) -> None:
        import can
        import canopen

        canopen.Network.NOTIFIER_CYCLE = 0.01
        self.node_id = node_id
        self.network = canopen.Network(can.Bus(interface="virtual",
                                               channel=f"{channel}@{bitrate}"))
        self.network.connect()
        self.node = canopen.LocalNode(node_id, str(DATA / "foreign-collide.eds"))
        self.network.add_node(self.node)

    def value(self, index: int, subindex: int = 0) -> bytes:
        return bytes(self.node.get_data(index, subindex))

    def close(self) -> None:
        self.network.disconnect()


@pytest.fixture
def foreign(sim: Sim) -> Iterator[Foreign]:
    dev = Foreign(sim.channel)
    yield dev
    dev.close()


# -- files -----------------------------------------------------------------------------------


def backups(home: Path) -> list[Path]:
    d = home / "state" / "tkcli" / "backups"
    return sorted(d.glob("*.yaml")) if d.is_dir() else []


def load_backup(path: Path) -> dict[str, Any]:
    """A backup as YAML, after checking that tkcli's own bus-file loader accepts it."""
    import yaml

    from tkcli.device.model import load_model
    from tkcli.ops.profiles import load_bus_file

    assert load_bus_file(path, load_model()).nodes
    doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    assert isinstance(doc, dict)
    return doc


# -- the JSON contract -----------------------------------------------------------------------


def check_schema(doc: dict[str, Any]) -> None:
    """``doc`` validates against the schema it names (the files shipped in the package)."""
    from tkcli.schemas import validate

    validate(doc)


def plan_frames(doc: dict[str, Any], node: int | None = None) -> list[str]:
    """The frames of a dry-run document's steps that change something, in order."""
    kinds = {"write", "save", "restore", "nmt"}
    return [f for s in doc["steps"] if s["kind"] in kinds
            and (node is None or s["node_id"] == node) for f in s["frames"]]


# -- the sim shared by processes (`tkcli sim serve`) -------------------------------------------


def tkcli_process(*args: str | Path, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    """tkcli in a process of its own (the environment is the test's isolated one)."""
    return subprocess.run([sys.executable, "-m", "tkcli", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)


@dataclass
class Served:
    """`tkcli sim serve --port 0` in a subprocess: ``url`` for ``-i remote -c``."""

    proc: subprocess.Popen[str]
    url: str
    state: Path

    def tkcli(self, *args: str | Path, timeout: float = 60) \
            -> subprocess.CompletedProcess[str]:
        """A tkcli command against the served actuators, in a process of its own."""
        return tkcli_process("-i", "remote", "-c", self.url, *args, timeout=timeout)


@pytest.fixture
def served(isolated: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Served]:
    import re
    import select

    pytest.importorskip("can_remote")
    state = isolated / "state" / "tkcli" / "sim-state.json"
    proc = subprocess.Popen([sys.executable, "-m", "tkcli", "--sim-state", str(state),
                             "sim", "serve", "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], 30)
        assert ready, "the server printed no URL within 30 s"
        first = proc.stdout.readline()
        m = re.search(r"on (ws://127\.0\.0\.1:\d+/)$", first.strip())
        assert m, f"unexpected first line {first!r}"
        monkeypatch.setenv("TKCLI_SIM_STATE", str(state))
        yield Served(proc, m.group(1), state)
    finally:
        if proc.poll() is None:
            proc.terminate()
        try:
            proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate(timeout=20)
