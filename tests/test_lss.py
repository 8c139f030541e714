"""lss scan|assign|identify|store against the sim's CiA 305 LSS slaves (`sim init --lss`)."""

from __future__ import annotations

from conftest import Recorder, Sim, check_schema, plan_frames

FIRST, SECOND, THIRD = 24110005, 24110042, 24110079
LSS_MASTER = 0x7E5
# on the instant wire (`sim init --wire instant`) a timeout counts only once the sim has
# handled every frame: 1 ms per LSS answer is safe there and keeps the fastscans short.
# On the timed wire (the default) an answer takes its wire time: the tests that use it
# keep the timeout derived from the bitrate.
FAST = ("--lss-timeout", "0.001")
SDO_FAST = ("--timeout", "0.05")  # the free-ID probe of assign: nothing answers there
QUERIES = {0x51, 0x5A, 0x5B, 0x5C, 0x5D, 0x5E}  # fastscan and inquiries: they change nothing


def lss_frames(recorder: Recorder) -> list[str]:
    return [f"{f[1]:03X}#{f[2].hex().upper()}" for f in recorder.frames if f[1] == LSS_MASTER]


def changing(recorder: Recorder) -> list[str]:
    """LSS and NMT frames that change something (not a fastscan or an inquiry)."""
    return [f"{f[1]:03X}#{f[2].hex().upper()}" for f in recorder.frames
            if (f[1] == LSS_MASTER and f[2][0] not in QUERIES) or f[1] == 0]


def test_lss_scan_without_lss_says_the_nodes_do_not_answer_it(sim: Sim,
                                                               recorder: Recorder) -> None:
    """The default bench has no LSS: exit 4 after a handful of frames (no long scan)."""
    r = sim("lss", "scan", "--json")
    assert r.exit_code == 4
    assert "do not answer LSS" in r.stderr
    check_schema(r.json)
    # the fastscan reset, then identify remote slave (6 frames) per TK product (2 shipped)
    assert len(lss_frames(recorder)) == 1 + 6 * 2


def test_lss_scan_lists_every_unconfigured_tk_actuator_and_selects_none(
        sim: Sim, recorder: Recorder) -> None:
    assert sim.sim("init", "--factory", "4", "--lss", "--generic", "unconfigured").exit_code == 0
    r = sim("lss", "scan", "--json")  # the timed wire, the timeout from the bitrate
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    found = {(a["serial"], a["model"]) for a in r.json["found"]}
    assert found == {(FIRST, "TK-A80"), (SECOND, "TK-A80"), (THIRD, "TK-A80"),
                     (24110116, "TK-A40")}
    assert all(a["vendor_id_hex"] == "0x0000054B" for a in r.json["found"])
    for a in sim.nodes():  # nothing selected, configured or stored: the scan only looked
        assert (a["lss_selected"], a["lss_configured"], a["lss_stored"]) == (0, 0, 0)
    assert not [f for f in lss_frames(recorder) if f[4:6] != "51"]  # fastscan frames only


def test_lss_assign_gives_an_id_stores_it_and_verifies(sim: Sim, recorder: Recorder) -> None:
    assert sim.sim("init", "--factory", "3", "--lss", "--wire", "instant").exit_code == 0
    assert sim("lss", "scan", *FAST).exit_code == 0
    dry = sim(*SDO_FAST, "lss", "assign", str(SECOND), "9", "--dry-run", "--json")
    assert dry.exit_code == 0, dry.stderr
    check_schema(dry.json)
    recorder.clear()
    r = sim(*SDO_FAST, "lss", "assign", str(SECOND), "9", "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert r.json["verified"] and r.json["stored"] and r.json["was_unconfigured"]
    assert changing(recorder) == plan_frames(dry.json)
    by_serial = {a["serial"]: a for a in sim.nodes()}
    assert by_serial[SECOND]["node_id"] == 9 and by_serial[SECOND]["saved_node_id"] == 9
    assert by_serial[FIRST]["node_id"] is None  # the others stay unconfigured
    assert (by_serial[FIRST]["lss_selected"], by_serial[FIRST]["lss_configured"]) == (0, 0)
    sim.sim("power-cycle", "--serial", str(SECOND))
    assert sim.node(9)["serial"] == SECOND
    r = sim("lss", "scan", *FAST, "--json")
    assert {a["serial"] for a in r.json["found"]} == {FIRST, THIRD}


def test_lss_assign_without_store_is_lost_at_power_cycle_and_store_keeps_it(sim: Sim) -> None:
    assert sim.sim("init", "--factory", "2", "--lss", "--wire", "instant").exit_code == 0
    assert sim("lss", "scan", *FAST).exit_code == 0
    r = sim(*SDO_FAST, "lss", "assign", str(FIRST), "4", "--no-store", "--yes")
    assert r.exit_code == 0, r.stderr
    assert "not stored" in r.stdout
    r = sim("lss", "identify", str(FIRST), "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert (r.json["node_id"], r.json["configured"]) == (4, True)
    assert r.json["read"]["serial"] == FIRST
    r = sim("lss", "store", str(FIRST), "--yes", "--json")
    assert r.exit_code == 0 and r.json["stored"], r.stderr
    check_schema(r.json)
    sim.sim("power-cycle", "all")
    assert sim.node(4)["serial"] == FIRST
    # the other one was only assigned, never stored: unconfigured again after power-up
    assert sim(*SDO_FAST, "lss", "assign", str(SECOND), "5", "--no-store", "--yes").exit_code == 0
    sim.sim("power-cycle", "all")
    assert {a["serial"]: a["node_id"] for a in sim.nodes()}[SECOND] is None


def test_lss_assign_moves_a_configured_node_by_reset_comm_to_its_old_id(
        sim: Sim, recorder: Recorder) -> None:
    assert sim.sim("init", "--nodes", "5", "--lss").exit_code == 0
    r = sim("lss", "assign", str(FIRST), "12", "--product", str(0xA080),
            "--revision", str(0x00010002), "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert r.json["previous_node_id"] == 5 and r.json["reset_sent"] and r.json["verified"]
    assert recorder.nmt() == [(1_000_000, 0, bytes([0x82, 5]))]  # reset-comm to the old ID
    assert sim.node(12)["serial"] == FIRST


def test_lss_assign_refuses_bad_input_before_any_frame(sim: Sim, recorder: Recorder) -> None:
    assert sim.sim("init", "--factory", "2", "--lss").exit_code == 0
    r = sim("lss", "assign", str(FIRST), "64", "--yes")
    assert r.exit_code == 2 and "64" in r.stderr
    r = sim("lss", "assign", str(FIRST), "3", "--yes")  # no scan yet: the address is unknown
    assert r.exit_code == 2 and "lss scan" in r.stderr
    r = sim("lss", "assign", str(FIRST), "3")  # off a terminal without --yes
    assert r.exit_code == 2
    assert lss_frames(recorder) == [] and recorder.tool_frames() == []


def test_lss_assign_refuses_an_id_in_use(sim: Sim, recorder: Recorder) -> None:
    assert sim.sim("init", "--nodes", "3", "--lss").exit_code == 0
    r = sim("lss", "assign", str(FIRST), "3", "--product", str(0xA080),
            "--revision", str(0x00010002), "--yes")
    assert r.exit_code == 2 and "already in use" in r.stderr
    assert lss_frames(recorder) == []


def test_the_lss_slave_configures_and_activates_bit_timing(sim: Sim) -> None:
    """The slave side of configure/activate bit timing and identify (the library master)."""
    from tkcli.link.lss import LssAddress, LssMaster

    assert sim.sim("init", "--nodes", "4", "--lss", "--generic", "unconfigured").exit_code == 0
    address = LssAddress(0x0000054B, 0xA080, 0x00010002, FIRST)
    with sim.link() as link:
        master = LssMaster(link)
        with master.session():
            assert master.identified(0x0000054B, 0xA080)
            assert not master.identified(0x0000054B, 0xA040)
            assert master.any_unconfigured()  # the other vendor's unconfigured slave
            assert master.select(address)
            master.configure_bit_timing(500_000)
            master.store()
            master.activate_bit_timing(10)
            master.switch_waiting()
    assert sim("-b", "500k", "get", "4", "baud").stdout.strip() == "500k"
    by_serial = {a["serial"]: a for a in sim.nodes()}
    assert by_serial[FIRST]["eeprom"]["baud"] == 1
    foreign = next(a for a in sim.nodes() if a["kind"] == "generic")
    assert (foreign["lss_selected"], foreign["lss_configured"], foreign["lss_stored"]) == \
        (0, 0, 0)
