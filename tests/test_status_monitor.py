"""tkcli status and tkcli monitor against the virtual actuator."""

from __future__ import annotations

import itertools
import json
import statistics

import pytest
from conftest import Recorder, Sim


def test_status_all_one_line_per_node(sim: Sim) -> None:
    """`status all`: a header and one line per node with NMT, drive, mode, temps, fault."""
    sim.sim("inject", "5", "over-current")
    r = sim("status", "all")
    assert r.exit_code == 0, r.stderr
    lines = r.stdout.splitlines()
    assert "SIMULATED" in lines[0]
    rows = lines[2:]
    assert [int(x.split()[0]) for x in rows] == [1, 2, 3, 4, 5, 6]
    assert "Switch On Disabled" in rows[0] and "position" in rows[0] and "none" in rows[0]
    assert "Fault" in rows[4] and "0x3000 Over-current" in rows[4]


def test_status_json_entry_per_node(sim: Sim) -> None:
    """`status all --json`: one document with one entry per node."""
    r = sim("status", "all", "--json", "--listen", "0")
    assert r.exit_code == 0
    doc = r.json
    assert isinstance(doc, dict)
    assert [n["node_id"] for n in doc["nodes"]] == [1, 2, 3, 4, 5, 6]
    n = doc["nodes"][0]
    assert n["drive_state"] == "switch_on_disabled" and n["mode_name"] == "position"
    assert n["winding_temp_c"] == 25.0 and n["fault"]["code"] == 0


def test_status_nmt_from_heartbeat(sim: Sim) -> None:
    """NMT state comes from the heartbeat: OPERATIONAL after `nmt start`."""
    sim.sim("set", "2", "heartbeat=50")
    assert sim("nmt", "start", "2").exit_code == 0
    doc = sim("status", "1-2", "--json").json
    assert isinstance(doc, dict)
    by = {n["node_id"]: n for n in doc["nodes"]}
    assert by[2]["nmt_state"] == "operational" and by[2]["nmt_source"] == "heartbeat"
    assert by[1]["nmt_state"] == "pre-operational"


def test_status_nmt_unknown_without_heartbeat(sim: Sim) -> None:
    """With heartbeats off the NMT state is '?' (null), and status does not wait."""
    sim.sim("set", "3", "heartbeat=0")
    r = sim("status", "3")
    assert r.exit_code == 0
    assert r.stdout.splitlines()[2].split()[1] == "?"
    doc = sim("status", "3", "--json").json
    assert isinstance(doc, dict)
    assert doc["nodes"][0]["nmt_state"] is None


def test_status_bad_nodes_zero_frames(sim: Sim, recorder: Recorder) -> None:
    """A bad NODES argument: exit 2, nothing sent."""
    assert sim("status", "0").exit_code == 2
    assert recorder.tool_frames() == []


def _lines(stdout: str) -> list[dict[str, object]]:
    return [json.loads(ln) for ln in stdout.splitlines()]


def test_monitor_rate_and_si_units(sim: Sim) -> None:
    """`monitor 1-3 --duration 2 --rate 50 --json`: lines at 50 Hz ±10 %, SI fields."""
    r = sim("monitor", "1-3", "--duration", "2", "--rate", "50", "--json")
    assert r.exit_code == 0, r.stderr
    samples = _lines(r.stdout)
    assert 90 <= len(samples) <= 110
    ts = [float(s["t"]) for s in samples]  # type: ignore[arg-type]
    gaps = [b - a for a, b in itertools.pairwise(ts)]
    assert 0.018 <= statistics.median(gaps) <= 0.022
    assert abs((ts[-1] - ts[0]) / (len(ts) - 1) - 0.02) <= 0.002  # no drift
    first = samples[0]["nodes"]
    assert isinstance(first, list) and [n["node_id"] for n in first] == [1, 2, 3]
    j = first[0]
    for key in ("position", "velocity", "torque", "temperature", "mode", "fault_code"):
        assert key in j
    assert isinstance(j["position"], float) and j["temperature"] == 25.0
    assert j["mode"] == 8 and j["fault_code"] == 0


def test_monitor_position_converges_to_theta_ref(sim: Sim) -> None:
    """Node 2 enabled in impedance mode, θ_ref moved to 1.0: its position converges."""
    sim.sim("set", "2", "enabled=true", "control_mode=32")
    sim.sim("set", "2", "theta_ref=1.0")
    r = sim("monitor", "2", "--duration", "1", "--rate", "50", "--json")
    assert r.exit_code == 0, r.stderr
    pos = [s["nodes"][0]["position"] for s in _lines(r.stdout)]  # type: ignore[index]
    assert abs(pos[0] - 1.0) > 0.5  # it starts away from θ_ref
    assert all(abs(p - 1.0) < 0.01 for p in pos[-10:])
    last = _lines(r.stdout)[-1]["nodes"][0]  # type: ignore[index]
    assert last["mode_name"] == "impedance"


def test_monitor_csv_has_header(sim: Sim) -> None:
    """--csv: a header line with units, then one row per node per sample."""
    r = sim("monitor", "1-2", "--duration", "0.2", "--rate", "20", "--csv")
    assert r.exit_code == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == ("t_s,seq,node_id,position_rad,velocity_rad_s,torque_nm,"
                        "temperature_c,housing_temperature_c,mode,fault_code")
    assert len(lines) == 1 + 2 * 4
    assert lines[1].split(",")[2] == "1" and lines[2].split(",")[2] == "2"


@pytest.mark.parametrize("args", [("1-3", "--rate", "0"), ("1-3", "--duration", "0"),
                                  ("999",), ("1", "--csv", "--json")])
def test_monitor_bad_input_zero_frames(sim: Sim, recorder: Recorder,
                                       args: tuple[str, ...]) -> None:
    """Bad rate, duration, nodes or format: exit 2, one line, zero frames."""
    r = sim("monitor", *args)
    assert r.exit_code == 2
    assert r.stderr.count("\n") == 1
    assert recorder.tool_frames() == []


def test_monitor_ctrl_c_is_a_clean_end(sim: Sim, monkeypatch: pytest.MonkeyPatch) -> None:
    """Ctrl-C ends the stream: the samples so far stay, a summary on stderr, exit 0."""
    from tkcli.ops import monitor as ops

    real = ops.read_sample
    calls = {"n": 0}

    def read(*args: object, **kwargs: object) -> object:
        calls["n"] += 1
        if calls["n"] > 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(ops, "read_sample", read)
    r = sim("monitor", "1", "--rate", "100")
    assert r.exit_code == 0
    assert len(r.stdout.splitlines()) == 3
    assert "monitor interrupted: 3 sample(s)" in r.stderr


def test_monitor_shows_fault_code(sim: Sim) -> None:
    """A latched fault appears as fault_code in the samples."""
    sim.sim("inject", "1", "encoder")
    r = sim("monitor", "1", "--duration", "0.1", "--rate", "20", "--json")
    s = _lines(r.stdout)[0]["nodes"][0]  # type: ignore[index]
    assert s["fault_code"] == 0x4000 and s["fault_hex"] == "0x4000"


def test_status_stopped_node_from_heartbeat(sim: Sim) -> None:
    """A STOPPED node answers no SDO, but its heartbeat says 'stopped': shown, exit 0."""
    sim.sim("set", "3", "heartbeat=50")
    assert sim("nmt", "stop", "3").exit_code == 0
    r = sim("--timeout", "0.05", "status", "3")
    assert r.exit_code == 0, r.stderr
    row = r.stdout.splitlines()[2]
    assert row.split()[1] == "stopped" and "no answer (no SDO in STOPPED)" in row
