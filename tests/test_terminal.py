"""On a terminal (a pseudo-terminal here): progress for long jobs, one line per node at the
end, and NO_COLOR honoured everywhere, the live monitor included (DESIGN §6)."""

from __future__ import annotations

import os
import pty
import select
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from conftest import Sim

ESC = b"\x1b"


@dataclass
class Screen:
    code: int
    stdout: bytes
    stderr: bytes


def _terminal(sim: Sim, *args: str, env: dict[str, str] | None = None,
              answers: tuple[bytes, ...] = ()) -> Screen:
    """The CLI in a subprocess whose stdin, stdout and stderr are terminals (stdout and
    stderr two of their own, so the test can tell them apart); each confirmation it asks
    for (on stderr) gets the next of ``answers`` typed in."""
    out_m, out_s = pty.openpty()
    err_m, err_s = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "tkcli", "-i", "sim", "-c", sim.channel,
                             *args], stdin=out_s, stdout=out_s, stderr=err_s,
                            env={**os.environ, "COLUMNS": "120", **(env or {})})
    os.close(out_s)
    os.close(err_s)
    got = {out_m: b"", err_m: b""}
    pending = list(answers)
    open_fds = [out_m, err_m]
    while open_fds:
        ready, _, _ = select.select(open_fds, [], [], 60)
        assert ready, "the command went silent for a minute"
        for fd in ready:
            try:
                chunk = os.read(fd, 65536)
            except OSError:  # EIO: the other side is closed
                chunk = b""
            if chunk:
                got[fd] += chunk
                asked = got[err_m].count(b"[y/N]")
                if fd == err_m and asked > len(answers) - len(pending):
                    os.write(out_m, pending.pop(0) + b"\n")
            else:
                open_fds.remove(fd)
                os.close(fd)
    return Screen(proc.wait(timeout=60), got[out_m], got[err_m])


def test_progress_of_a_long_job_on_a_terminal(sim: Sim) -> None:
    """`info` of a slow node (25 ms per answer, about 30 transactions, so well over the
    half second after which progress shows) shows rich progress on stderr while it runs,
    erases it, and prints the result."""
    sim.set("1", "latency_ms=25")
    screen = _terminal(sim, "info", "1")
    assert screen.code == 0, screen.stderr
    assert b"tkcli info" in screen.stderr  # the progress display
    assert ESC in screen.stderr  # drawn by rich: cursor control, colour
    assert b"24110005" in screen.stdout  # its serial, in the result
    assert b"tkcli info" not in screen.stdout


def test_no_progress_with_no_color_or_json(sim: Sim) -> None:
    sim.set("1", "latency_ms=25")
    plain = _terminal(sim, "info", "1", env={"NO_COLOR": "1"})
    assert plain.code == 0
    assert plain.stderr == b""
    assert ESC not in plain.stdout
    as_json = _terminal(sim, "info", "1", "--json")
    assert as_json.code == 0
    assert as_json.stderr == b""


def test_apply_on_a_terminal_reports_each_node_once(sim: Sim) -> None:
    """Progress counts the nodes; the outcome of each is printed once, by the result (was
    twice: a progress line, then the result)."""
    sim.set("1-3", "latency_ms=60")
    screen = _terminal(sim, "apply", "soft", "--nodes", "1-3", "--yes", "--save")
    assert screen.code == 0, screen.stderr
    out = screen.stdout.decode()
    for n in (1, 2, 3):
        assert out.count(f"node {n}: applied") == 1
        assert f"node {n}: applied".encode() not in screen.stderr
    assert b"node(s) done" in screen.stderr


def test_live_monitor_honours_no_color(sim: Sim) -> None:
    """NO_COLOR on a terminal: plain rows, no escape codes at all (the live table draws
    boxes and bold otherwise)."""
    args = ("monitor", "1-2", "--rate", "20", "--duration", "0.3")
    live = _terminal(sim, *args)
    assert live.code == 0
    assert ESC in live.stdout
    plain = _terminal(sim, *args, env={"NO_COLOR": "1"})
    assert plain.code == 0, plain.stderr
    assert ESC not in plain.stdout and ESC not in plain.stderr
    rows = plain.stdout.decode().splitlines()
    assert "position rad" in rows[1] and "│" not in plain.stdout.decode()
    assert any(r.split()[2:3] == ["2"] for r in rows[2:])  # a row of node 2


def test_no_color_everywhere_on_a_terminal(sim: Sim) -> None:
    """scan, faults (a table, a fault) and a dry run print no escape code with NO_COLOR."""
    sim.sim("inject", "3", "over-current")
    for args in (("scan",), ("faults", "all"), ("set", "3", "kp=3", "--dry-run")):
        screen = _terminal(sim, *args, env={"NO_COLOR": "1"})
        assert ESC not in screen.stdout + screen.stderr, args


def test_batch_lines_ask_on_a_terminal_as_alone(sim: Sim, tmp_path: Path) -> None:
    """From a file on a terminal each line that asks asks; 'n' cancels that line (exit 2)
    and stops the batch, as the command alone would have stopped a script."""
    script = tmp_path / "steps.tk"
    script.write_text("set-impedance 1-2 --kp 30\nmode 1-2 torque\nset 3 kp=33\n")
    screen = _terminal(sim, "batch", str(script), answers=(b"y", b"n"))
    assert screen.code == 2, screen.stderr
    assert screen.stderr.count(b"[y/N]") == 2
    assert b"cancelled; nothing was changed" in screen.stderr
    assert sim.node(1)["ram"]["kp"] == 30.0
    assert sim.node(1)["ram"]["control_mode"] == 8  # still position
    assert sim.node(3)["ram"]["kp"] == 20.0  # line 3 did not run
