"""info, get, sdo read and sdo write against the virtual actuators and a foreign device."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from conftest import (
    DATA,
    FOREIGN_ID,
    SAVE_BYTES,
    Foreign,
    Recorder,
    Sim,
    backups,
    check_schema,
    invoke,
    load_backup,
    plan_frames,
)

FOREIGN_EDS = str(DATA / "foreign-collide.eds")


def _tk_reads(recorder: Recorder, node: int) -> list[int]:
    """The objects of 0x2000 and up (TK and CiA 402) the tool asked ``node`` for."""
    return [int.from_bytes(f[2][1:3], "little") for f in recorder.requests(node)
            if f[2][0] & 0xE0 in (0x40, 0x20) and int.from_bytes(f[2][1:3], "little") >= 0x2000]


def _duplicate_3(sim: Sim) -> list[int]:
    assert sim.sim("init", "--duplicate", "3").exit_code == 0
    serials = sorted(a["serial"] for a in sim.nodes() if a["node_id"] == 3)
    assert len(serials) == 2
    return serials


def _edit_state(sim: Sim, node: int, **values: object) -> None:
    if not sim.state.exists():
        assert sim.sim("init").exit_code == 0
    doc = json.loads(sim.state.read_text())
    for a in doc["actuators"]:
        if a["node_id"] == node:
            a.update(values)
    sim.state.write_text(json.dumps(doc))


# -- info ------------------------------------------------------------------------------------


def test_info_shows_identity_configuration_and_state(sim: Sim) -> None:
    """info names the bus, the model, serial and firmware, and every parameter."""
    r = sim("info", "4")
    assert r.exit_code == 0, r.stderr
    assert "SIMULATED" in r.stdout
    assert "node 4: TK-A40, serial 24110116, firmware 2.4.1" in r.stdout
    for name in ("kp", "kd", "theta_ref", "tau_sat", "control_mode", "winding_temp",
                 "last_fault", "heartbeat", "statusword"):
        assert f"\n{name} " in r.stdout
    assert "\nbaud              1M" in r.stdout


def test_info_json_per_node(sim: Sim) -> None:
    """info 1-2 --json: one entry per node with value, raw value, unit and object."""
    r = sim("info", "1-2", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    assert [n["node_id"] for n in doc["nodes"]] == [1, 2]
    n1 = doc["nodes"][0]
    assert n1["params"]["kp"] == {"param": "kp", "object": "0x2010", "type": "f32",
                                  "unit": "Nm/rad", "value": 20.0, "raw": 20.0, "error": None}
    assert n1["params"]["control_mode"]["value"] == "position"
    assert n1["params"]["control_mode"]["raw"] == 8
    assert n1["params"]["statusword"]["value"] == "0x0240"
    assert n1["model"] == "TK-A80" and n1["kind"] == "tk"
    assert n1["firmware_version"] == "2.4.1" and n1["firmware_hex"] == "0x00020401"


def test_info_all_finds_the_nodes(sim: Sim) -> None:
    """info all covers every node a probe finds."""
    r = sim("info", "all", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert [n["node_id"] for n in r.json["nodes"]] == [1, 2, 3, 4, 5, 6]


def test_info_partial_when_one_node_is_absent(sim: Sim) -> None:
    """info 5-7 with 7 absent: the others are shown, exit 7 naming 7."""
    r = invoke("-i", "sim", "-c", sim.channel, "--timeout", "0.05", "info", "5-7")
    assert r.exit_code == 7
    assert "node 5:" in r.stdout and "node 6:" in r.stdout
    assert "node 7: node 7 did not answer" in r.stderr


def test_info_of_a_foreign_device_reads_cia301_only(sim: Sim, recorder: Recorder,
                                                    foreign: Foreign) -> None:
    """A device of another vendor: its CiA 301 objects, none of its 0x2000-0x2040 (its
    0x2000 string "hello" is never a firmware version, its 0x2001 never a node ID)."""
    r = sim("info", str(FOREIGN_ID))
    assert r.exit_code == 0, r.stderr
    assert f"node {FOREIGN_ID}: not a TK actuator (Gripper G2, vendor 0x00000001, product " \
           "0x00001234), serial 777001" in r.stdout
    assert "108.101.104" not in r.stdout and "firmware" not in r.stdout
    assert _tk_reads(recorder, FOREIGN_ID) == []
    r = sim("info", str(FOREIGN_ID), "--json")
    check_schema(r.json)
    node = r.json["nodes"][0]
    assert node["kind"] == "foreign" and node["tk"] is False
    assert node["firmware_version"] is None and node["firmware_hex"] is None
    assert set(node["params"]) == {"device_type", "device_name", "hardware_version",
                                   "software_version", "vendor_id", "product_code",
                                   "revision", "serial"}
    assert node["params"]["software_version"]["value"] == "7.1"
    assert node["params"]["device_type"]["value"] == "0x00000191"
    assert _tk_reads(recorder, FOREIGN_ID) == []


def test_info_all_lists_a_foreign_device(sim: Sim, recorder: Recorder,
                                         foreign: Foreign) -> None:
    r = sim("info", "all", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    kinds = {n["node_id"]: n["kind"] for n in r.json["nodes"]}
    assert kinds == {1: "tk", 2: "tk", 3: "tk", 4: "tk", 5: "tk", 6: "tk",
                     FOREIGN_ID: "foreign"}
    assert _tk_reads(recorder, FOREIGN_ID) == []


def test_info_of_a_shared_id_is_ambiguous(sim: Sim, recorder: Recorder) -> None:
    """Two devices on ID 3: not read (their answers cannot be told apart), both serials
    named, exit 9."""
    serials = _duplicate_3(sim)
    r = sim("info", "3")
    assert r.exit_code == 9, r.stderr
    assert "ambiguous" in r.stderr
    for s in serials:
        assert str(s) in r.stderr and str(s) in r.stdout
    assert _tk_reads(recorder, 3) == []
    r = sim("info", "2-4", "--json")
    assert r.exit_code == 9
    result = r.json["error"]["result"]
    check_schema(result)
    assert [n["kind"] for n in result["nodes"]] == ["tk", "shared", "tk"]


# -- get -------------------------------------------------------------------------------------


def test_get_several_parameters(sim: Sim) -> None:
    """get with several names prints name = value unit, and names the bus."""
    r = sim("get", "3", "kp", "kd", "control_mode")
    assert r.exit_code == 0, r.stderr
    assert r.lines()[1:] == ["kp = 20.0 Nm/rad", "kd = 1.5 Nm·s/rad",
                             "control_mode = position"]
    assert "SIMULATED" in r.lines()[0]


@pytest.mark.parametrize("param, bare, raw", [
    ("kp", "20.0", "20.0"),
    ("heartbeat", "1000", "1000"),
    ("control_mode", "impedance", "32"),
    ("baud", "1M", "2"),
    ("statusword", "0x0240", "576"),
    ("error_register", "0x00", "0"),
    ("device_type", "0x00020192", "131474"),
    ("vendor_id", "0x0000054B", "1355"),
    ("firmware_version", "2.4.0", "132096"),  # node 3 runs 2.4.0 = 0x00020400
    ("last_fault", "0x0000", "0"),
    ("serial", "24110079", "24110079"),
    ("device_name", "TK-A80 actuator", "TK-A80 actuator"),
    ("node_id", "3", "3"),
])
def test_get_bare_value_of_each_kind(sim: Sim, param: str, bare: str, raw: str) -> None:
    """A bare value is what a script wants: numbers, enums by name, codes as hex, the
    firmware as MM.mm.pp; --raw gives the value on the wire."""
    sim.set(3, "control_mode=32")
    r = sim("get", "3", param)
    assert r.exit_code == 0, r.stderr
    assert r.stdout == bare + "\n"
    r = sim("get", "3", param, "--raw")
    assert r.exit_code == 0, r.stderr
    assert r.stdout == raw + "\n"


def test_get_json_carries_value_raw_and_unit(sim: Sim) -> None:
    """Position in rad (scaled from counts by the model) and the counts as raw."""
    assert sim.sim("set", "2", "position=1.25").exit_code == 0
    r = sim("get", "2", "position", "control_mode", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    assert doc["schema"] == "tkcli.get/1" and doc["node_id"] == 2 and doc["tk"] is True
    pos = doc["params"]["position"]
    assert abs(pos["value"] - 1.25) < 1e-4 and pos["unit"] == "rad"
    assert pos["raw"] == round(1.25 * 524288 / (2 * math.pi))  # counts: 2**19 per turn
    mode = doc["params"]["control_mode"]
    assert mode["value"] == "position" and mode["raw"] == 8 and mode["unit"] is None


def test_get_of_a_fault_code_decodes_it(sim: Sim) -> None:
    assert sim.sim("inject", "5", "over-current").exit_code == 0
    assert sim("get", "5", "last_fault").stdout == "0x3000\n"
    r = sim("get", "5", "last_fault", "--json")
    check_schema(r.json)
    fault = r.json["params"]["last_fault"]["fault"]
    assert fault["slug"] == "over-current" and fault["hex"] == "0x3000"


def test_get_position_of_an_unknown_model_is_in_counts(sim: Sim) -> None:
    """A TK actuator of a model tkcli has no file for: no SI scale, so the unit says
    counts instead of pretending rad."""
    _edit_state(sim, 3, product_code=0xBEEF)
    r = sim("get", "3", "position", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert r.json["params"]["position"]["unit"] == "counts"
    assert r.json["model"] is None


def test_get_of_a_tk_parameter_on_a_foreign_device_is_refused(
        sim: Sim, recorder: Recorder, foreign: Foreign) -> None:
    """kp of another vendor's device: exit 9 "not a TK actuator", nothing of 0x2000+
    read; its CiA 301 objects are read."""
    r = sim("get", str(FOREIGN_ID), "kp")
    assert r.exit_code == 9, r.stderr
    assert f"node {FOREIGN_ID} is not a TK actuator: vendor 0x00000001, product " \
           "0x00001234" in r.stderr
    assert r.stderr.count("\n") == 1
    r = sim("get", str(FOREIGN_ID), "serial", "statusword", "--json")
    assert r.exit_code == 9
    assert r.json["error"]["type"] == "not_tk"
    assert _tk_reads(recorder, FOREIGN_ID) == []
    r = sim("get", str(FOREIGN_ID), "serial", "device_name", "heartbeat", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    values = {k: v["value"] for k, v in r.json["params"].items()}
    assert values == {"serial": 777001, "device_name": "Gripper G2", "heartbeat": 0}
    assert r.json["tk"] is False
    assert sim("get", str(FOREIGN_ID), "serial").stdout == "777001\n"
    assert _tk_reads(recorder, FOREIGN_ID) == []


def test_get_of_a_shared_id_is_ambiguous(sim: Sim, recorder: Recorder) -> None:
    serials = _duplicate_3(sim)
    r = sim("get", "3", "kp")
    assert r.exit_code == 9, r.stderr
    assert "node ID 3 is answered by 2 devices" in r.stderr and "ambiguous" in r.stderr
    for s in serials:
        assert str(s) in r.stderr
    assert _tk_reads(recorder, 3) == []


def test_get_invalid_answer_is_exit_5(sim: Sim) -> None:
    sim.set(3, "malformed=true")
    r = sim("get", "3", "kp")
    assert r.exit_code == 5, r.stderr
    assert "invalid answer from node 3" in r.stderr
    assert "internal error" not in r.stderr


def test_get_mistyped_name_suggests_one(sim: Sim, recorder: Recorder) -> None:
    r = sim("get", "3", "winding_tmp")
    assert r.exit_code == 2
    assert "did you mean 'winding_temp'?" in r.stderr
    assert "see 'tkcli get -h'" in r.stderr
    assert recorder.tool_frames() == []


# -- sdo read --------------------------------------------------------------------------------


def test_sdo_read_by_index_and_name(sim: Sim) -> None:
    """sdo read of 0x1018:4 and of 'serial' agree; the TK EDS gives the type."""
    a = sim("sdo", "read", "3", "0x1018:4", "--json").json
    b = sim("sdo", "read", "3", "serial", "--json").json
    c = sim("sdo", "read", "3", "1018sub4", "--json").json
    for d in (a, b, c):
        check_schema(d)
    assert a["value"] == b["value"] == c["value"] == 24110079
    assert a["type"] == "u32" and a["hex"] == "0x016FE3FF" and a["type_source"] == "tk-eds"
    assert a["raw_hex"] == "ffe36f01" and a["size"] == 4
    assert sim("sdo", "read", "3", "0x1018:4").stdout == "24110079 (0x016FE3FF)\n"


def test_sdo_read_of_an_unknown_object_is_sent_and_refused(sim: Sim,
                                                           recorder: Recorder) -> None:
    """An object in no dictionary is still asked for: the device's abort is the answer,
    exit 5 (not a usage error)."""
    r = sim("sdo", "read", "1", "0x2999")
    assert r.exit_code == 5, r.stderr
    assert "SDO abort 0x06020000" in r.stderr
    assert (1_000_000, 0x601, bytes([0x40, 0x99, 0x29, 0, 0, 0, 0, 0])) \
        in recorder.tool_frames()
    r = sim("sdo", "read", "1", "0x2999", "--json")
    check_schema(r.json)
    assert r.json["error"]["abort_code"] == 0x06020000
    assert r.json["error"]["abort_code_hex"] == "0x06020000"


def test_sdo_read_type_hex_and_explicit_types(sim: Sim) -> None:
    r = sim("sdo", "read", "3", "0x2010", "--type", "hex", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert r.json["value"] == "0000a041" and r.json["type"] == "hex"  # 20.0 as REAL32
    assert r.json["type_source"] == "option"
    assert sim("sdo", "read", "3", "0x2010", "--type", "hex").stdout == "00 00 a0 41\n"
    assert sim("sdo", "read", "3", "0x2010", "--type", "u32").stdout == \
        "1101004800 (0x41A00000)\n"
    assert sim("sdo", "read", "3", "0x6041", "--type", "u16").stdout == "576 (0x0240)\n"


def test_sdo_read_on_a_foreign_device(sim: Sim, recorder: Recorder, foreign: Foreign) -> None:
    """Raw access reaches any device: a type from --type or --eds; CiA 301 objects by
    the standard; anything else shown as hex. TK names are refused there (exit 9)."""
    r = sim("sdo", "read", str(FOREIGN_ID), "0x2010", "--type", "u32")
    assert r.exit_code == 0, r.stderr
    assert r.stdout == "100 (0x00000064)\n"
    r = sim("sdo", "read", str(FOREIGN_ID), "0x2000")
    assert r.exit_code == 0, r.stderr
    assert r.stdout == "68 65 6c 6c 6f\n"  # "hello": no type known, shown as bytes
    assert "no dictionary" in r.stderr
    r = sim("sdo", "read", str(FOREIGN_ID), "0x2000", "--eds", FOREIGN_EDS, "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert r.json["value"] == "hello" and r.json["type"] == "str"
    assert r.json["type_source"] == "eds" and r.json["name"] == "Greeting"
    r = sim("sdo", "read", str(FOREIGN_ID), "0x2001", "--eds", FOREIGN_EDS)
    assert r.stdout == "-5 (0xFFFB)\n"  # INTEGER16 in its EDS
    r = sim("sdo", "read", str(FOREIGN_ID), "0x1018:4", "--json")
    assert r.json["value"] == 777001 and r.json["type_source"] == "cia301"
    r = sim("sdo", "read", str(FOREIGN_ID), "kp")
    assert r.exit_code == 9, r.stderr
    assert "not a TK actuator" in r.stderr
    reads = _tk_reads(recorder, FOREIGN_ID)
    assert 0x2010 not in reads[reads.index(0x2001) + 1:]  # nothing sent for `kp`


def test_sdo_read_of_a_shared_id_is_ambiguous(sim: Sim, recorder: Recorder) -> None:
    serials = _duplicate_3(sim)
    r = sim("sdo", "read", "3", "0x2010")
    assert r.exit_code == 9, r.stderr
    for s in serials:
        assert str(s) in r.stderr
    assert _tk_reads(recorder, 3) == []


def test_sdo_read_invalid_answer_is_exit_5(sim: Sim) -> None:
    sim.set(3, "malformed=true")
    r = sim("sdo", "read", "3", "0x1018:4")
    assert r.exit_code == 5, r.stderr
    assert "invalid answer from node 3" in r.stderr


@pytest.mark.parametrize("args, expected", [
    (("0x20000",), "unknown object"),
    (("0x1018:256",), "unknown object"),
    (("stiffness",), "unknown object"),
    (("0x2010", "--type", "u128"), "'u128' is not one of"),
    (("0x2010", "--eds", "/nonexistent.eds"), "cannot read the EDS"),
    (("0x2010", "--eds", "."), "not a regular file"),
])
def test_sdo_read_bad_input_exits_2_without_frames(sim: Sim, recorder: Recorder,
                                                   args: tuple[str, ...],
                                                   expected: str) -> None:
    r = sim("sdo", "read", "3", *args)
    assert r.exit_code == 2
    assert expected in r.stderr
    assert r.stderr.count("\n") == 1
    assert recorder.tool_frames() == []


# -- sdo write -------------------------------------------------------------------------------


def test_sdo_write_reads_back(sim: Sim, recorder: Recorder) -> None:
    """sdo write: the download, then an upload of the same object to verify."""
    r = sim("sdo", "write", "3", "0x1017", "500", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert r.json["verified"] is True and r.json["written"] is True
    assert r.json["read_back"] == 500 and r.json["data_hex"] == "f401"
    frames = [f[2] for f in recorder.requests(3)]
    write = frames.index(bytes([0x2B, 0x17, 0x10, 0x00, 0xF4, 0x01, 0, 0]))
    assert frames[write + 1] == bytes([0x40, 0x17, 0x10, 0x00, 0, 0, 0, 0])
    assert sim.node(3)["ram"]["heartbeat"] == 500


def test_sdo_write_dry_run_sends_nothing(sim: Sim, recorder: Recorder) -> None:
    """--dry-run prints the exact frame and sends no write."""
    r = sim("sdo", "write", "3", "0x1017", "500", "--dry-run")
    assert r.exit_code == 0, r.stderr
    assert "603#2B171000F4010000" in r.stdout
    assert recorder.downloads() == []


@pytest.mark.parametrize("args", [
    ("3", "0x1017", "500"),
    ("3", "kp", "35.5"),
    ("3", "0x1010:1", "save"),
    (str(FOREIGN_ID), "0x2010", "5", "--type", "u32"),
    (str(FOREIGN_ID), "0x2050", "right jaw", "--type", "str"),
    (str(FOREIGN_ID), "0x2050", "far left jaw", "--eds", FOREIGN_EDS),
])
def test_sdo_write_frames_sent_equal_the_plan(sim: Sim, recorder: Recorder, foreign: Foreign,
                                              args: tuple[str, ...]) -> None:
    """What a write sends is exactly its dry run's writes, in order (segmented included)."""
    r = sim("sdo", "write", *args, "--dry-run", "--json")
    assert r.exit_code == 0, r.stderr
    plan = r.json
    check_schema(plan)
    assert recorder.sent() == []
    r = sim("sdo", "write", *args)
    assert r.exit_code == 0, r.stderr
    node = int(args[0])
    assert recorder.sent() == plan_frames(plan, node) != []


def test_sdo_write_on_a_foreign_device(sim: Sim, recorder: Recorder, foreign: Foreign) -> None:
    """Raw access is generic: a u32 to the foreign 0x2010, a string (segmented download)
    to its 0x2050; both read back and verified."""
    r = sim("sdo", "write", str(FOREIGN_ID), "0x2010", "5", "--type", "u32", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert r.json["verified"] is True
    assert foreign.value(0x2010) == (5).to_bytes(4, "little")
    recorder.clear()
    r = sim("sdo", "write", str(FOREIGN_ID), "0x2050", "right jaw", "--type", "str")
    assert r.exit_code == 0, r.stderr
    assert "verified" in r.stdout
    assert foreign.value(0x2050) == b"right jaw"
    initiate = [f for f in recorder.downloads(FOREIGN_ID, 0x2050)]
    assert [f[2][0] for f in initiate] == [0x21]  # segmented, size indicated
    assert int.from_bytes(initiate[0][2][4:8], "little") == 9
    r = sim("sdo", "read", str(FOREIGN_ID), "0x2050", "--eds", FOREIGN_EDS)
    assert r.stdout == "right jaw\n"


def test_sdo_write_without_a_type_needs_one(sim: Sim, recorder: Recorder,
                                            foreign: Foreign) -> None:
    """No dictionary knows the object: a number is refused (exit 2, nothing written)
    naming --type and --eds; bytes written as hex pairs are sent as they are."""
    r = sim("sdo", "write", str(FOREIGN_ID), "0x2010", "5")
    assert r.exit_code == 2
    assert "--type" in r.stderr and "--eds" in r.stderr
    assert recorder.downloads() == []
    recorder.clear()
    r = sim("sdo", "write", "3", "0x2999", "5")
    assert r.exit_code == 2
    assert recorder.tool_frames() == []  # no node can know 0x2999: refused before the bus
    r = sim("sdo", "write", str(FOREIGN_ID), "0x2010", "07:00:00:00")
    assert r.exit_code == 0, r.stderr
    assert foreign.value(0x2010) == bytes([7, 0, 0, 0])


def test_sdo_write_of_an_unknown_object_is_sent_and_refused(sim: Sim) -> None:
    r = sim("sdo", "write", "3", "0x2999", "0a:00", "--json")
    assert r.exit_code == 5, r.stderr
    assert r.json["error"]["abort_code"] == 0x06020000
    r = sim("sdo", "write", "3", "0x2999", "10", "--type", "u16")
    assert r.exit_code == 5 and "0x06020000" in r.stderr


def test_sdo_write_save_makes_a_backup(sim: Sim, isolated: Path) -> None:
    """A store (0x1010 save) to a TK actuator: a backup file is written first."""
    assert sim("sdo", "write", "3", "kp", "42").exit_code == 0
    r = sim("sdo", "write", "3", "0x1010:1", "save", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert r.json["verified"] is None and r.json["data_hex"] == SAVE_BYTES[4:].hex()
    files = backups(isolated)
    assert len(files) == 1 and files[0].name.startswith("24110079-")
    assert r.json["backup"] == str(files[0])
    doc = load_backup(files[0])
    assert doc["nodes"][3]["impedance"]["kp"] == 42.0
    assert doc["nodes"][3]["serial"] == 24110079
    assert sim.node(3)["eeprom"]["kp"] == 42.0


def test_sdo_write_load_to_a_tk_actuator_is_backed_up(sim: Sim, isolated: Path) -> None:
    """0x1011 'load' restores the defaults at the next reset: a persistent change, backed
    up first (with the values it is about to lose)."""
    assert sim("set", "3", "kp=42", "--save").exit_code == 0
    before = set(backups(isolated))
    r = sim("sdo", "write", "3", "0x1011:1", "load")
    assert r.exit_code == 0, r.stderr
    (new,) = set(backups(isolated)) - before
    assert load_backup(new)["nodes"][3]["impedance"]["kp"] == 42.0
    assert sim.sim("power-cycle", "3").exit_code == 0
    assert sim("get", "3", "kp").stdout == "20.0\n"


def test_sdo_write_to_a_shared_id_is_refused(sim: Sim, recorder: Recorder) -> None:
    serials = _duplicate_3(sim)
    r = sim("sdo", "write", "3", "0x1017", "250")
    assert r.exit_code == 9, r.stderr
    assert "node ID 3 is answered by 2 devices" in r.stderr
    for s in serials:
        assert str(s) in r.stderr
    assert recorder.downloads() == []


def test_sdo_write_of_read_only_object_after_identity(sim: Sim, recorder: Recorder) -> None:
    """0x2030 is read-only on a TK actuator: known once the node is identified; still
    exit 2 and no write."""
    r = sim("sdo", "write", "3", "0x2030", "20")
    assert r.exit_code == 2
    assert "read-only" in r.stderr
    assert recorder.downloads() == []


@pytest.mark.parametrize("value", ["0x0F", "15", "0x001F", "0f:00"])
def test_controlword_that_enables_asks_for_confirmation(sim: Sim, recorder: Recorder,
                                                        value: str) -> None:
    """A controlword with Enable operation (bits 3 2 1 0 set, 7 clear) is the user's
    explicit act: off a terminal it needs --yes (exit 2 naming the node, nothing sent)."""
    r = sim("sdo", "write", "3", "0x6040", value)
    assert r.exit_code == 2
    assert "ENABLE the drive of node 3" in r.stderr and "--yes" in r.stderr
    assert recorder.tool_frames() == []
    typed = ("--type", "hex") if ":" in value else ()
    r = sim("sdo", "write", "3", "controlword", value, "--yes", *typed)
    assert r.exit_code == 0, r.stderr
    assert len(recorder.downloads(node=3, index=0x6040)) == 1


def test_controlword_that_does_not_enable_needs_no_confirmation(sim: Sim) -> None:
    for value in ("0x06", "0x07", "0x86", "0x00"):
        r = sim("sdo", "write", "3", "0x6040", value)
        assert r.exit_code == 0, (value, r.stderr)


@pytest.mark.parametrize("args, expected", [
    (("kp", "600"), "kp=600 is out of range; allowed: 0 to 500 Nm/rad"),
    (("kd", "nan"), "not a finite number"),
    (("winding_temp", "20"), "read-only"),
    (("0x2010", "300", "--type", "u8"), "300 does not fit u8"),
    (("0x2010", "abc", "--type", "f32"), "not a number"),
    (("0x2010", "zz", "--type", "hex"), "not hex bytes"),
    (("0x2000", "1", "--eds", FOREIGN_EDS), "read-only in the EDS"),
])
def test_sdo_write_bad_values_exit_2_without_frames(sim: Sim, recorder: Recorder,
                                                    args: tuple[str, ...],
                                                    expected: str) -> None:
    r = sim("sdo", "write", "3", *args)
    assert r.exit_code == 2
    assert expected in r.stderr
    assert r.stderr.count("\n") == 1
    assert recorder.tool_frames() == []


def test_sdo_write_of_a_negative_value(sim: Sim) -> None:
    """-0.5 is a value, not an option."""
    r = sim("sdo", "write", "3", "theta_ref", "-0.5")
    assert r.exit_code == 0, r.stderr
    assert sim.node(3)["ram"]["theta_ref"] == -0.5


def test_sdo_write_read_back_mismatch_is_exit_6(sim: Sim) -> None:
    sim.set(3, "ignore_next_write=true")
    r = sim("sdo", "write", "3", "0x1017", "250")
    assert r.exit_code == 6, r.stderr
    assert "wrote 250 (0x00FA) but read back 1000 (0x03E8)" in r.stderr
