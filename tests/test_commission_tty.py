"""On a terminal, `tkcli commission` asks for each actuator and waits for its boot-up on the
factory ID, while the bench's actuators are plugged in from another process.

The bench is served by `tkcli sim serve` (the state file is shared with `tkcli sim plug`,
which a running `-i sim` session would lock), commission runs in a pseudo-terminal over
python-can-remote, and the test plugs one actuator each time the prompt appears.
"""

from __future__ import annotations

import json
import os
import pty
import re
import select
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import check_schema, invoke

pytest.importorskip("can_remote")

THREE = """\
tkcli-robot: 1
name: three
bus: {bitrate: 500k}
factory: {node_id: 1, bitrate: 1M}
defaults: {mode: impedance, heartbeat: 250}
joints:
  base:  {node_id: 1, model: TK-A80}
  upper: {node_id: 2, model: TK-A80}
  fore:  {node_id: 3, model: TK-A80}
"""
PROMPT = b"connect the next actuator"
LIMIT = 60.0  # s: only so that a broken run cannot hang the suite


class Terminal:
    """The master side of a pseudo-terminal, read as the output arrives."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.seen = b""

    def read_until(self, done: object, what: str) -> None:
        deadline = time.monotonic() + LIMIT
        while not done(self.seen):  # type: ignore[operator]
            left = deadline - time.monotonic()
            assert left > 0, f"no {what} in {LIMIT:g} s; the terminal showed:\n" + \
                self.seen.decode(errors="replace")
            ready, _, _ = select.select([self.fd], [], [], min(left, 1.0))
            if ready and not self.read_once():
                break

    def read_once(self) -> bool:
        try:
            chunk = os.read(self.fd, 4096)
        except OSError:  # the child closed the terminal
            return False
        self.seen += chunk
        return bool(chunk)

    def write(self, text: str) -> None:
        os.write(self.fd, text.encode())


def test_on_a_terminal_commission_asks_for_each_joint_and_waits_for_it(
        isolated: Path, tmp_path: Path) -> None:
    state = isolated / "state" / "tkcli" / "sim-state.json"
    assert invoke("sim", "init", "--factory", "3", "--unplugged").exit_code == 0
    (tmp_path / "three.yaml").write_text(THREE, encoding="utf-8")
    env = dict(os.environ, TKCLI_SIM_STATE=str(state))
    server = subprocess.Popen([sys.executable, "-m", "tkcli", "sim", "serve", "--port", "0"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=env)
    master, slave = pty.openpty()
    proc = None
    try:
        assert server.stdout is not None
        ready, _, _ = select.select([server.stdout], [], [], LIMIT)
        assert ready, "sim serve printed no URL"
        url = re.search(r"ws://127\.0\.0\.1:\d+/", server.stdout.readline())
        assert url is not None
        proc = subprocess.Popen([sys.executable, "-m", "tkcli", "-i", "remote", "-c",
                                 url.group(0), "commission", "three.yaml"],
                                stdin=slave, stdout=slave, stderr=slave, env=env,
                                cwd=tmp_path, close_fds=True)
        os.close(slave)
        term = Terminal(master)
        term.read_until(lambda b: b"[y/N]" in b, "confirmation")
        term.write("y\n")
        for i in range(3):
            term.read_until(lambda b, n=i + 1: b.count(PROMPT) >= n, f"prompt {i + 1}")
            r = invoke("sim", "plug", "--next")
            assert r.exit_code == 0, r.stderr
        term.read_until(lambda b: b"commissioned" in b and b"record:" in b, "the end")
        while term.read_once():
            pass
        assert proc.wait(timeout=LIMIT) == 0, term.seen.decode(errors="replace")
    finally:
        os.close(master)
        if proc is not None and proc.poll() is None:
            proc.kill()
        server.terminate()
        server.communicate(timeout=LIMIT)
    text = term.seen.decode(errors="replace")
    assert text.count("connect the next actuator") == 3
    assert "waiting for its boot-up or heartbeat on node ID 1" in text
    (record,) = (tmp_path / "records").glob("*.json")
    doc = json.loads(record.read_text(encoding="utf-8"))
    check_schema(doc)
    assert doc["status"] == "commissioned" and doc["mode"] == "interactive"
    # the joint of the factory ID last: the third actuator simply stays at node ID 1
    kinds = {j["name"]: j["assigned_by"] for j in doc["joints"]}
    assert kinds == {"base": "claim", "upper": "set-node-id", "fore": "set-node-id"}
    r = invoke("sim", "status", "--json")
    nodes = sorted((a["node_id"], a["baud"]) for a in r.json["actuators"])
    assert nodes == [(1, 1), (2, 1), (3, 1)]
    assert all(a["enable_count"] == 0 for a in r.json["actuators"])
