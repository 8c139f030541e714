"""tkcli sim serve: the virtual actuators shared with other processes over python-can-remote."""

from __future__ import annotations

import json
import os
import queue
import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from conftest import Recorder, check_schema, invoke

pytest.importorskip("can_remote")


def _tkcli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    """tkcli in a process of its own (the environment is the test's isolated one)."""
    return subprocess.run([sys.executable, "-m", "tkcli", *args], capture_output=True,
                          text=True, timeout=timeout)


def _json(proc: subprocess.CompletedProcess[str]) -> Any:
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


@dataclass
class Server:
    proc: subprocess.Popen[str]
    url: str
    state: Path

    def stop(self, sig: int = signal.SIGTERM) -> tuple[int, str]:
        self.proc.send_signal(sig)
        _, err = self.proc.communicate(timeout=20)
        return self.proc.returncode, err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def server(isolated: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Server]:
    """`python -m tkcli sim serve --port 0` in a subprocess, on this test's own state file."""
    state = isolated / "state" / "tkcli" / "sim-state.json"
    proc = subprocess.Popen([sys.executable, "-m", "tkcli", "--sim-state", str(state),
                             "sim", "serve", "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], 30)
        assert ready, "the server printed no URL within 30 s"
        first = proc.stdout.readline()
        m = re.fullmatch(r"serving 6 simulated actuators on (ws://127\.0\.0\.1:\d+/)\n", first)
        assert m, f"unexpected first line {first!r}"
        monkeypatch.setenv("TKCLI_SIM_STATE", str(state))  # the third process: same file
        yield Server(proc, m.group(1), state)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=20)


def _eventually(check: Any, timeout: float = 30.0) -> Any:
    """Poll another process's view until it agrees (the server syncs every 50 ms); the
    bound only keeps a broken server from hanging the test."""
    deadline = time.monotonic() + timeout
    while True:
        value = check()
        if value or time.monotonic() > deadline:
            return value
        time.sleep(0.05)


def test_remote_scan_sees_the_served_bench(server: Server) -> None:
    """`scan` over the server finds the six actuators and says they are simulated."""
    proc = _tkcli("-i", "remote", "-c", server.url, "scan", "--json")
    doc = _json(proc)
    check_schema(doc)
    assert [n["node_id"] for n in doc["nodes"]] == [1, 2, 3, 4, 5, 6]
    assert all(n["fault"] is None for n in doc["nodes"])
    # nobody mistakes the served sim for hardware
    assert doc["simulated"] is True and "simulated actuators" in doc["bus"]
    human = _tkcli("-i", "remote", "-c", server.url, "scan")
    assert "SIMULATED" in human.stdout.splitlines()[0]


def test_injected_fault_reaches_remote_clients(server: Server) -> None:
    """`tkcli sim inject` from a third process: a remote `faults` decodes it (exit 8), the
    other nodes stay healthy; SIGTERM stops the server (exit 0) with the fault saved."""
    inj = _tkcli("sim", "inject", "3", "over-current")
    assert inj.returncode == 0, inj.stderr

    def faulted() -> subprocess.CompletedProcess[str] | None:
        p = _tkcli("-i", "remote", "-c", server.url, "faults", "3", "--json")
        return p if p.returncode == 8 else None

    proc = _eventually(faulted)
    assert proc is not None, "the remote client never saw the injected fault"
    assert "0x3000" in proc.stdout
    check_schema(json.loads(proc.stdout))
    healthy = _tkcli("-i", "remote", "-c", server.url, "faults", "2", "--json")
    assert healthy.returncode == 0, healthy.stderr
    check_schema(json.loads(healthy.stdout))

    code, err = server.stop(signal.SIGTERM)
    assert code == 0, err
    assert "stopped; state saved" in err
    saved = json.loads(server.state.read_text())
    node3 = next(a for a in saved["actuators"] if a["node_id"] == 3)
    assert node3["fault"] == 0x3000


def test_remote_write_reaches_the_state_file(server: Server) -> None:
    """A remote client's set-impedance shows in `tkcli sim status` of a third process;
    its document says simulated; SIGINT stops the server with exit 0."""
    w = _tkcli("-i", "remote", "-c", server.url, "set-impedance", "3", "--kp", "33.5",
               "--json")
    doc = _json(w)
    check_schema(doc)
    assert doc["simulated"] is True and "simulated actuators" in doc["bus"]
    assert doc["nodes"][0]["status"] == "applied"

    def kp() -> bool:
        d = _json(_tkcli("sim", "status", "--json"))
        a3 = next(a for a in d["actuators"] if a["node_id"] == 3)
        return bool(a3["ram"]["kp"] == 33.5)

    assert _eventually(kp)
    code, err = server.stop(signal.SIGINT)
    assert code == 0, err


def test_python_can_logger_sees_the_traffic(server: Server) -> None:
    """python-can's own logger on the server URL sees the simulated nodes' frames."""
    logger = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "remote", "-c",
                               server.url], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True)
    try:
        assert logger.stdout is not None
        ready, _, _ = select.select([logger.stdout], [], [], 30)
        assert ready
        assert "Connected to RemoteBus" in logger.stdout.readline()
        g = _tkcli("-i", "remote", "-c", server.url, "mode", "3")
        assert g.returncode == 0, g.stderr
        assert g.stdout.strip() == "position"
    finally:
        logger.send_signal(signal.SIGINT)
        out, _ = logger.communicate(timeout=20)
    assert re.search(r"ID:\s+603\s", out)  # our SDO request
    assert re.search(r"ID:\s+583\s", out)  # the actuator's answer


def test_serve_json_is_one_document(isolated: Path) -> None:
    """`sim serve --json` prints one tkcli.sim-serve/1 document once it listens, nothing
    more on stdout when it stops."""
    state = isolated / "state" / "tkcli" / "sim-state.json"
    proc = subprocess.Popen([sys.executable, "-m", "tkcli", "--sim-state", str(state),
                             "sim", "serve", "--port", "0", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stderr is not None
        out = proc.stdout
        lines: queue.Queue[str] = queue.Queue()
        reader = threading.Thread(target=lambda: [lines.put(ln) for ln in out], daemon=True)
        reader.start()
        text = ""
        while not text.endswith("}\n") or text.count("{") != text.count("}"):
            text += lines.get(timeout=30)  # a bound against a hang, not a measurement
        doc = json.loads(text)
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=20)
        reader.join(timeout=20)
        rest = "".join(lines.get() for _ in range(lines.qsize()))
        err = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert rest == ""
    check_schema(doc)
    assert doc["schema"] == "tkcli.sim-serve/1" and doc["actuator_count"] == 6
    assert doc["url"] == f"ws://127.0.0.1:{doc['port']}/" and doc["host"] == "127.0.0.1"
    assert doc["bitrate"] == 1_000_000 and doc["state_file"] == str(state)


def test_refuses_a_host_other_than_localhost() -> None:
    """--host 0.0.0.0 without --allow-remote-host is exit 2, one error line, no listener."""
    r = invoke("sim", "serve", "--host", "0.0.0.0", "--port", "0")
    assert r.exit_code == 2
    assert r.stdout == ""
    assert r.stderr.count("\n") == 1
    assert "127.0.0.1" in r.stderr and "--allow-remote-host" in r.stderr


def test_refuses_other_host_json() -> None:
    """The refusal is a JSON error document with --json."""
    r = invoke("sim", "serve", "--host", "192.168.1.10", "--json")
    assert r.exit_code == 2
    check_schema(r.json)
    assert r.json["error"]["type"] == "usage"


def test_port_in_use_is_a_bus_error() -> None:
    """A port that is taken is exit 3 with a hint at --port 0."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        r = invoke("sim", "serve", "--port", str(s.getsockname()[1]))
    assert r.exit_code == 3
    assert "--port 0" in r.stderr


def test_remote_without_server_exits_3() -> None:
    """A remote URL where no server listens is exit 3 (bus unavailable), not a traceback."""
    r = invoke("-i", "remote", "-c", f"ws://127.0.0.1:{_free_port()}/", "mode", "3", "--json")
    assert r.exit_code == 3, r.stderr
    check_schema(r.json)
    assert r.json["error"]["type"] == "bus"
    assert "Traceback" not in r.stderr


def test_unsupported_bitrate_is_usage_error() -> None:
    """--bitrate outside the TK table (250k, 500k, 1M) is exit 2 before anything listens."""
    r = invoke("sim", "serve", "--port", "0", "--bitrate", "125k")
    assert r.exit_code == 2
    assert "250k" in r.stderr and "see 'tkcli sim serve -h'" in r.stderr


def test_merge_keeps_both_sides() -> None:
    """Their changes since our last write win, ours stay, simulated time adds up."""
    from tkcli.sim.serve import merge

    base = {"bitrate": 1000000, "sim_time": 10.0, "actuators": [
        {"uid": 0, "serial": 1, "fault": 0, "ram": {"kp": 20.0, "kd": 1.5}},
        {"uid": 1, "serial": 2, "fault": 0, "ram": {"kp": 20.0, "kd": 1.5}}]}
    ours = {"bitrate": 1000000, "sim_time": 10.5, "actuators": [
        {"uid": 0, "serial": 1, "fault": 0, "ram": {"kp": 30.0, "kd": 1.5}},
        {"uid": 1, "serial": 2, "fault": 0, "ram": {"kp": 20.0, "kd": 1.5}}]}
    theirs = {"bitrate": 1000000, "sim_time": 310.0, "actuators": [
        {"uid": 0, "serial": 1, "fault": 0x3000, "ram": {"kp": 20.0, "kd": 2.0}},
        {"uid": 1, "serial": 2, "fault": 0, "ram": {"kp": 20.0, "kd": 1.5}}]}
    out = merge(base, ours, theirs)
    assert out["actuators"][0] == {"uid": 0, "serial": 1, "fault": 0x3000,
                                   "ram": {"kp": 30.0, "kd": 2.0}}
    assert out["actuators"][1] == base["actuators"][1]
    assert out["sim_time"] == pytest.approx(310.5)


def test_merge_takes_a_replaced_bench_whole() -> None:
    """`sim init` elsewhere (other actuators) replaces the served bench entirely."""
    from tkcli.sim.serve import merge

    base = {"sim_time": 1.0, "actuators": [{"uid": 0, "serial": 1, "kp": 1}]}
    ours = {"sim_time": 1.2, "actuators": [{"uid": 0, "serial": 1, "kp": 2}]}
    theirs = {"sim_time": 0.0, "actuators": [{"uid": 0, "serial": 9, "kp": 1},
                                             {"uid": 1, "serial": 10, "kp": 1}]}
    assert merge(base, ours, theirs) == theirs


def test_server_gone_mid_stream_exits_3(server: Server) -> None:
    """A client streaming when the server dies ends with exit 3 and one error line."""
    client = subprocess.Popen([sys.executable, "-m", "tkcli", "-i", "remote", "-c",
                               server.url, "monitor", "3", "--json", "--duration", "30"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert client.stdout is not None
        ready, _, _ = select.select([client.stdout], [], [], 30)
        assert ready
        sample = json.loads(client.stdout.readline())
        check_schema(sample)
        assert sample["nodes"][0]["node_id"] == 3
        server.proc.kill()
        server.proc.wait(timeout=20)
        _, err = client.communicate(timeout=20)
    finally:
        if client.poll() is None:
            client.kill()
            client.communicate()
    assert client.returncode == 3, err
    assert "Traceback" not in err
    assert err.startswith("error: ")


# -- a server in this process: the state-file sync ---------------------------------------------


class FrozenClock:
    """A tkcli.clock.Clock that stands still: the served bench's time does not drift, so
    what the sync writes depends only on what the test does."""

    def now(self) -> float:
        return 1000.0

    def sleep(self, seconds: float) -> None:
        pass

    def wait(self, cond: threading.Condition, seconds: float) -> None:
        cond.wait(max(seconds, 0.01))


@pytest.fixture
def live(isolated: Path) -> Iterator[Any]:
    """A SimServer in this process (port 0), for the state-file sync without subprocesses."""
    from tkcli.device.model import load_model
    from tkcli.sim.serve import SimServer

    path = isolated / "state" / "tkcli" / "sim-state.json"
    srv = SimServer(path, load_model(), port=0, name=f"serve-test-{os.getpid()}",
                    clock=FrozenClock())
    srv.start()
    try:
        yield srv
    finally:
        srv.stop()


def _act(srv: Any, node: int) -> Any:
    return next(a.state for a in srv.bench.actuators if a.state.node_id == node)


def test_sync_takes_in_other_processes_changes(live: Any) -> None:
    """`tkcli sim set` elsewhere reaches the live bench at the next sync, and is kept."""
    assert invoke("sim", "set", "3", "kp=40", "winding_temp=70").exit_code == 0
    live.sync()
    a3 = _act(live, 3)
    assert a3.ram["kp"] == 40.0
    assert a3.winding_temp == 70.0
    assert _act(live, 2).ram["kp"] == 20.0
    doc = json.loads(live.path.read_text())
    assert next(a for a in doc["actuators"] if a["node_id"] == 3)["ram"]["kp"] == 40.0


def test_sync_writes_live_changes_and_keeps_them_on_merge(live: Any) -> None:
    """A change in the live bench is written out, and survives a concurrent outside edit."""
    with live.bench.lock:
        _act(live, 4).ram["kd"] = 3.25  # as a remote client's SDO write would
    assert invoke("sim", "set", "5", "supply_voltage=30").exit_code == 0  # before our sync
    live.sync()
    assert _act(live, 4).ram["kd"] == 3.25
    assert _act(live, 5).supply_voltage == 30.0
    doc = json.loads(live.path.read_text())
    by_id = {a["node_id"]: a for a in doc["actuators"]}
    assert by_id[4]["ram"]["kd"] == 3.25
    assert by_id[5]["supply_voltage"] == 30.0


def test_sim_advance_elsewhere_moves_the_live_clock(live: Any) -> None:
    """`tkcli sim advance 300` from another process moves the served bench's time on."""
    before = live.bench.clock()
    assert invoke("sim", "advance", "300").exit_code == 0
    live.sync()
    assert live.bench.clock() == pytest.approx(before + 300)


def test_injected_fault_sends_emcy_on_the_served_bus(live: Any) -> None:
    """A fault injected through the state file latches with an EMCY, as on a real drive:
    the sync that takes it in sends it."""
    rec = Recorder(live.name)
    try:
        assert invoke("sim", "inject", "3", "over-current").exit_code == 0
        live.sync()
        emcy = [f for f in rec.frames if f[1] == 0x83]
    finally:
        rec.close()
    # the CiA code 0x2310, the error register, the TK code 0x3000 (DESIGN §3.2)
    assert [f[2][:5] for f in emcy] == [bytes([0x10, 0x23, 0x03, 0x00, 0x30])]
    assert _act(live, 3).fault == 0x3000


def test_idle_server_does_not_rewrite_the_file(live: Any) -> None:
    """With nothing happening, the server does not rewrite the state file on every poll."""
    live.sync()
    writes = live.writes
    for _ in range(5):
        live.sync()
    assert live.writes == writes


def test_remote_client_hears_only_nodes_at_its_bitrate(live: Any) -> None:
    """-b picks the served bitrate: at 1M the nodes answer, at 500k they are silent (exit 4)."""
    ok = invoke("-i", "remote", "-c", live.url, "-b", "1M", "mode", "3")
    assert ok.exit_code == 0, ok.stderr
    assert ok.stdout.strip() == "position"
    silent = invoke("-i", "remote", "-c", live.url, "-b", "500k", "--timeout", "0.05",
                    "mode", "3")
    assert silent.exit_code == 4
    default = invoke("-i", "remote", "-c", live.url, "mode", "3")
    assert default.exit_code == 0


def test_set_baud_all_through_the_server(live: Any) -> None:
    """`set-baud all 500k` over -i remote reopens at 500k and verifies, as with an adapter."""
    r = invoke("-i", "remote", "-c", live.url, "set-baud", "all", "500k", "--yes")
    assert r.exit_code == 0, r.stderr
    moved = invoke("-i", "remote", "-c", live.url, "-b", "500k", "mode", "3")
    assert moved.exit_code == 0, moved.stderr
    old = invoke("-i", "remote", "-c", live.url, "-b", "1M", "--timeout", "0.05",
                 "mode", "3")
    assert old.exit_code == 4


def test_busy_lock_skips_a_round_instead_of_blocking(live: Any) -> None:
    """While another process holds the state lock, the serving loop skips, never blocks."""
    from tkcli.sim import store

    results: list[bool] = []
    with store.locked(live.path):
        t = threading.Thread(target=lambda: results.append(live.sync(wait=False)))
        t.start()
        t.join(30)  # a bound against a hang, not a measurement
        assert not t.is_alive(), "sync(wait=False) blocked on the lock"
    assert results == [False]
    assert live.sync(wait=False) is True


def test_deleted_state_file_is_written_back(live: Any) -> None:
    """Removing the state file under a running server: the live bench is written back."""
    live.path.unlink()
    live.sync()
    doc = json.loads(live.path.read_text())
    assert len(doc["actuators"]) == 6
