"""Ctrl-C at any moment (DESIGN §7, issue 10): real processes, a real SIGINT.

Four jobs that change the bench run as subprocesses (``python -m tkcli``, the entry point a
user runs), each interrupted at delays spread over its own measured duration, from 50 ms
on. Every run exits 130 or 0, never prints a traceback, prints one JSON document whose
per-node account matches the sim's state afterwards, and leaves every node reachable at
one known ID and bitrate.

The delays are fractions of the job's duration measured in the same test (no assumption
about the machine's speed), and both outcomes (interrupted, finished) are accepted. The
interpreter's own start-up (before tkcli's first line runs) is Python's, not tkcli's: the
child is started with SIGINT blocked, so a signal sent that early waits for tkcli's
handler, which takes it as soon as it is installed.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from conftest import Sim, check_schema, invoke

# of the shorter of two uninterrupted runs (the first of a process is often the slowest):
# 50 ms (start-up imports), then spread over planning, the run, rendering and exit
FRACTIONS = (0.0, 0.4, 0.55, 0.7, 0.85)
BASELINE = 2  # uninterrupted runs per job
RUNS = len(FRACTIONS)  # interrupted runs per job (4 jobs: 20, plus the baselines)
LATENCY_MS = 15  # per SDO answer: the job's run phase lasts long enough to be hit


@dataclass
class Run:
    delay: float | None
    code: int
    stdout: str
    stderr: str
    elapsed: float


def _spawn(state: Path, args: list[str], delay: float | None) -> Run:
    """One ``tkcli`` process, SIGINT after ``delay`` s (None: none)."""
    cmd = [sys.executable, "-m", "tkcli", "--sim-state", str(state), "-i", "sim", "--json",
           *args]
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        start = time.monotonic()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)
    if delay is not None:
        try:
            proc.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    return Run(delay, proc.returncode, out, err, time.monotonic() - start)


def _state(path: Path) -> list[dict[str, Any]]:
    return list(json.loads(path.read_text())["actuators"])


def _by_serial(path: Path) -> dict[int, dict[str, Any]]:
    return {a["serial"]: a for a in _state(path)}


_INVOKE = threading.Lock()  # the CLI in this process swaps sys.stdout: one at a time


def _fresh(state: Path, *setup: tuple[str, ...]) -> None:
    for args in (("sim", "init"), ("sim", "set", "1-6", f"latency_ms={LATENCY_MS}"), *setup):
        with _INVOKE:
            r = invoke("--sim-state", str(state), *args)
        assert r.exit_code == 0, r.stderr


def _document(run: Run) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """The one JSON document, and the job's result in it (None: stopped before the job)."""
    doc = json.loads(run.stdout)
    check_schema(doc)
    if run.code == 0:
        return doc, doc
    assert doc["error"]["type"] == "interrupted", doc
    return doc, doc["error"].get("result")


def _reachable(state: Path) -> None:
    """One bitrate for all, distinct IDs, and what is active is what a reset keeps."""
    acts = _state(state)
    assert len({a["baud"] for a in acts}) == 1, acts
    assert len({a["node_id"] for a in acts}) == len(acts)
    for a in acts:
        assert a["eeprom"]["node_id"] == a["node_id"], a
        assert a["eeprom"]["baud"] == a["baud"], a


# -- what each job's account must say about the bench -----------------------------------------


def _check_baud(state: Path, before: dict[int, dict[str, Any]],
                result: dict[str, Any] | None) -> None:
    now = _by_serial(state)
    if result is None:
        assert all(a["baud"] == 2 for a in now.values())
        return
    for n in result["nodes"]:
        moved = n["verified"] or n["reset_sent"]
        assert now[n["serial"]]["baud"] == (1 if moved else 2), (n, now[n["serial"]])


def _check_node_id(state: Path, before: dict[int, dict[str, Any]],
                   result: dict[str, Any] | None) -> None:
    serial = next(s for s, a in before.items() if a["node_id"] == 1)
    a = _by_serial(state)[serial]
    moved = result is not None and (result["verified"] or result["reset_sent"])
    assert a["node_id"] == (9 if moved else 1), (result, a)


def _check_apply(state: Path, before: dict[int, dict[str, Any]],
                 result: dict[str, Any] | None) -> None:
    now = _by_serial(state)
    if result is None:
        for s, a in now.items():
            assert a["ram"] == before[s]["ram"] and a["eeprom"] == before[s]["eeprom"]
        return
    for o in result["nodes"]:
        a = now[o["serial"]]
        for c in o["changes"]:
            expected = c["value"] if c["written"] else c["before"]
            assert a["ram"][c["param"]] == pytest.approx(expected, rel=1e-6), (o, a["ram"])
            kept = c["value"] if c["written"] and o["saved"] else c["before"]
            assert a["eeprom"][c["param"]] == pytest.approx(kept, rel=1e-6), (o, a["eeprom"])


def _check_clear(state: Path, before: dict[int, dict[str, Any]],
                 result: dict[str, Any] | None) -> None:
    now = _by_serial(state)
    if result is None:
        assert all(a["drive_state"] == "fault" for a in now.values())
        return
    for o in result["nodes"]:
        faulted = now[o["serial"]]["drive_state"] == "fault"
        if o["status"] == "cleared":
            assert not faulted, o
        elif o["status"] == "still_present" or not o["controlwords"]:
            assert faulted, o  # nothing that clears a fault was sent
        elif o["drive_state"] is not None:
            # interrupted after a write: the state it reports was read after the writes
            assert faulted == (o["drive_state"] == "fault"), o


BUS_FILE = """format: tkcli-bus
version: 1
nodes:
""" + "".join(f"""  {n}:
    impedance:
      kp: {30 + n}.0
      kd: 2.5
""" for n in range(1, 7))


@dataclass(frozen=True)
class Job:
    name: str
    args: tuple[str, ...]
    setup: tuple[tuple[str, ...], ...]
    check: Callable[[Path, dict[int, dict[str, Any]], dict[str, Any] | None], None]


JOBS = [
    Job("set-baud", ("set-baud", "all", "500k", "--yes"), (), _check_baud),
    Job("set-node-id", ("set-node-id", "1", "9", "--yes"), (), _check_node_id),
    Job("apply", ("apply", "{file}", "--yes", "--save"), (), _check_apply),
    Job("faults-clear", ("faults", "all", "--clear"),
        (("sim", "inject", "1-6", "fieldbus-timeout"),), _check_clear),
]


def _campaign(job: Job, base: Path) -> list[str]:
    """Uninterrupted runs (their duration spreads the delays), then RUNS interrupted runs;
    the problems found, as text."""
    state = base / f"{job.name}.json"
    bus_file = base / "arm.yaml"
    args = [a.replace("{file}", str(bus_file)) for a in job.args]
    problems: list[str] = []
    runs: list[Run] = []
    for i in range(BASELINE + RUNS):
        _fresh(state, *job.setup)
        before = _by_serial(state)
        delay = None if i < BASELINE else max(
            0.05, min(r.elapsed for r in runs[:BASELINE]) * FRACTIONS[i - BASELINE])
        run = _spawn(state, args, delay)
        runs.append(run)
        where = f"{job.name}, SIGINT at {delay}: exit {run.code}"
        try:
            assert "Traceback" not in run.stderr + run.stdout, run.stderr
            assert run.code in ((0,) if delay is None else (0, 130)), run.stderr
            _doc, result = _document(run)
            job.check(state, before, result)
            _reachable(state)
            if run.code == 130:
                assert run.stderr.strip(), "an interrupt says what was done"
        except AssertionError as exc:
            problems.append(f"{where}: {exc}\n{run.stderr[-2000:]}")
    return problems


def test_sigint_at_spread_delays_is_exit_130_or_0_with_a_true_account(tmp_path: Path) -> None:
    """SIGINT into set-baud all, set-node-id, apply --save and faults --clear at spread
    delays: 130 or 0, no traceback, a per-node account that matches the bench, every node
    at one known ID and bitrate. The four jobs run side by side (own state files)."""
    (tmp_path / "arm.yaml").write_text(BUS_FILE)
    found: dict[str, list[str]] = {}

    def work(job: Job) -> None:
        found[job.name] = _campaign(job, tmp_path)

    threads = [threading.Thread(target=work, args=(job,)) for job in JOBS]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    problems = [p for job in JOBS for p in found.get(job.name, ["did not run"])]
    assert problems == []


def test_interrupt_after_the_first_controlword_reports_the_state_read_after_it(sim: Sim) \
        -> None:
    """A fieldbus-timeout fault is reset by any controlword write (the firmware reference):
    a Ctrl-C right after `0x6040 = 0x0000` leaves node 3 cleared, and its account says so
    (the statusword is read again, not the one from before the write)."""
    import threading

    from tkcli.ops import fault_reset
    from tkcli.ops.job import Event, JobContext

    assert sim.sim("inject", "3", "fieldbus-timeout").exit_code == 0
    stop = threading.Event()

    def events(event: Event) -> None:
        if "0x6040 = 0x0000" in event.text:
            stop.set()

    with sim.link() as link:
        plan = fault_reset.plan(link, [3])
        result = fault_reset.run(link, plan, JobContext(events=events, stop=stop))
    (node,) = result.nodes
    assert node.sent[0] == 0x0000
    assert sim.node(3)["drive_state"] != "fault"
    assert node.status == "cleared", node.message
    assert "the 0x0000 write cleared it" in node.message
