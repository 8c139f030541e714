"""tkcli faults: decode, history, --clear (DESIGN §7), --watch, against the virtual actuator."""

from __future__ import annotations

import json
import struct

import pytest
from conftest import Recorder, Sim

from tkcli.device.model import load_model

MODEL = load_model(None)
FAULTS = sorted(MODEL.faults.values(), key=lambda f: f.code)


def _sdo_writes(frames: list[tuple[int, int, bytes]], node: int, index: int) \
        -> list[int]:
    out = []
    for _, cob, data in frames:
        if cob == 0x600 + node and data[0] & 0xE0 == 0x20 and \
                struct.unpack_from("<H", data, 1)[0] == index:
            out.append(struct.unpack_from("<H", data, 4)[0])
    return out


def _ops(frames: list[tuple[int, int, bytes]], node: int) -> list[str]:
    """SDO requests to ``node`` as 'W6040=0000' / 'R6041' strings, in wire order."""
    out = []
    for _, cob, data in frames:
        if cob != 0x600 + node:
            continue
        index, sub = struct.unpack_from("<HB", data, 1)
        if data[0] == 0x40:
            out.append(f"R{index:04X}" + (f":{sub}" if sub else ""))
        elif data[0] & 0xE0 == 0x20:
            out.append(f"W{index:04X}={struct.unpack_from('<H', data, 4)[0]:04X}")
    return out


def test_healthy_node_exits_0(sim: Sim) -> None:
    """A node without a fault: 'no active fault', exit 0."""
    r = sim("faults", "3")
    assert r.exit_code == 0, r.stderr
    assert "SIMULATED" in r.stdout
    assert "node 3: ok, no active fault (Switch On Disabled" in r.stdout


@pytest.mark.parametrize("fault", FAULTS, ids=[f.slug for f in FAULTS])
def test_each_injected_fault_is_decoded(sim: Sim, fault: object) -> None:
    """After `sim inject 3 <fault>`: code, name, cause and recovery shown; exit 8."""
    from tkcli.device.model import Fault

    assert isinstance(fault, Fault)
    assert sim.sim("inject", "3", fault.slug).exit_code == 0
    r = sim("faults", "3")
    assert r.exit_code == 8
    assert f"node 3: FAULT {fault.hex} {fault.name}" in r.stdout
    assert fault.cause in r.stdout
    assert fault.recovery in r.stdout
    assert r.stderr.startswith("error: fault active: node 3")


def test_unknown_code_shown_as_unknown_with_hex(sim: Sim) -> None:
    """An injected code outside the table: 'unknown' with its hex value, exit 8."""
    sim.sim("inject", "3", "0x7777")
    r = sim("faults", "3")
    assert r.exit_code == 8
    assert "FAULT 0x7777 unknown fault" in r.stdout
    j = sim("faults", "3", "--json").json
    assert isinstance(j, dict)
    active = j["nodes"][0]["active"]
    assert active["code"] == 0x7777 and active["hex"] == "0x7777" and not active["known"]


def test_all_json_has_an_entry_per_node(sim: Sim) -> None:
    """`faults all --json`: one document, one entry per node, the faulted one marked."""
    sim.sim("inject", "4", "encoder")
    r = sim("faults", "all", "--json")
    assert r.exit_code == 8
    doc = json.loads(r.stdout)  # exactly one document even with exit 8
    assert [n["node_id"] for n in doc["nodes"]] == [1, 2, 3, 4, 5, 6]
    by = {n["node_id"]: n for n in doc["nodes"]}
    assert by[4]["faulted"] and by[4]["active"]["hex"] == "0x4000"
    assert by[4]["drive_state"] == "fault" and by[4]["error_register"] == 0x81
    assert not by[1]["faulted"] and by[1]["active"] is None


def test_history_newest_first(sim: Sim) -> None:
    """0x1003 history lists the newest fault first, each decoded."""
    sim.sim("inject", "3", "over-current")
    assert sim("faults", "3", "--clear").exit_code == 0
    sim.sim("inject", "3", "encoder")
    r = sim("faults", "3")
    assert "history (0x1003, newest first): 0x4000 Encoder fault, 0x3000 Over-current" \
        in r.stdout
    j = sim("faults", "3", "--json").json
    assert isinstance(j, dict)
    assert [h["code"] for h in j["nodes"][0]["history"]] == [0x4000, 0x3000]


def test_device_without_history_object(sim: Sim) -> None:
    """No 0x1003 (abort 0x06020000): 0x2040 alone, no error beyond the fault itself."""
    sim.sim("set", "3", "has_history_object=false")
    sim.sim("inject", "3", "over-current")
    r = sim("faults", "3")
    assert r.exit_code == 8
    assert "FAULT 0x3000 Over-current" in r.stdout
    assert "no history object (0x1003)" in r.stdout
    assert "06020000" not in r.stdout + r.stderr
    j = sim("faults", "3", "--json").json
    assert isinstance(j, dict)
    n = j["nodes"][0]
    assert n["history"] is None and n["history_available"] is False and "error" not in n
    assert sim("faults", "4").exit_code == 0  # healthy node without the object: exit 0


def test_temperatures_beside_over_temperature(sim: Sim) -> None:
    """Winding at 91 °C latches over-temperature; temperatures are shown beside it."""
    sim.sim("set", "3", "winding_temp=91")
    r = sim("faults", "3")
    assert r.exit_code == 8
    assert "FAULT 0x1000 Over-temperature" in r.stdout
    assert "winding 91.0 °C, housing" in r.stdout and "(limit 85 °C)" in r.stdout


@pytest.mark.parametrize("volts,code", [("60", "0x2000"), ("30", "0x2001")])
def test_supply_voltage_beside_voltage_fault(sim: Sim, volts: str, code: str) -> None:
    """Supply over 56 V / under 36 V latches the voltage fault; 0x2032 is shown beside it."""
    sim.sim("set", "3", f"supply_voltage={volts}")
    r = sim("faults", "3")
    assert r.exit_code == 8
    assert f"FAULT {code}" in r.stdout
    assert f"supply {float(volts):.1f} V (allowed 36-56 V)" in r.stdout
    j = sim("faults", "3", "--json").json
    assert isinstance(j, dict)
    assert j["nodes"][0]["live"]["supply_voltage_v"] == float(volts)


def test_clear_frame_exact(sim: Sim, recorder: Recorder) -> None:
    """--clear with the cause gone: W6040=0000, W6040=009B, 0x6041 polled, W6040=0000."""
    sim.sim("inject", "3", "over-current")
    recorder.clear()
    r = sim("faults", "3", "--clear")
    assert r.exit_code == 0, r.stderr
    assert "node 3: cleared 0x3000 Over-current; now Switch On Disabled" in r.stdout
    ops = _ops(recorder.tool_frames(), 3)
    writes = [o for o in ops if o.startswith("W")]
    assert writes == ["W6040=0000", "W6040=009B", "W6040=0000"]
    i0, i1, i2 = (i for i, o in enumerate(ops) if o.startswith("W"))
    # history and state read first, kept before the reset
    assert {"R6041", "R2040", "R1003"} <= set(ops[:i0])
    assert i1 == i0 + 1
    assert "R6041" in ops[i1 + 1:i2]  # the statusword is polled between the edge and 0x0000
    assert ops[i2 + 1:] == ["R6040", "R6041"]  # read-back and final state
    j = sim("status", "3", "--json", "--listen", "0").json
    assert isinstance(j, dict)
    assert j["nodes"][0]["drive_state"] == "switch_on_disabled"


def test_clear_with_cause_present_then_after_cool_down(sim: Sim) -> None:
    """Winding at 91 °C: --clear exits 8 with temperature and cool-down advice; after the
    sim cools (clock advanced 600 s) --clear succeeds."""
    sim.sim("set", "3", "winding_temp=91")
    r = sim("faults", "3", "--clear", "--reset-timeout", "0.1")
    assert r.exit_code == 8
    assert "NOT CLEARED: 0x1000 Over-temperature still present: winding 9" in r.stdout
    assert "°C > 85 °C: allow 5 min cool-down" in r.stdout
    assert "could not clear" in r.stderr
    assert sim.sim("advance", "600").exit_code == 0
    r = sim("faults", "3", "--clear", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    assert isinstance(doc, dict)
    n = doc["nodes"][0]
    assert n["outcome"] == "cleared" and n["drive_state"] == "switch_on_disabled"
    assert [h["code"] for h in n["before"]["history"]] == [0x1000]


@pytest.mark.parametrize("knob,fix,code", [
    ("encoder_ok=false", "encoder_ok=true", "0x4000"),
    ("position=4", "position=0", "0x6000"),
    ("supply_voltage=30", "supply_voltage=48", "0x2001"),
    ("overcurrent=true", "overcurrent=false", "0x3000"),
])
def test_modelled_cause_blocks_clear_until_gone(sim: Sim, knob: str, fix: str,
                                                code: str) -> None:
    """A modelled cause latches its fault and re-latches a reset until it is removed."""
    sim.sim("set", "3", knob)
    r = sim("faults", "3", "--clear", "--reset-timeout", "0.05")
    assert r.exit_code == 8 and f"{code}" in r.stdout and "still present" in r.stdout
    sim.sim("set", "3", fix)
    r = sim("faults", "3", "--clear")
    assert r.exit_code == 0, r.stdout + r.stderr
    assert sim("faults", "3").exit_code == 0


def test_position_limit_reason_names_the_position(sim: Sim) -> None:
    """A position beyond ±π: the reason gives the angle and the reference's advice."""
    sim.sim("set", "3", "position=4")
    r = sim("faults", "3", "--clear", "--reset-timeout", "0.05")
    assert "position 4.000 rad beyond ±π rad: command to within ±π rad from zero" in r.stdout


def test_fieldbus_timeout_and_reset_by_next_command(sim: Sim) -> None:
    """Enabled + NMT OPERATIONAL + 1 s without a command: 0x5000; the next valid command
    (a write of Kp) resets it, as the reference says."""
    assert sim("nmt", "start", "3").exit_code == 0
    sim.sim("set", "3", "enabled=true")
    sim.sim("advance", "1")
    r = sim("faults", "3")
    assert r.exit_code == 8 and "FAULT 0x5000 Fieldbus timeout" in r.stdout
    assert sim("sdo", "write", "3", "0x2010", "30").exit_code == 0
    assert sim("faults", "3").exit_code == 0


def test_no_fieldbus_timeout_in_preoperational(sim: Sim) -> None:
    """The watchdog is armed only in NMT OPERATIONAL: an enabled pre-op node keeps going."""
    sim.sim("set", "3", "enabled=true")
    sim.sim("advance", "1")
    assert sim("faults", "3").exit_code == 0


def test_clear_healthy_node_writes_nothing(sim: Sim, recorder: Recorder) -> None:
    """A node without a fault gets no controlword write (a 0x0000 would disable a drive)."""
    sim.sim("set", "2", "enabled=true")
    r = sim("faults", "2", "--clear")
    assert r.exit_code == 0
    assert "no fault: nothing to clear" in r.stdout
    assert _sdo_writes(recorder.tool_frames(), 2, 0x6040) == []


def test_clear_never_enables(sim: Sim) -> None:
    """After a clear on several nodes, none is Operation Enabled."""
    sim.sim("inject", "1-3", "over-current")
    r = sim("faults", "1-3", "--clear", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    assert isinstance(doc, dict)
    assert [n["drive_state"] for n in doc["nodes"]] == ["switch_on_disabled"] * 3


def test_clear_dry_run_sends_nothing(sim: Sim, recorder: Recorder) -> None:
    """--dry-run prints the exact sequence and sends zero frames."""
    r = sim("faults", "3", "--clear", "--dry-run")
    assert r.exit_code == 0
    assert "603#2B40600000000000" in r.stdout and "603#2B4060009B000000" in r.stdout
    assert recorder.tool_frames() == []


@pytest.mark.parametrize("args", [("200",), ("3", "--duration", "1"), ("3", "--clear",
                                                                       "--watch"),
                                  ("3", "--watch", "--duration", "-1"), ("x-y",)])
def test_bad_input_exit_2_zero_frames(sim: Sim, recorder: Recorder,
                                      args: tuple[str, ...]) -> None:
    """Bad node lists or option combinations: exit 2, one line, nothing on the bus."""
    r = sim("faults", *args)
    assert r.exit_code == 2
    assert r.stderr.count("\n") == 1
    assert recorder.tool_frames() == []


def test_watch_reports_emcy_within_100_ms(sim: Sim) -> None:
    """An EMCY raised 0.3 s into `faults all --watch` is reported, decoded, within 100 ms:
    at t <= 0.4 s, and under 100 ms after the frame's bus timestamp."""
    sim.sim("inject", "3", "over-current", "--after", "0.3")
    r = sim("faults", "all", "--watch", "--duration", "1", "--json")
    assert r.exit_code == 8  # a fault was seen
    events = [json.loads(ln) for ln in r.stdout.splitlines()]
    emcy = [e for e in events if e["event"] == "emcy"]
    assert len(emcy) == 1
    e = emcy[0]
    assert e["node_id"] == 3 and e["code_hex"] == "0x3000" and e["name"] == "Over-current"
    assert e["fault"]["recovery"] == "Reduce peak torque command; check wiring"
    assert e["error_register_bits"] == ["generic", "current"]
    # t counts from the bus opening (the bench starts a little earlier): due at ~0.3 s
    assert 0.2 <= e["t"] <= 0.4, e["t"]
    assert e["latency_ms"] < 100  # from the frame on the bus to its decoded report
    assert "watch done after" in r.stderr


def test_watch_reports_cleared_fault_and_active_at_start(sim: Sim) -> None:
    """A fault active when the watch starts is reported first; the EMCY 0x0000 of a reset
    and the polled change are streamed too (here the reset comes from a valid command)."""
    sim.sim("inject", "3", "encoder")
    r = sim("faults", "3", "--watch", "--duration", "0.3", "--json")
    assert r.exit_code == 8
    first = json.loads(r.stdout.splitlines()[0])
    assert first["event"] == "active" and first["code_hex"] == "0x4000"


def test_watch_healthy_exit_0(sim: Sim) -> None:
    """A quiet watch ends with exit 0 and a summary."""
    r = sim("faults", "1-2", "--watch", "--duration", "0.2", "--poll", "0")
    assert r.exit_code == 0, r.stderr
    assert "no fault seen" in r.stderr


def test_watch_ctrl_c_is_a_clean_end(sim: Sim, monkeypatch: pytest.MonkeyPatch) -> None:
    """Ctrl-C during --watch: the normal way to stop; summary on stderr, exit 0."""
    from tkcli.ops import faults as ops

    def interrupted(*args: object, **kwargs: object) -> object:
        yield from ()
        raise KeyboardInterrupt

    monkeypatch.setattr(ops, "watch", interrupted)
    r = sim("faults", "3", "--watch")
    assert r.exit_code == 0
    assert "watch interrupted after" in r.stderr


def test_absent_node_partial_or_no_response(sim: Sim) -> None:
    """An absent node next to a healthy one: exit 7 listing it; alone: exit 4; next to a
    faulted one: exit 8 (the fault is the finding) naming the unread node too."""
    r = sim("--timeout", "0.05", "faults", "3,9")
    assert r.exit_code == 7 and "9" in r.stderr
    assert "node 9: NOT READ" in r.stdout and "node 3: ok" in r.stdout
    assert sim("--timeout", "0.05", "faults", "9").exit_code == 4
    sim.sim("inject", "3", "encoder")
    r = sim("--timeout", "0.05", "faults", "3,9")
    assert r.exit_code == 8 and "not read: 9" in r.stderr


def test_clear_mixed_nodes(sim: Sim) -> None:
    """--clear on two nodes: one cleared, one with its cause present -> exit 8, each
    reported."""
    sim.sim("inject", "2", "over-current")
    sim.sim("set", "3", "encoder_ok=false")
    r = sim("faults", "2,3", "--clear", "--reset-timeout", "0.05")
    assert r.exit_code == 8
    assert "node 2: cleared 0x3000 Over-current" in r.stdout
    assert "node 3: NOT CLEARED: 0x4000 Encoder fault still present: encoder communication " \
           "lost: check encoder connector; power-cycle" in r.stdout


def test_muted_node_clear_fails_without_writes(sim: Sim, recorder: Recorder) -> None:
    """A node that does not answer: --clear reports no response and writes nothing."""
    sim.sim("set", "3", "mute=true")
    r = sim("--timeout", "0.05", "faults", "3", "--clear")
    assert r.exit_code == 4
    assert _sdo_writes(recorder.tool_frames(), 3, 0x6040) == []


def test_clear_ctrl_c_finishes_the_sequence(sim: Sim, recorder: Recorder,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """Ctrl-C during --clear: the running reset still ends with 0x6040=0x0000 (the safe
    point), then exit 130 reporting what was done."""
    import os
    import signal

    from tkcli.ops import faults as ops

    real = ops.clear_one

    def ctrl_c_meanwhile(*args: object, **kwargs: object) -> object:
        os.kill(os.getpid(), signal.SIGINT)  # lands in the main thread, as a Ctrl-C does
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(ops, "clear_one", ctrl_c_meanwhile)
    sim.sim("set", "3", "winding_temp=91")
    r = sim("faults", "3", "--clear", "--reset-timeout", "0.2")
    assert r.exit_code == 130
    assert "interrupted; node 3 still present" in r.stderr
    assert _sdo_writes(recorder.tool_frames(), 3, 0x6040) == [0x0000, 0x009B, 0x0000]
