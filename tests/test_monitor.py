"""tkcli monitor against the virtual actuator: samples in SI units, CSV, the stream's end."""

from __future__ import annotations

import json
import os
import selectors
import signal
import struct
import subprocess
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest
from conftest import FOREIGN_ID, Foreign, Recorder, Sim, check_schema

from tkcli.device.model import load_model

MODEL = load_model(None)


def _lines(stdout: str) -> list[dict[str, Any]]:
    """A JSON stream: every line one document that validates against its schema."""
    out = []
    for line in stdout.splitlines():
        doc = json.loads(line)
        check_schema(doc)
        out.append(doc)
    return out


@contextmanager
def _bus(sim: Sim) -> Iterator[Any]:
    """The library's link to this test's sim (as `tkcli -i sim -c CHANNEL` opens it)."""
    from tkcli import bus as connect

    config = connect.resolve("sim", sim.channel, environ={})
    with connect.open_link(config, MODEL, sim_state=sim.state) as link:
        yield link


def test_monitor_samples_in_si_units(sim: Sim) -> None:
    """`monitor 1-3 --json`: one document per sample per line, the JointState fields in SI
    units under the keys every command shares."""
    r = sim("monitor", "1-3", "--duration", "0.5", "--rate", "20", "--json")
    assert r.exit_code == 0, r.stderr
    samples = _lines(r.stdout)
    # the schedule has 10 slots in 0.5 s; a loaded machine may skip some, never add any
    assert 1 <= len(samples) <= 10
    assert [s["seq"] for s in samples] == list(range(len(samples)))
    ts = [s["t"] for s in samples]
    assert ts == sorted(ts)
    s = samples[0]
    assert s["schema"] == "tkcli.monitor/1" and s["simulated"] is True
    assert [n["node_id"] for n in s["nodes"]] == [1, 2, 3]
    j = s["nodes"][0]
    assert j == {"node_id": 1, "position_rad": 0.0, "velocity_rad_s": 0.0, "torque_nm": 0.0,
                 "winding_temp_c": 25.0, "housing_temp_c": 25.0, "control_mode": "position",
                 "control_mode_value": 8, "faulted": False, "fault": None, "error": None}
    assert "monitor done:" in r.stderr


def test_monitor_follows_the_joint(sim: Sim) -> None:
    """Node 2 enabled in impedance mode with θ_ref = 1.0: monitor shows it away from θ_ref,
    and at θ_ref once the sim has run (the sim's clock advanced, not the test's).

    τ_sat = 0.01 Nm holds the joint to a crawl (0.05 rad/s against its damping), so it is
    still far from θ_ref however long a busy machine takes to start the monitor."""
    sim.set(2, "control_mode=32", "theta_ref=1.0", "tau_sat=0.01")
    sim.set(2, "enabled=true")
    r = sim("monitor", "2", "--duration", "0.1", "--rate", "20", "--json")
    assert r.exit_code == 0, r.stderr
    first = _lines(r.stdout)[0]["nodes"][0]
    assert abs(first["position_rad"] - 1.0) > 0.5
    assert first["control_mode"] == "impedance" and first["control_mode_value"] == 32
    sim.set(2, "tau_sat=80")
    sim.sim("advance", "20")
    r = sim("monitor", "2", "--duration", "0.1", "--rate", "20", "--json")
    last = _lines(r.stdout)[-1]["nodes"][0]
    assert last["position_rad"] == pytest.approx(1.0, abs=0.01)


def test_monitor_csv_has_header(sim: Sim) -> None:
    """--csv: a header line with units, then one row per node per sample."""
    r = sim("monitor", "1-2", "--duration", "0.2", "--rate", "20", "--csv")
    assert r.exit_code == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == ("t_s,seq,node_id,position_rad,velocity_rad_s,torque_nm,"
                        "winding_temp_c,housing_temp_c,control_mode,control_mode_value,"
                        "faulted,fault_code,fault_hex")
    rows = [ln.split(",") for ln in lines[1:]]
    assert rows and len(rows) % 2 == 0 and len(rows) <= 2 * 4
    assert [r[2] for r in rows[:2]] == ["1", "2"]
    assert rows[0][3:] == ["0.0", "0.0", "0.0", "25.0", "25.0", "position", "8", "false",
                           "0", "0x0000"]


@pytest.mark.parametrize("args", [("1-3", "--rate", "0"), ("1-3", "--rate", "nan"),
                                  ("1-3", "--rate", "501"), ("1-3", "--duration", "0"),
                                  ("1-3", "--duration", "inf"), ("999",),
                                  ("1", "--csv", "--json")])
def test_monitor_bad_input_zero_frames(sim: Sim, recorder: Recorder,
                                       args: tuple[str, ...]) -> None:
    """Bad rate, duration, nodes or format: exit 2, one line, zero frames."""
    r = sim("monitor", *args)
    assert r.exit_code == 2
    assert r.stderr.count("\n") == 1
    assert recorder.tool_frames() == []


def test_monitor_shows_the_active_fault(sim: Sim) -> None:
    sim.sim("inject", "1", "encoder")
    r = sim("monitor", "1", "--duration", "0.1", "--rate", "20", "--json")
    assert r.exit_code == 0, r.stderr
    s = _lines(r.stdout)[0]["nodes"][0]
    assert s["faulted"] is True and s["fault"]["hex"] == "0x4000"
    assert s["fault"]["name"] == "Encoder fault"


def test_monitor_stop_event_ends_the_stream(sim: Sim) -> None:
    """The job's stop event (what Ctrl-C sets) ends the stream after the sample in hand;
    the Result counts what was sampled and is a success."""
    from tkcli.ops import monitor
    from tkcli.ops.job import JobContext

    stop = threading.Event()
    seen = []
    with _bus(sim) as link:
        plan = monitor.plan(link, [1, 2], rate=100)
        stream = monitor.run(link, plan, JobContext(stop=stop))
        for sample in stream:
            seen.append(sample)
            if len(seen) == 3:
                stop.set()
    result = stream.result
    assert len(seen) == 3 and result.samples == 3
    assert result.interrupted and result.failure() is None
    assert result.answered == {1, 2}
    assert [j.node_id for j in seen[0].joints] == [1, 2]


def test_monitor_ctrl_c_is_a_clean_end(sim: Sim) -> None:
    """Ctrl-C (SIGINT to a real process) ends the stream: the samples so far stay, a
    summary on stderr, exit 0."""
    assert sim.sim("init").exit_code == 0
    proc = subprocess.Popen([sys.executable, "-m", "tkcli", "--sim-state", str(sim.state),
                             "-i", "sim", "-c", sim.channel, "monitor", "1", "--rate", "20",
                             "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=dict(os.environ))
    try:
        assert proc.stdout is not None
        sel = selectors.DefaultSelector()
        sel.register(proc.stdout, selectors.EVENT_READ)
        assert sel.select(timeout=60), "no sample within 60 s"
        sel.close()
        first = proc.stdout.readline()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "monitor interrupted:" in err and "Traceback" not in err
    samples = _lines(first + out)
    assert samples and samples[0]["nodes"][0]["node_id"] == 1


def test_monitor_absent_node(sim: Sim) -> None:
    """A named node that does not answer: the others are sampled, exit 7; alone, exit 4."""
    r = sim("--timeout", "0.05", "monitor", "3,9", "--duration", "0.2", "--rate", "10",
            "--json")
    assert r.exit_code == 7, r.stderr
    assert "node(s) 9 never answered" in r.stderr
    assert {n["node_id"] for s in _lines(r.stdout) for n in s["nodes"]} == {3}
    r = sim("--timeout", "0.05", "monitor", "9", "--duration", "0.2")
    assert r.exit_code == 4


def test_monitor_reads_tk_objects_only_on_tk_nodes(sim: Sim, recorder: Recorder,
                                                  foreign: Foreign) -> None:
    r = sim("monitor", "all", "--duration", "0.1", "--json")
    assert r.exit_code == 0, r.stderr
    assert {n["node_id"] for s in _lines(r.stdout) for n in s["nodes"]} == set(range(1, 7))
    seen = {struct.unpack_from("<H", d, 1)[0] for _, _, d in recorder.requests(FOREIGN_ID)}
    assert seen <= {0x1000, 0x1018}
    r = sim("monitor", FOREIGN_ID, "--duration", "0.1")
    assert r.exit_code == 9
    assert f"node {FOREIGN_ID} is not a TK actuator" in r.stderr


def test_monitor_shared_id_is_refused(sim: Sim) -> None:
    assert sim.sim("init", "--duplicate", "3").exit_code == 0
    r = sim("monitor", "3", "--duration", "0.1")
    assert r.exit_code == 9
    assert "node ID 3 is answered by 2 devices" in r.stderr
