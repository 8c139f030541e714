"""Shared fixtures: isolation from the user's CAN config and state, the CLI, a bus recorder."""

from __future__ import annotations

import itertools
import os
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from click.testing import CliRunner

from tkcli.cli.main import run

_channels = itertools.count(1)
BITRATES = (250_000, 500_000, 1_000_000)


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
    def json(self) -> object:
        import json

        return json.loads(self.stdout)


def invoke(*args: str) -> Result:
    """Run the real CLI entry point (error boundary included) with captured streams."""
    runner = CliRunner()
    with runner.isolation() as (out, err, _):
        code = run([str(a) for a in args])
    return Result(code, out.getvalue().decode(), err.getvalue().decode())


@pytest.fixture
def tk() -> object:
    return invoke


class Recorder:
    """Every frame on the simulated bus (all bitrates), as (bitrate, cob_id, data)."""

    def __init__(self, channel: str) -> None:
        import can

        self.frames: list[tuple[int, int, bytes]] = []
        self._lock = threading.Lock()
        self._buses = {r: can.Bus(interface="virtual", channel=f"{channel}@{r}")
                       for r in BITRATES}
        self._notifiers = [can.Notifier(b, [self._listener(r)], timeout=0.02)
                           for r, b in self._buses.items()]

    def _listener(self, rate: int) -> object:
        rec = self

        class L:
            def __call__(self, msg: object) -> None:
                self.on_message_received(msg)

            def on_message_received(self, msg: object) -> None:
                with rec._lock:
                    rec.frames.append((rate, msg.arbitration_id, bytes(msg.data)))  # type: ignore[attr-defined]

            def on_error(self, exc: Exception) -> None:
                pass

            def stop(self) -> None:
                pass

        return L()

    def tool_frames(self) -> list[tuple[int, int, bytes]]:
        """Frames a master sends: NMT (0x000) and SDO requests (0x601-0x67F)."""
        import time

        time.sleep(0.03)
        with self._lock:
            return [f for f in self.frames if f[1] == 0 or 0x601 <= f[1] <= 0x67F]

    def clear(self) -> None:
        with self._lock:
            self.frames.clear()

    def close(self) -> None:
        for n in self._notifiers:
            n.stop()
        for b in self._buses.values():
            b.shutdown()


@dataclass
class Sim:
    """The CLI against the virtual actuators on a channel of this test's own."""

    channel: str
    state: Path

    def __call__(self, *args: str) -> Result:
        return invoke("-i", "sim", "-c", self.channel, *args)

    def sim(self, *args: str) -> Result:
        return invoke("sim", *args)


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
