"""Each exit code of DESIGN §6 (tkcli.errors.EXIT_CODES) has its tests here, through the
real entry point: the code, one line on stderr, the JSON error document with --json."""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import click
import pytest
from conftest import FOREIGN_ID, Foreign, Recorder, Sim, check_schema, invoke

from tkcli.errors import EXIT_CODES

# -- 0: success ------------------------------------------------------------------------------


def test_success_exits_0_and_json_fits_its_schema(sim: Sim) -> None:
    """A job that did everything asked: exit 0, its document, nothing on stderr."""
    r = sim("set", "3", "kp=35", "--json")
    assert r.exit_code == 0, r.stderr
    assert r.stderr == ""
    check_schema(r.json)


# -- 1: internal error -----------------------------------------------------------------------


@pytest.fixture
def broken_command() -> Iterator[None]:
    """`tkcli sim boom`: a throw-away command with a bug, added to the sim group through
    click's public ``add_command`` and removed afterwards."""
    from tkcli.cli.cmd_sim import sim

    @click.command("boom", epilog="Example: tkcli sim boom")
    def boom() -> None:
        raise RuntimeError("boom")

    sim.add_command(boom)
    try:
        yield
    finally:
        sim.commands.pop("boom", None)


def test_internal_error_exits_1_and_says_how_to_report(broken_command: None) -> None:
    """A bug (an unexpected exception) is exit 1 with a report hint, no traceback."""
    r = invoke("sim", "boom")
    assert r.exit_code == 1
    assert r.stderr.count("\n") == 1
    assert "internal error: RuntimeError: boom" in r.stderr
    assert "report" in r.stderr and "--debug" in r.stderr
    assert "Traceback" not in r.stderr


def test_internal_error_json_and_debug(broken_command: None) -> None:
    """With --json the bug is an error document of type internal; --debug adds the
    traceback."""
    r = invoke("--json", "sim", "boom")
    assert r.exit_code == 1
    check_schema(r.json)
    assert r.json["error"]["type"] == "internal" and r.json["error"]["exit_code"] == 1
    r = invoke("--debug", "sim", "boom")
    assert r.exit_code == 1 and "Traceback" in r.stderr


# -- 2: usage --------------------------------------------------------------------------------


@pytest.mark.parametrize(("args", "help_of"), [
    (["-i", "sim", "get", "7", "--bogus"], "tkcli get"),
    (["-i", "sim", "set", "7", "--bogus"], "tkcli set"),
    (["-i", "sim", "set-impedance", "7", "--bogus"], "tkcli set-impedance"),
    (["sim", "set", "3", "--bogus"], "tkcli sim set"),
    (["sim", "inject"], "tkcli sim inject"),
    (["sim", "bogus"], "tkcli sim"),
    (["bogus"], "tkcli"),
])
def test_usage_error_points_at_the_help_of_the_command_given(sim: Sim, recorder: Recorder,
                                                             args: list[str],
                                                             help_of: str) -> None:
    """A usage error names the help of the command that was actually given (click's own
    context), in one line; nothing is sent."""
    r = invoke(*args[:2], "-c", sim.channel, *args[2:]) if args[0] == "-i" else invoke(*args)
    assert r.exit_code == 2
    assert r.stderr.count("\n") == 1
    assert r.stderr.rstrip().endswith(f"(see '{help_of} -h')"), r.stderr
    assert recorder.tool_frames() == []


def test_usage_error_json_document(sim: Sim) -> None:
    """With --json a usage error is the error document (type usage, exit_code 2)."""
    r = sim("set", "3", "kp=600", "--json")
    assert r.exit_code == 2
    check_schema(r.json)
    assert r.json["error"]["type"] == "usage" and r.json["error"]["exit_code"] == 2


def test_missing_node_exits_4_with_one_line(sim: Sim) -> None:
    """A node that does not answer: exit 4, one line on stderr, no traceback."""
    r = invoke("-i", "sim", "-c", sim.channel, "--timeout", "0.05", "get", "9", "kp")
    assert r.exit_code == 4
    assert r.stderr.count("\n") == 1
    assert "node 9 did not answer" in r.stderr
    assert "Traceback" not in r.stderr


def test_missing_node_json_error_document(sim: Sim) -> None:
    """With --json the failure is an error document on stdout."""
    r = invoke("-i", "sim", "-c", sim.channel, "--timeout", "0.05", "get", "9", "kp", "--json")
    assert r.exit_code == 4
    doc = r.json
    err = doc["error"]
    assert err["type"] == "no_response" and err["node"] == 9 and err["exit_code"] == 4
    assert err["hint"]


def test_sdo_abort_exits_5_with_code_and_text(sim: Sim) -> None:
    """A store with a wrong signature: the device's abort code and its meaning, exit 5."""
    r = sim("sdo", "write", "3", "0x1010:1", "0x12345678")
    assert r.exit_code == 5
    assert "0x08000020" in r.stderr
    assert "Data cannot be transferred or stored to the application" in r.stderr


def test_device_range_abort_exits_5(sim: Sim) -> None:
    """tau_sat above a TK-A40's rated torque: the device refuses (0x06090031), exit 5."""
    r = sim("sdo", "write", "4", "0x2013", "60", "--json")
    assert r.exit_code == 5
    doc = r.json
    assert doc["error"]["abort_code"] == 0x06090031
    assert doc["error"]["abort_code_hex"] == "0x06090031"


def test_read_only_object_refused_before_sending(sim: Sim, recorder: Recorder) -> None:
    """A write to a read-only object is a usage error; nothing is sent."""
    r = sim("sdo", "write", "3", "winding_temp", "20")
    assert r.exit_code == 2
    assert "read-only" in r.stderr
    assert recorder.tool_frames() == []


def test_interface_that_cannot_be_opened_exits_3() -> None:
    """An interface that does not exist: exit 3 with a hint."""
    r = invoke("-i", "nosuchinterface", "scan")
    assert r.exit_code == 3
    assert "cannot open CAN interface" in r.stderr
    assert "-i sim" in r.stderr
    assert "Traceback" not in r.stderr


def test_no_interface_configured_exits_3_naming_sim() -> None:
    """No -i, no env, no python-can config: exit 3 with the hint to try -i sim."""
    r = invoke("scan")
    assert r.exit_code == 3
    assert "-i sim" in r.stderr


def test_env_var_selects_the_interface(sim: Sim, monkeypatch: pytest.MonkeyPatch) -> None:
    """TKCLI_INTERFACE and TKCLI_CHANNEL stand in for -i and -c."""
    monkeypatch.setenv("TKCLI_INTERFACE", "sim")
    monkeypatch.setenv("TKCLI_CHANNEL", sim.channel)
    r = invoke("get", "3", "kp")
    assert r.exit_code == 0 and r.stdout == "20.0\n"


def test_option_beats_env_var(sim: Sim, monkeypatch: pytest.MonkeyPatch) -> None:
    """-i on the command line wins over TKCLI_INTERFACE."""
    monkeypatch.setenv("TKCLI_INTERFACE", "nosuchinterface")
    r = invoke("-i", "sim", "-c", sim.channel, "get", "3", "kp")
    assert r.exit_code == 0


def test_python_can_config_is_the_last_resort(sim: Sim, monkeypatch: pytest.MonkeyPatch) -> None:
    """CAN_INTERFACE (python-can's own configuration) is used when nothing else is set."""
    monkeypatch.setenv("CAN_INTERFACE", "nosuchinterface")
    r = invoke("scan")
    assert r.exit_code == 3
    assert "nosuchinterface" in r.stderr


def test_bad_option_exits_2_one_line(sim: Sim, recorder: Recorder) -> None:
    """An unknown option: exit 2, one line, zero frames."""
    r = sim("scan", "--frobnicate")
    assert r.exit_code == 2
    assert r.stderr.count("\n") == 1 and "--frobnicate" in r.stderr
    assert recorder.tool_frames() == []


def test_bad_bitrate_exits_2(sim: Sim, recorder: Recorder) -> None:
    """-b 33x is not a bitrate."""
    r = invoke("-i", "sim", "-c", sim.channel, "-b", "33x", "scan")
    assert r.exit_code == 2
    assert "invalid bitrate" in r.stderr
    assert recorder.tool_frames() == []


def test_out_of_range_value_exits_2_without_frames(sim: Sim, recorder: Recorder) -> None:
    """sdo write of kp=600 names the range and sends nothing."""
    r = sim("sdo", "write", "3", "kp", "600")
    assert r.exit_code == 2
    assert "kp=600 is out of range; allowed: 0 to 500 Nm/rad" in r.stderr
    assert recorder.tool_frames() == []


def test_nan_is_refused(sim: Sim, recorder: Recorder) -> None:
    """NaN and inf are never sent."""
    for bad in ("nan", "inf"):
        r = sim("sdo", "write", "3", "kd", bad)
        assert r.exit_code == 2, bad
    assert recorder.tool_frames() == []


def test_unknown_parameter_lists_the_known_ones(sim: Sim) -> None:
    """get of an unknown name: exit 2 naming what exists."""
    r = sim("get", "3", "stiffness")
    assert r.exit_code == 2
    assert "unknown parameter 'stiffness'" in r.stderr and "kp" in r.stderr




def test_debug_shows_traceback_for_errors(sim: Sim) -> None:
    """--debug adds the traceback that is otherwise hidden."""
    r = invoke("-i", "sim", "-c", sim.channel, "--debug", "--timeout", "0.05", "get", "9", "kp")
    assert r.exit_code == 4
    assert "Traceback" in r.stderr




# -- 3: bus unavailable ----------------------------------------------------------------------


def test_bus_that_cannot_be_opened_is_exit_3_for_a_write_too(sim: Sim) -> None:
    """No interface, or one that cannot be opened: exit 3 before any job runs."""
    r = invoke("-i", "nosuchinterface", "mode", "3", "--json")
    assert r.exit_code == 3
    check_schema(r.json)
    assert r.json["error"]["type"] == "bus"
    assert invoke("set", "3", "kp=30").exit_code == 3


# -- 4: no response --------------------------------------------------------------------------


def test_absent_node_of_a_write_is_exit_4(sim: Sim, recorder: Recorder) -> None:
    """A named node that does not answer: exit 4, nothing written."""
    r = sim("--timeout", "0.05", "mode", "9", "torque", "--json")
    assert r.exit_code == 4
    check_schema(r.json)
    assert r.json["error"]["node"] == 9
    assert recorder.downloads() == []


# -- 5: refused by the device, invalid answer ------------------------------------------------


@pytest.mark.parametrize("switch", ["garble=true", "malformed=true"])
def test_invalid_answers_exit_5(sim: Sim, switch: str) -> None:
    """A node answering garbage (a bad command byte, a short frame) is "invalid answer
    from node N", exit 5, never an internal error."""
    sim.set(2, switch)
    r = sim("mode", "2")
    assert r.exit_code == 5, r.stderr
    assert "invalid answer" in r.stderr and "node 2" in r.stderr
    assert "Traceback" not in r.stderr


def test_refused_save_exits_5(sim: Sim) -> None:
    """The device refuses the store (abort 0x06060000): exit 5 with the code."""
    sim.set(3, "refuse_next_save=true")
    r = sim("save", "3")
    assert r.exit_code == 5
    assert "0x06060000" in r.stderr


# -- 6: verification failed ------------------------------------------------------------------


def test_read_back_that_differs_is_exit_6(sim: Sim) -> None:
    """The device confirms the write but keeps the old value: exit 6."""
    sim.set(3, "ignore_next_write=true")
    r = sim("mode", "3", "impedance", "--json")
    assert r.exit_code == 6
    check_schema(r.json)
    assert sim.node(3)["ram"]["control_mode"] == 8


# -- 7: partial ------------------------------------------------------------------------------


def test_some_nodes_failed_is_exit_7_listing_each(sim: Sim) -> None:
    """Three nodes, one of which refuses: the others are done, the job exits 7."""
    sim.set(2, "ignore_next_write=true")
    r = sim("set-impedance", "1-3", "--kp", "30", "--yes", "--json")
    assert r.exit_code == 7, r.stderr
    check_schema(r.json)
    nodes = r.json["error"]["result"]["nodes"]
    assert [n["ok"] for n in nodes] == [True, False, True]
    assert [sim.node(n)["ram"]["kp"] for n in (1, 2, 3)] == [30.0, 20.0, 30.0]


# -- 8: fault active -------------------------------------------------------------------------


def test_active_fault_is_exit_8(sim: Sim) -> None:
    """`faults` of a node with an injected fault: exit 8."""
    assert sim.sim("inject", "3", "over-current").exit_code == 0
    r = sim("faults", "3", "--json")
    assert r.exit_code == 8
    check_schema(r.json)


# -- 9: mismatch -----------------------------------------------------------------------------


def test_foreign_node_is_exit_9(sim: Sim, recorder: Recorder, foreign: Foreign) -> None:
    """A write addressed to another vendor's device: exit 9, nothing sent to it."""
    r = sim("mode", str(FOREIGN_ID), "torque", "--json")
    assert r.exit_code == 9
    check_schema(r.json)
    assert r.json["error"]["type"] == "not_tk"
    assert recorder.downloads(FOREIGN_ID) == []


def test_shared_id_is_exit_9(sim: Sim, recorder: Recorder) -> None:
    """Two actuators on ID 3: a write there is exit 9, nothing sent to it."""
    assert sim.sim("init", "--duplicate", "3").exit_code == 0
    r = sim("mode", "3", "torque")
    assert r.exit_code == 9
    assert recorder.downloads(3) == []


# -- 130: interrupted ------------------------------------------------------------------------


def _bench_busy(state: Path) -> bool:
    """Another process holds the state file's lock: its -i sim bench is running."""
    lock = state.with_name(state.name + ".lock")
    if not lock.exists():
        return False
    with open(lock, "a+") as fh:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
    return False


def test_ctrl_c_is_exit_130_without_traceback(sim: Sim) -> None:
    """Ctrl-C (SIGINT) while a job waits on slow nodes: exit 130, one account, no
    traceback. The nodes answer after 1 s each, so the job is far from done when the signal
    comes; the test waits only for the bench to be running."""
    sim.set("all", "latency_ms=1000")
    proc = subprocess.Popen([sys.executable, "-m", "tkcli", "-i", "sim", "-c", sim.channel,
                             "--timeout", "5", "set-impedance", "all", "--kp", "30", "--yes"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, TKCLI_SIM_STATE=str(sim.state)))
    try:
        deadline = time.monotonic() + 60  # a bound against a hang, not a measurement
        while not _bench_busy(sim.state):
            assert proc.poll() is None and time.monotonic() < deadline, "never started"
            time.sleep(0.01)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert "interrupted" in (out + err)


def test_every_exit_code_has_a_section_here() -> None:
    """This file has a test section per code of tkcli.errors.EXIT_CODES."""
    text = Path(__file__).read_text(encoding="utf-8")
    missing = [code for code, _ in EXIT_CODES if f"\n# -- {code}: " not in text]
    assert missing == []
