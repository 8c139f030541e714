"""tkcli faults: decode, history, --clear (DESIGN §7), --watch, against the virtual actuator."""

from __future__ import annotations

import json
import os
import re
import signal
import struct
import subprocess
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from conftest import FOREIGN_ID, Foreign, Recorder, Result, Sim, check_schema, plan_frames

from tkcli.device.model import Fault, load_model

MODEL = load_model(None)
FAULTS = sorted(MODEL.faults.values(), key=lambda f: f.code)
TK_OBJECTS = range(0x2000, 0x2041)
DRIVE_OBJECTS = (0x6040, 0x6041, 0x603F, 0x6064, 0x1003)
CW = 0x6040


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


def _controlwords(recorder: Recorder, node: int) -> list[int]:
    return [struct.unpack_from("<H", d, 4)[0] for _, _, d in recorder.downloads(node, CW)]


def _indices(recorder: Recorder, node: int) -> set[int]:
    return {struct.unpack_from("<H", d, 1)[0] for _, _, d in recorder.requests(node)}


def _doc(r: Result) -> dict[str, Any]:
    """The command's document: itself on exit 0, inside the error document otherwise."""
    doc = r.json
    check_schema(doc)
    if "error" in doc:
        doc = doc["error"]["result"]
        check_schema(doc)
    assert isinstance(doc, dict)
    return doc


def _lines(stdout: str) -> list[dict[str, Any]]:
    """A JSON stream: every line one document that validates against its schema."""
    out = []
    for line in stdout.splitlines():
        doc = json.loads(line)
        check_schema(doc)
        out.append(doc)
    return out


# -- reading and decoding --------------------------------------------------------------------


def test_healthy_node_exits_0(sim: Sim) -> None:
    r = sim("faults", "3")
    assert r.exit_code == 0, r.stderr
    assert "SIMULATED" in r.stdout
    assert "node 3: ok, no active fault (Switch On Disabled" in r.stdout
    doc = _doc(sim("faults", "3", "--json"))
    n = doc["nodes"][0]
    assert n["faulted"] is False and n["fault"] is None and n["history"] == []
    assert n["serial"] == sim.node(3)["serial"] and n["model"] == "TK-A80"
    assert n["winding_temp_c"] == 25.0 and n["supply_voltage_v"] == 48.0


@pytest.mark.parametrize("fault", FAULTS, ids=[f.slug for f in FAULTS])
def test_each_injected_fault_is_decoded(sim: Sim, fault: Fault) -> None:
    """After `sim inject 3 <fault>`: code, name, cause and recovery shown; exit 8."""
    assert sim.sim("inject", "3", fault.slug).exit_code == 0
    r = sim("faults", "3")
    assert r.exit_code == 8
    assert f"node 3: FAULT {fault.hex} {fault.name}" in r.stdout
    assert fault.cause in r.stdout
    assert fault.recovery in r.stdout
    assert r.stderr.startswith("error: fault active: node 3")
    r = sim("faults", "3", "--json")
    assert r.exit_code == 8
    assert r.json["error"]["type"] == "fault"
    n = _doc(r)["nodes"][0]
    assert n["faulted"] is True and n["fault"]["hex"] == fault.hex
    assert n["fault"]["recovery"] == fault.recovery
    assert n["drive_state"] == "fault" and n["statusword_hex"] == "0x0208"


def test_unknown_code_shown_as_unknown_with_hex(sim: Sim) -> None:
    sim.sim("inject", "3", "0x7777")
    r = sim("faults", "3")
    assert r.exit_code == 8
    assert "FAULT 0x7777 unknown fault" in r.stdout
    fault = _doc(sim("faults", "3", "--json"))["nodes"][0]["fault"]
    assert fault["code"] == 0x7777 and fault["hex"] == "0x7777" and not fault["known"]


def test_all_json_has_an_entry_per_node(sim: Sim) -> None:
    """`faults all --json`: one document, one entry per node, the faulted one marked."""
    sim.sim("inject", "4", "encoder")
    r = sim("faults", "all", "--json")
    assert r.exit_code == 8
    doc = _doc(r)  # exactly one document even with exit 8
    assert [n["node_id"] for n in doc["nodes"]] == [1, 2, 3, 4, 5, 6]
    by = {n["node_id"]: n for n in doc["nodes"]}
    assert by[4]["faulted"] and by[4]["fault"]["hex"] == "0x4000"
    assert by[4]["drive_state"] == "fault" and by[4]["error_register"] == 0x81
    assert by[4]["error_register_hex"] == "0x81"
    assert by[4]["error_register_bits"] == ["generic", "manufacturer"]
    assert by[4]["error_code_hex"] == "0x7305" and by[4]["last_fault"] == 0x4000
    assert by[4]["error_code_class"] == "additional modules"  # CiA 402: sensor
    assert not by[1]["faulted"] and by[1]["fault"] is None
    assert doc["skipped"] == []


@pytest.mark.parametrize(("form", "error_code", "error_class", "emcy_form"), [
    ("standard", 0x2310, "current", "standard"),  # the CiA code, the TK code beside it
    ("tk", 0x3000, "TK code", "tk"),  # firmware that puts the TK code itself there
    ("bare", 0x2310, "current", "standard"),  # the CiA code alone: mapped back
])
def test_every_emcy_form_is_decoded_to_the_tk_fault(sim: Sim, form: str, error_code: int,
                                                    error_class: str, emcy_form: str) -> None:
    """DESIGN §3.2: whichever form the firmware uses, `faults` reads 0x603F and 0x1003 and
    `faults --watch` an EMCY as the TK fault, with its cause and recovery."""
    from tkcli.ops import fault_watch
    from tkcli.ops.job import JobContext
    from tkcli.render.fault_watch import event_doc

    sim.set(3, f"emcy_form={form}")
    # due 1 s after the bench starts: the watch listens long before (identity of one node)
    assert sim.sim("inject", "3", "over-current", "--latch-only", "--after",
                   "1").exit_code == 0
    stop = threading.Event()
    ev: dict[str, Any] = {}
    with _bus(sim) as link:
        plan = fault_watch.plan(link, [3], duration=30, poll=0)
        stream = fault_watch.run(link, plan, JobContext(stop=stop))
        for event in stream:
            if event.kind == "emcy":
                ev = event_doc(plan, event)
                stop.set()
    assert ev, "no EMCY seen"
    check_schema(ev)
    assert ev["fault"]["hex"] == "0x3000" and ev["emcy"]["code"] == error_code
    assert ev["emcy"]["form"] == emcy_form
    n = _doc(sim("faults", "3", "--json"))["nodes"][0]
    assert n["fault"]["hex"] == "0x3000" and n["last_fault"] == 0x3000
    assert n["fault"]["recovery"] == "Reduce peak torque command; check wiring"
    assert (n["error_code"], n["error_code_class"]) == (error_code, error_class)
    assert [h["hex"] for h in n["history"]] == ["0x3000"]


def test_history_newest_first(sim: Sim) -> None:
    sim.sim("inject", "3", "over-current")
    sim.set(3, "overcurrent=false")  # the cause removed first
    assert sim("faults", "3", "--clear").exit_code == 0
    sim.sim("inject", "3", "encoder")
    r = sim("faults", "3")
    assert "history (0x1003, newest first): 0x4000 Encoder fault, 0x3000 Over-current" \
        in r.stdout
    doc = _doc(sim("faults", "3", "--json"))
    assert [h["code"] for h in doc["nodes"][0]["history"]] == [0x4000, 0x3000]


def test_device_without_history_object(sim: Sim) -> None:
    """No 0x1003 (abort 0x06020000): 0x2040 alone, no error beyond the fault itself."""
    sim.set(3, "has_history_object=false")
    sim.sim("inject", "3", "over-current")
    r = sim("faults", "3")
    assert r.exit_code == 8
    assert "FAULT 0x3000 Over-current" in r.stdout
    assert "no history object (0x1003)" in r.stdout
    assert "06020000" not in r.stdout + r.stderr
    n = _doc(sim("faults", "3", "--json"))["nodes"][0]
    assert n["history"] is None and n["error"] is None
    assert n["history_note"] == "no history object (0x1003) on this device"
    assert sim("faults", "4").exit_code == 0  # healthy node without the object: exit 0


def test_temperatures_beside_over_temperature(sim: Sim) -> None:
    """The winding cools while the tool runs (the session clock runs with it): what is shown
    is the measured value, a little under the 91 °C set, far above the 85 °C limit."""
    sim.set(3, "winding_temp=91")
    r = sim("faults", "3")
    assert r.exit_code == 8
    assert "FAULT 0x1000 Over-temperature" in r.stdout
    shown = re.search(r"winding (\d+\.\d) °C, housing", r.stdout)
    assert shown is not None and 89.0 <= float(shown.group(1)) <= 91.0
    assert "(limit 85 °C)" in r.stdout
    n = _doc(sim("faults", "3", "--json"))["nodes"][0]
    assert 89.0 <= n["winding_temp_c"] <= 91.0 and n["housing_temp_c"] is not None


@pytest.mark.parametrize("volts,code", [("60", "0x2000"), ("30", "0x2001")])
def test_supply_voltage_beside_voltage_fault(sim: Sim, volts: str, code: str) -> None:
    sim.set(3, f"supply_voltage={volts}")
    r = sim("faults", "3")
    assert r.exit_code == 8
    assert f"FAULT {code}" in r.stdout
    assert f"supply {float(volts):.1f} V (allowed 36-56 V)" in r.stdout
    assert _doc(sim("faults", "3", "--json"))["nodes"][0]["supply_voltage_v"] == float(volts)


def test_position_beside_position_limit(sim: Sim) -> None:
    sim.set(3, "position=4")
    r = sim("faults", "3", "--json")
    assert r.exit_code == 8
    n = _doc(r)["nodes"][0]
    assert n["fault"]["hex"] == "0x6000" and n["position_rad"] == pytest.approx(4.0, abs=1e-3)


def test_absent_node_partial_or_no_response(sim: Sim) -> None:
    """An absent node next to a healthy one: exit 7 listing it; alone: exit 4; next to a
    faulted one: exit 8 (the fault is the finding) naming the unread node too."""
    r = sim("--timeout", "0.05", "faults", "3,9")
    assert r.exit_code == 7 and "9" in r.stderr
    assert "node 9: NOT READ" in r.stdout and "node 3: ok" in r.stdout
    r = sim("--timeout", "0.05", "faults", "3,9", "--json")
    by = {n["node_id"]: n for n in _doc(r)["nodes"]}
    assert by[9]["error"]["type"] == "no_response" and by[9]["faulted"] is None
    assert sim("--timeout", "0.05", "faults", "9").exit_code == 4
    assert sim("--timeout", "0.05", "faults", "8,9").exit_code == 4
    sim.sim("inject", "3", "encoder")
    r = sim("--timeout", "0.05", "faults", "3,9")
    assert r.exit_code == 8 and "not read: 9" in r.stderr


@pytest.mark.parametrize("args", [("200",), ("3", "--duration", "1"),
                                  ("3", "--clear", "--watch"),
                                  ("3", "--watch", "--duration", "-1"),
                                  ("3", "--watch", "--duration", "nan"),
                                  ("3", "--poll", "1"), ("3", "--reset-timeout", "1"),
                                  ("3", "--clear", "--reset-timeout", "inf"),
                                  ("3", "--dry-run"), ("x-y",)])
def test_bad_input_exit_2_zero_frames(sim: Sim, recorder: Recorder,
                                      args: tuple[str, ...]) -> None:
    """Bad node lists or option combinations: exit 2, one line, nothing on the bus."""
    r = sim("faults", *args)
    assert r.exit_code == 2
    assert r.stderr.count("\n") == 1
    assert recorder.tool_frames() == []


# -- the identity guard (DESIGN §3.1) ---------------------------------------------------------


def test_all_lists_a_foreign_device_as_skipped(sim: Sim, recorder: Recorder,
                                               foreign: Foreign) -> None:
    """`faults all`: the foreign device is listed as skipped (exit unchanged) and none of
    its colliding TK-range or drive objects is read."""
    r = sim("faults", "all", "--json")
    assert r.exit_code == 0, r.stderr
    doc = _doc(r)
    assert [n["node_id"] for n in doc["nodes"]] == [1, 2, 3, 4, 5, 6]
    assert [(s["node_id"], s["failed"]) for s in doc["skipped"]] == [(FOREIGN_ID, False)]
    seen = _indices(recorder, FOREIGN_ID)
    assert not seen & set(TK_OBJECTS) and not seen & set(DRIVE_OBJECTS)
    r = sim("faults", "all")
    assert r.exit_code == 0
    assert f"node {FOREIGN_ID}: skipped: not a TK actuator" in r.stdout


def test_foreign_device_by_id_is_refused(sim: Sim, recorder: Recorder,
                                         foreign: Foreign) -> None:
    r = sim("faults", FOREIGN_ID)
    assert r.exit_code == 9
    assert f"node {FOREIGN_ID} is not a TK actuator: vendor 0x00000001" in r.stderr
    seen = _indices(recorder, FOREIGN_ID)
    assert not seen & set(TK_OBJECTS) and not seen & set(DRIVE_OBJECTS)


def test_shared_id_is_refused_naming_both_serials(sim: Sim) -> None:
    assert sim.sim("init", "--duplicate", "3").exit_code == 0
    serials = sorted(a["serial"] for a in sim.nodes() if a["node_id"] == 3)
    r = sim("faults", "3")
    assert r.exit_code == 9
    assert "node ID 3 is answered by 2 devices" in r.stderr
    assert all(str(s) in r.stderr for s in serials)


# -- clear ------------------------------------------------------------------------------------


def test_clear_frame_exact(sim: Sim, recorder: Recorder) -> None:
    """--clear with the cause gone: W6040=0000, W6040=009B, 0x6041 polled, W6040=0000."""
    sim.sim("inject", "3", "over-current", "--latch-only")
    recorder.clear()
    r = sim("faults", "3", "--clear")
    assert r.exit_code == 0, r.stderr
    assert "node 3: cleared 0x3000 Over-current; now Switch On Disabled" in r.stdout
    assert "history kept (0x1003, newest first): 0x3000 Over-current" in r.stdout
    ops = _ops(recorder.tool_frames(), 3)
    writes = [o for o in ops if o.startswith("W")]
    assert writes == ["W6040=0000", "W6040=009B", "W6040=0000"]
    i0, i1, i2 = (i for i, o in enumerate(ops) if o.startswith("W"))
    # history and state read first, kept before the reset; the state confirmed last
    assert {"R6041", "R2040", "R1003"} <= set(ops[:i0])
    assert ops[i0 - 1] == "R6041"
    assert i1 == i0 + 1
    assert "R6041" in ops[i1 + 1:i2]  # the statusword is polled between the edge and 0x0000
    assert ops[i2 + 1:] == ["R6040", "R6041"]  # read-back and final state
    assert sim.node(3)["drive_state"] == "switch_on_disabled"


@pytest.mark.parametrize("setup, args", [
    (("inject", "3", "over-current", "--latch-only"), ("3",)),
    (("inject", "2,4", "encoder"), ("1-4", "--reset-timeout", "0.05")),
    (("inject", "5", "over-voltage"), ("all",)),
    (("set", "3", "winding_temp=91"), ("3", "--reset-timeout", "0.05")),
])
def test_frames_sent_equal_the_plan(sim: Sim, recorder: Recorder, setup: tuple[str, ...],
                                    args: tuple[str, ...]) -> None:
    """The controlword writes --clear sends are exactly its dry run's, per node and in
    order; the dry run itself sends none; nodes without a fault get none."""
    assert sim.sim(*setup).exit_code == 0
    r = sim("faults", *args, "--clear", "--dry-run", "--json")
    assert r.exit_code == 0, r.stderr
    plan = r.json
    check_schema(plan)
    assert plan["schema"] == "tkcli.plan/1" and plan["dry_run"] is True
    assert recorder.sent() == []
    r = sim("faults", *args, "--clear")
    assert r.exit_code in (0, 8), r.stderr
    sent = recorder.sent()
    faulted = sorted({s["node_id"] for s in plan["steps"] if s["kind"] == "write"})
    assert faulted
    for n in range(1, 7):
        cob = f"{0x600 + n:03X}#"
        assert [f for f in sent if f.startswith(cob)] == plan_frames(plan, n)
        if n not in faulted:
            assert plan_frames(plan, n) == []
    assert sorted(sent) == sorted(plan_frames(plan))


def test_clear_dry_run_shows_the_sequence_and_sends_nothing(sim: Sim,
                                                            recorder: Recorder) -> None:
    sim.sim("inject", "3", "over-current")
    r = sim("faults", "3", "--clear", "--dry-run")
    assert r.exit_code == 0, r.stderr
    assert "dry run: nothing is sent" in r.stdout
    assert "603#2B40600000000000" in r.stdout and "603#2B4060009B000000" in r.stdout
    assert "until the fault bit clears, at most 1 s" in r.stdout
    assert recorder.downloads() == []
    assert sim.node(3)["drive_state"] == "fault"


def test_clear_with_cause_present_then_after_cool_down(sim: Sim) -> None:
    """Winding at 91 °C: --clear exits 8 with temperature and cool-down advice; after the
    sim cools (clock advanced 600 s) --clear succeeds."""
    sim.set(3, "winding_temp=91")
    r = sim("faults", "3", "--clear", "--reset-timeout", "0.1")
    assert r.exit_code == 8
    assert "NOT CLEARED: 0x1000 Over-temperature still present: winding 9" in r.stdout
    assert "°C > 85 °C: allow 5 min cool-down" in r.stdout
    assert "could not clear" in r.stderr
    assert sim.sim("advance", "600").exit_code == 0
    r = sim("faults", "3", "--clear", "--json")
    assert r.exit_code == 0, r.stderr
    doc = _doc(r)
    assert doc["schema"] == "tkcli.faults-clear/1"
    n = doc["nodes"][0]
    assert n["status"] == "cleared" and n["cleared"] is True
    assert n["drive_state"] == "switch_on_disabled"
    assert n["controlwords"] == ["0x0000", "0x009B", "0x0000"]
    assert n["controlword"] == 0 and n["fault"]["hex"] == "0x1000"
    assert [h["code"] for h in n["before"]["history"]] == [0x1000]


def test_clear_json_of_a_fault_that_stays(sim: Sim) -> None:
    sim.set(3, "winding_temp=91")
    r = sim("faults", "3", "--clear", "--reset-timeout", "0.05", "--json")
    assert r.exit_code == 8
    assert r.json["error"]["type"] == "fault"
    n = _doc(r)["nodes"][0]
    assert n["status"] == "still_present" and n["drive_state"] == "fault"
    assert n["live"]["winding_temp_c"] > 85 and n["polls"] >= 1
    assert n["controlwords"] == ["0x0000", "0x009B", "0x0000"]


@pytest.mark.parametrize("knob,fix,code", [
    ("encoder_ok=false", "encoder_ok=true", "0x4000"),
    ("position=4", "position=0", "0x6000"),
    ("supply_voltage=30", "supply_voltage=48", "0x2001"),
    ("overcurrent=true", "overcurrent=false", "0x3000"),
])
def test_modelled_cause_blocks_clear_until_gone(sim: Sim, knob: str, fix: str,
                                                code: str) -> None:
    """A modelled cause latches its fault and re-latches a reset until it is removed."""
    sim.set(3, knob)
    r = sim("faults", "3", "--clear", "--reset-timeout", "0.05")
    assert r.exit_code == 8 and code in r.stdout and "still present" in r.stdout
    sim.set(3, fix)
    r = sim("faults", "3", "--clear")
    assert r.exit_code == 0, r.stdout + r.stderr
    assert sim("faults", "3").exit_code == 0


def test_position_limit_reason_names_the_position(sim: Sim) -> None:
    sim.set(3, "position=4")
    r = sim("faults", "3", "--clear", "--reset-timeout", "0.05")
    assert "position 4.000 rad beyond ±π rad: command to within ±π rad from zero" in r.stdout


@contextmanager
def _bus(sim: Sim) -> Iterator[Any]:
    """The library's link to this test's sim (as `tkcli -i sim -c CHANNEL` opens it)."""
    from tkcli import bus as connect

    config = connect.resolve("sim", sim.channel, environ={})
    with connect.open_link(config, MODEL, sim_state=sim.state) as link:
        yield link


def test_fieldbus_timeout_is_not_cleared_by_a_parameter_write(sim: Sim) -> None:
    """Enabled, its controller gone, 1 s without a command: 0x5000 (in PRE-OPERATIONAL too,
    DESIGN §8). An SDO parameter write is no command: `set 3 kp=30` does not clear it."""
    sim.set(3, "enabled=true", "controller=false")
    assert sim.node(3)["nmt_state"] == "pre-operational"
    sim.sim("advance", "1")
    r = sim("faults", "3")
    assert r.exit_code == 8 and "FAULT 0x5000 Fieldbus timeout" in r.stdout
    assert "0x603F:   0x8100 monitoring / communication" in r.stdout
    assert sim("set", "3", "kp=30").exit_code == 0
    assert sim("faults", "3").exit_code == 8
    assert sim.node(3)["fault"]["hex"] == "0x5000"


def test_clearing_a_fieldbus_timeout_says_the_write_did_it(sim: Sim) -> None:
    sim.set(3, "enabled=true", "controller=false")
    sim.sim("advance", "1")
    r = sim("faults", "3", "--clear")
    assert r.exit_code == 0, r.stderr
    assert "cleared 0x5000 Fieldbus timeout (the first controlword write is a valid " \
           "command" in r.stdout
    assert sim.node(3)["drive_state"] == "switch_on_disabled"


def test_no_fieldbus_timeout_while_a_controller_commands(sim: Sim) -> None:
    """`sim set enabled=true` stands for a controller that keeps commanding the drive:
    its watchdog stays fed however long the sim runs."""
    sim.set(3, "enabled=true")
    assert sim.node(3)["controller"] is True
    sim.sim("advance", "60")
    assert sim("faults", "3").exit_code == 0
    assert sim.node(3)["drive_state"] == "operation_enabled"


def test_clear_healthy_node_writes_nothing(sim: Sim, recorder: Recorder) -> None:
    """A node without a fault gets no controlword write (a 0x0000 would disable a drive)."""
    sim.set(2, "enabled=true")
    r = sim("faults", "2", "--clear")
    assert r.exit_code == 0
    assert "no fault: nothing to clear" in r.stdout
    assert _controlwords(recorder, 2) == []
    assert sim.node(2)["drive_state"] == "operation_enabled"


def test_clear_never_enables(sim: Sim) -> None:
    """After a clear on several nodes, none is Operation Enabled."""
    sim.sim("inject", "1-3", "over-current", "--latch-only")
    r = sim("faults", "1-3", "--clear", "--json")
    assert r.exit_code == 0, r.stderr
    doc = _doc(r)
    assert [n["drive_state"] for n in doc["nodes"]] == ["switch_on_disabled"] * 3
    assert [a["drive_state"] for a in sim.nodes()[:3]] == ["switch_on_disabled"] * 3


def test_clear_mixed_nodes(sim: Sim) -> None:
    """--clear on two nodes: one cleared, one with its cause present -> exit 8, each
    reported."""
    sim.sim("inject", "2", "over-current", "--latch-only")
    sim.set(3, "encoder_ok=false")
    r = sim("faults", "2,3", "--clear", "--reset-timeout", "0.05")
    assert r.exit_code == 8
    assert "node 2: cleared 0x3000 Over-current" in r.stdout
    assert "node 3: NOT CLEARED: 0x4000 Encoder fault still present: encoder communication " \
           "lost: check encoder connector; power-cycle" in r.stdout


def test_muted_node_clear_fails_without_writes(sim: Sim, recorder: Recorder) -> None:
    """A node that does not answer: --clear reports no response and writes nothing."""
    sim.set(3, "mute=true")
    r = sim("--timeout", "0.05", "faults", "3", "--clear")
    assert r.exit_code == 4
    assert "nothing was written" in r.stderr
    assert recorder.downloads() == []


def test_clear_refused_whole_when_a_named_node_is_silent(sim: Sim, recorder: Recorder) -> None:
    sim.sim("inject", "2", "over-current")
    r = sim("--timeout", "0.05", "faults", "2,9", "--clear")
    assert r.exit_code == 7
    assert recorder.downloads() == []
    assert sim.node(2)["drive_state"] == "fault"


def test_clear_foreign_device_by_id_is_refused(sim: Sim, recorder: Recorder,
                                              foreign: Foreign) -> None:
    """The foreign device has a 0x6040 and a 0x6041 of its own: exit 9, zero downloads."""
    before = foreign.value(0x6040)
    for args in ((FOREIGN_ID, "--clear"), (f"3,{FOREIGN_ID}", "--clear")):
        r = sim("faults", *args)
        assert r.exit_code == 9, r.stderr
        assert f"node {FOREIGN_ID} is not a TK actuator" in r.stderr
    r = sim("faults", FOREIGN_ID, "--clear", "--json")
    assert r.json["error"]["type"] == "not_tk"
    assert recorder.downloads() == []
    assert foreign.value(0x6040) == before


def test_clear_all_skips_a_foreign_device(sim: Sim, recorder: Recorder,
                                          foreign: Foreign) -> None:
    sim.sim("inject", "3", "over-current", "--latch-only")
    before = foreign.value(0x6040)
    r = sim("faults", "all", "--clear", "--json")
    assert r.exit_code == 0, r.stderr
    doc = _doc(r)
    assert [(s["node_id"], s["failed"]) for s in doc["skipped"]] == [(FOREIGN_ID, False)]
    assert recorder.downloads(node=FOREIGN_ID) == []
    assert foreign.value(0x6040) == before
    assert _controlwords(recorder, 3) == [0x0000, 0x009B, 0x0000]


def test_clear_shared_id_is_refused_naming_both_serials(sim: Sim, recorder: Recorder) -> None:
    assert sim.sim("init", "--duplicate", "3").exit_code == 0
    assert sim.sim("inject", "3", "over-current").exit_code == 0
    serials = sorted(a["serial"] for a in sim.nodes() if a["node_id"] == 3)
    assert len(serials) == 2
    for args in (("3", "--clear"), ("all", "--clear")):
        r = sim("faults", *args)
        assert r.exit_code == 9, r.stderr
        assert "node ID 3 is answered by 2 devices" in r.stderr
        assert all(str(s) in r.stderr for s in serials)
    assert recorder.downloads() == []


# -- Ctrl-C during --clear: through the job's stop event -----------------------------------


def _clear_until(sim: Sim, event_text: str) -> Any:
    """Run the --clear job of node 3 and set its stop event (as Ctrl-C does) the moment it
    reports ``event_text``; its Result."""
    from tkcli.ops import fault_reset
    from tkcli.ops.job import Event, JobContext

    stop = threading.Event()

    def on_event(e: Event) -> None:
        if event_text in e.text:
            stop.set()

    with _bus(sim) as link:
        plan = fault_reset.plan(link, [3], timeout=30)
        return fault_reset.run(link, plan, JobContext(events=on_event, stop=stop))


def test_stop_after_the_edge_still_ends_with_0x0000(sim: Sim, recorder: Recorder) -> None:
    """Stopped while polling (the cause is present, the timeout long): the begun reset
    still sends its final 0x6040 = 0x0000 and reads it back; the job reports it (130)."""
    sim.set(3, "winding_temp=91")
    recorder.clear()
    result = _clear_until(sim, "0x009B")
    assert _controlwords(recorder, 3) == [0x0000, 0x009B, 0x0000]
    assert _ops(recorder.tool_frames(), 3)[-2:] == ["R6040", "R6041"]
    assert result.interrupted
    o = result.nodes[0]
    assert o.status == "interrupted" and o.controlword == 0 and o.drive_state == "fault"
    err = result.failure()
    assert err is not None and err.exit_code == 130
    assert "node 3: interrupted; 0x6040 writes confirmed: 0x0000, 0x009B, 0x0000" \
        in err.message
    assert sim.node(3)["drive_state"] == "fault"


def test_stop_before_the_edge_sends_no_edge(sim: Sim, recorder: Recorder) -> None:
    """Stopped right after bit 7 went low: no edge is sent, nothing more is written."""
    sim.sim("inject", "3", "over-current")
    recorder.clear()
    result = _clear_until(sim, "0x6040 = 0x0000")
    assert _controlwords(recorder, 3) == [0x0000]
    o = result.nodes[0]
    assert o.status == "interrupted" and not o.edge_sent
    err = result.failure()
    assert err is not None and err.exit_code == 130
    assert sim.node(3)["drive_state"] == "fault"


def test_stop_after_the_job_finished_is_its_normal_result(sim: Sim) -> None:
    sim.sim("inject", "3", "over-current", "--latch-only")
    result = _clear_until(sim, "node 3: cleared")
    assert result.nodes[0].status == "cleared"
    assert result.failure() is None


# -- watch ------------------------------------------------------------------------------------


def test_watch_streams_an_active_fault_first(sim: Sim) -> None:
    """A fault active when the watch starts is its first event; every line is a document."""
    sim.sim("inject", "3", "encoder")
    r = sim("faults", "3", "--watch", "--duration", "0.3", "--json")
    assert r.exit_code == 8
    events = _lines(r.stdout)
    first = events[0]
    assert first["schema"] == "tkcli.faults-watch/1" and first["simulated"] is True
    assert first["event"] == "active" and first["fault"]["hex"] == "0x4000"
    assert first["drive_state"] == "fault" and first["error_register_bits"] == [
        "generic", "manufacturer"]
    assert "watch done after" in r.stderr


def test_watch_healthy_exit_0(sim: Sim) -> None:
    r = sim("faults", "1-2", "--watch", "--duration", "0.2", "--poll", "0")
    assert r.exit_code == 0, r.stderr
    assert "no fault seen" in r.stderr
    assert r.stdout == ""  # off a terminal the stream is JSON lines: no event, no line


def test_watch_reports_a_silent_node(sim: Sim) -> None:
    sim.set(3, "mute=true")
    r = sim("--timeout", "0.05", "faults", "2,3", "--watch", "--duration", "0.2", "--json")
    assert r.exit_code == 7, r.stderr
    events = _lines(r.stdout)
    assert [(e["node_id"], e["event"]) for e in events] == [(3, "silent")]
    assert "did not answer" in r.stderr


def test_watch_foreign_device_skipped_and_not_read(sim: Sim, recorder: Recorder,
                                                  foreign: Foreign) -> None:
    r = sim("faults", "all", "--watch", "--duration", "0.2")
    assert r.exit_code == 0, r.stderr
    seen = _indices(recorder, FOREIGN_ID)
    assert not seen & set(TK_OBJECTS) and not seen & set(DRIVE_OBJECTS)
    assert sim("faults", FOREIGN_ID, "--watch", "--duration", "0.2").exit_code == 9


def test_watch_decodes_an_emcy_raised_while_it_runs(sim: Sim) -> None:
    """An EMCY sent while the watch runs is reported decoded: the TK fault with cause and
    recovery, the error register bits (the job is stopped once it has been seen)."""
    from tkcli.ops import fault_watch
    from tkcli.ops.job import JobContext

    # due 1 s after the bench starts: the watch listens long before (identity of one node)
    sim.sim("inject", "3", "over-current", "--after", "1")
    stop = threading.Event()
    events = []
    with _bus(sim) as link:
        plan = fault_watch.plan(link, [3], duration=30, poll=0)
        stream = fault_watch.run(link, plan, JobContext(stop=stop))
        for ev in stream:
            events.append(ev)
            if ev.kind == "emcy":
                stop.set()
    result = stream.result
    assert result.interrupted and result.elapsed_s < 30
    (ev,) = events
    assert ev.node_id == 3 and ev.code == 0x3000 and ev.faulted
    assert ev.emcy is not None and ev.emcy.code == 0x2310 and ev.emcy.form == "standard"
    assert ev.error_register == 0x03
    err = result.failure()
    assert err is not None and err.exit_code == 8
    from tkcli.render.fault_watch import event_doc, event_line

    doc = event_doc(plan, ev)
    check_schema(doc)
    assert doc["fault"]["recovery"] == "Reduce peak torque command; check wiring"
    assert doc["error_register_bits"] == ["generic", "current"]
    assert "EMCY 0x2310 (current)" in event_line(MODEL, ev) and "recovery: Reduce peak" in \
        event_line(MODEL, ev)


def test_emcy_in_the_standard_form_is_decoded(sim: Sim) -> None:
    """DESIGN §3.2: a CiA code (0x2310, current at the outputs) with the TK code in the
    manufacturer bytes is the TK fault; firmware in the TK form is understood too."""
    from tkcli.device.emcy import decode_emcy, error_class, history_code

    em = decode_emcy(MODEL, bytes([0x10, 0x23, 0x03, 0x00, 0x30, 0, 0, 0]))
    assert em is not None and em.form == "standard" and em.tk_code == 0x3000
    assert error_class(em.code) == "current"
    em = decode_emcy(MODEL, bytes([0x00, 0x30, 0x03, 0, 0, 0, 0, 0]))
    assert em is not None and em.form == "tk" and em.tk_code == 0x3000
    em = decode_emcy(MODEL, bytes([0x30, 0x81, 0x11, 0, 0, 0, 0, 0]))
    assert em is not None and em.form == "other" and em.tk_code == 0
    assert error_class(0x8130) == "monitoring / communication"
    reset = decode_emcy(MODEL, bytes(8))
    assert reset is not None and reset.reset
    assert decode_emcy(MODEL, b"\x00\x30") is None
    assert history_code(0x3000_2310) == 0x3000 and history_code(0x0000_3000) == 0x3000


def test_watch_ctrl_c_is_a_clean_end(sim: Sim) -> None:
    """Ctrl-C (SIGINT to a real process) ends --watch normally: the summary on stderr,
    the exit code of what was seen (8: a fault was active), no traceback."""
    assert sim.sim("inject", "3", "encoder").exit_code == 0
    proc = _tkcli(sim, "faults", "3", "--watch", "--json")
    try:
        first = _first_line(proc)
        assert json.loads(first)["event"] == "active"
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        _reap(proc)
    assert proc.returncode == 8, err
    assert "watch interrupted after" in err and "Traceback" not in err
    for line in [first, *out.splitlines()]:
        check_schema(json.loads(line))


def _tkcli(sim: Sim, *args: str | int) -> subprocess.Popen[str]:
    env = dict(os.environ)
    return subprocess.Popen([sys.executable, "-m", "tkcli", "--sim-state", str(sim.state),
                             "-i", "sim", "-c", sim.channel, *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, cwd=Path.cwd())


def _first_line(proc: subprocess.Popen[str]) -> str:
    """The first line the process writes (bounded wait: 60 s, for a loaded machine)."""
    import selectors

    assert proc.stdout is not None
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    ready = sel.select(timeout=60)
    sel.close()
    assert ready, "no output within 60 s"
    line = proc.stdout.readline()
    assert line, proc.stderr.read() if proc.stderr else ""
    return line


def _reap(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.communicate()
