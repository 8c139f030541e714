"""trace against `tkcli sim serve`: live and listen-only, and python-can's own logs of a
session (`can.logger` in all five formats) decoded alike."""

from __future__ import annotations

import json
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import pytest
from conftest import Served, check_schema, invoke

pytest.importorskip("can_remote")

FORMATS = (".log", ".asc", ".blf", ".trc", ".csv")
MARKER = (0x7FF, b"END")  # not CANopen: sent by the test after the commands


class BusRecorder:
    """Every frame on the served bus, through a remote client of the test's own."""

    def __init__(self, url: str) -> None:
        import can

        self.bus = can.Bus(interface="remote", channel=url)
        self.frames: list[tuple[int, bytes]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is not None and not msg.is_error_frame:
                self.frames.append((msg.arbitration_id, bytes(msg.data)))

    def send(self, cob: int, data: bytes) -> None:
        import can

        self.bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.bus.shutdown()


def _eventually(check: Callable[[], Any], timeout: float = 60.0) -> Any:
    """Poll until ``check`` holds; the bound only keeps a broken setup from hanging."""
    deadline = time.monotonic() + timeout
    while True:
        value = check()
        if value or time.monotonic() > deadline:
            return value
        time.sleep(0.05)


class Lines:
    """The lines a process writes, read by a thread (select() and a buffered pipe do
    not mix: lines already in the buffer are invisible to select)."""

    def __init__(self, stream: IO[str]) -> None:
        self._queue: queue.Queue[str] = queue.Queue()
        self._thread = threading.Thread(target=self._run, args=(stream,), daemon=True)
        self._thread.start()

    def _run(self, stream: IO[str]) -> None:
        for line in stream:
            self._queue.put(line)
        self._queue.put("")

    def next(self, timeout: float = 60.0) -> str:
        """The next line; the bound only keeps a broken process from hanging the test."""
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            raise AssertionError("no output within the bound") from None

    def rest(self) -> list[str]:
        self._thread.join(30)
        out = []
        while not self._queue.empty():
            out.append(self._queue.get())
        return [line for line in out if line]


def _quiet(recorder: BusRecorder) -> None:
    """Heartbeats off (0x1017 = 0, RAM only), sent by the test's own client: from then
    on only the commands' frames are on the bus."""
    for node in range(1, 7):
        recorder.send(0x600 + node, bytes.fromhex("2B17100000000000"))
    assert _eventually(lambda: sum(cob in range(0x581, 0x587) and data[0] == 0x60
                                   for cob, data in recorder.frames) == 6)
    # a node's heartbeats before its answer came before it (one connection, in order)
    recorder.frames.clear()


def _frames(path: Path) -> list[tuple[int, bytes]]:
    import can

    return [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(path))]


def test_live_trace_prints_the_paired_write_and_sends_nothing(served: Served,
                                                              tmp_path: Path) -> None:
    """`trace` on the served bus while another process runs `set-impedance 3 --kp 35`:
    the paired write of kp = 35.0 Nm/rad; every frame on the bus is set-impedance's or
    the actuators' answers to it (a recorder of the test's own sees them all), so the
    trace process sent none."""
    recorder = BusRecorder(served.url)
    _quiet(recorder)
    proc = subprocess.Popen([sys.executable, "-m", "tkcli", "-i", "remote", "-c", served.url,
                             "trace", "--json", "--until", "300"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None and proc.stdout is not None
        out, err = Lines(proc.stdout), Lines(proc.stderr)
        assert "listening (nothing is sent)" in err.next()
        own = tmp_path / "set-impedance.log"
        r = served.tkcli("--record", own, "set-impedance", "3", "--kp", "35", "--yes")
        assert r.returncode == 0, r.stderr
        docs = []
        while not any(d["kind"] == "sdo" and d["name"] == "kp" and d["action"] == "write"
                      for d in docs):
            docs.append(json.loads(out.next()))
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
        assert proc.returncode == 0, err.rest()
        docs += [json.loads(line) for line in out.rest()]
        summary = "".join(err.rest())
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=20)
    for d in docs:
        check_schema(d)
    (kp,) = [d for d in docs if d["kind"] == "sdo" and d["name"] == "kp" and
             d["action"] == "write"]
    assert kp["node_id"] == 3 and kp["value"] == 35.0 and kp["unit"] == "Nm/rad"
    assert kp["text"] == "write kp (0x2010) = 35.0 Nm/rad: ok"
    assert kp["frames"] == ["603#2310200000000C42", "583#6010200000000000"]
    assert docs[0]["bus"].startswith("remote ws://127.0.0.1:")
    assert "trace interrupted" in summary
    # the test's own recorder: exactly set-impedance's frames, nothing from the trace
    theirs = _frames(own)
    _eventually(lambda: len(recorder.frames) >= len(theirs))
    recorder.close()
    assert sorted(recorder.frames) == sorted(theirs)
    assert len(theirs) >= 16  # identity, present values, the write, its read-back


def test_can_logger_logs_of_a_served_session_decode_alike_in_five_formats(
        served: Served, tmp_path: Path) -> None:
    """python-can's `can.logger` in .log, .asc, .blf, .trc and .csv on the served bus
    while another process runs scan, set-impedance, faults --clear and set-node-id:
    every log decodes into the same transactions, and they are the commands'."""
    recorder = BusRecorder(served.url)
    _quiet(recorder)
    assert served.tkcli("sim", "inject", "2", "over-current", "--latch-only").returncode == 0
    assert _eventually(lambda: served.tkcli("faults", "2").returncode == 8)
    loggers = {ext: subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "remote",
                                      "-c", served.url, "-f", str(tmp_path / f"bus{ext}")],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True) for ext in FORMATS}
    try:
        for ext, proc in loggers.items():
            assert proc.stdout is not None
            assert "Connected to RemoteBus" in Lines(proc.stdout).next(), ext
        for args in (("scan",), ("set-impedance", "1-3", "--kp", "35", "--yes"),
                     ("faults", "2", "--clear", "--yes"), ("set-node-id", "4", "9", "--yes")):
            r = served.tkcli(*args)
            assert r.returncode == 0, (args, r.stderr)
        # markers after the commands, from another client (none gets its own frames
        # back): a log with a marker has every frame before it
        sender = BusRecorder(served.url)
        for count in range(1, 4):
            sender.send(*MARKER)
            assert _eventually(lambda: recorder.frames.count(MARKER) >= count)  # noqa: B023
        sender.close()
    finally:
        for proc in loggers.values():
            proc.send_signal(signal.SIGINT)
        for proc in loggers.values():
            try:
                proc.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate(timeout=20)
        recorder.close()
    decoded = {}
    for ext in FORMATS:
        r = invoke("trace", tmp_path / f"bus{ext}", "--json")
        assert r.exit_code == 0, (ext, r.stderr)
        docs = [json.loads(line) for line in r.stdout.splitlines()]
        for d in docs:
            check_schema(d)
        end = next(i for i, d in enumerate(docs) if d["kind"] == "raw" and
                   d["frames"] == ["7FF#454E44"])
        decoded[ext] = [(d["kind"], d["node_id"], d["text"], d["frames"])
                        for d in docs[:end] if d["kind"] != "hb"]
    first = decoded[".log"]
    for ext, got in decoded.items():
        assert got == first, ext
    texts = [t for _, _, t, _ in first]
    for node in (1, 2, 3):
        assert "write kp (0x2010) = 35.0 Nm/rad: ok" in [
            t for k, n, t, _ in first if n == node]
    assert "write controlword (0x6040) = 0x009B (fault reset edge, quick stop pattern): ok" \
        in texts
    assert "write node_id (0x2001) = 9: ok" in texts
    assert "NMT reset (0x81) -> node 4" in texts
    assert any(t.startswith("read serial (0x1018:4)") and n == 9 for _, n, t, _ in first)
    sdo = [d for d in first if d[0] == "sdo"]
    assert len(sdo) > 100
