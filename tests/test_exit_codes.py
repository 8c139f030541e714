"""Each exit code of DESIGN §6 that the read commands can produce."""

from __future__ import annotations

from conftest import Recorder, Sim, invoke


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
    assert isinstance(doc, dict)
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
    assert isinstance(doc, dict)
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


def test_env_var_selects_the_interface(sim: Sim, monkeypatch: object) -> None:
    """TKCLI_INTERFACE and TKCLI_CHANNEL stand in for -i and -c."""
    import pytest

    assert isinstance(monkeypatch, pytest.MonkeyPatch)
    monkeypatch.setenv("TKCLI_INTERFACE", "sim")
    monkeypatch.setenv("TKCLI_CHANNEL", sim.channel)
    r = invoke("get", "3", "kp")
    assert r.exit_code == 0 and r.stdout == "20.0\n"


def test_option_beats_env_var(sim: Sim, monkeypatch: object) -> None:
    """-i on the command line wins over TKCLI_INTERFACE."""
    import pytest

    assert isinstance(monkeypatch, pytest.MonkeyPatch)
    monkeypatch.setenv("TKCLI_INTERFACE", "nosuchinterface")
    r = invoke("-i", "sim", "-c", sim.channel, "get", "3", "kp")
    assert r.exit_code == 0


def test_python_can_config_is_the_last_resort(sim: Sim, monkeypatch: object) -> None:
    """CAN_INTERFACE (python-can's own configuration) is used when nothing else is set."""
    import pytest

    assert isinstance(monkeypatch, pytest.MonkeyPatch)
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


def test_garbled_answers_exit_5(sim: Sim) -> None:
    """A node answering garbage is reported as an invalid answer, exit 5 (DESIGN §7)."""
    assert sim.sim("set", "2", "garble=true").exit_code == 0
    r = sim("get", "2", "kp")
    assert r.exit_code == 5
    assert "invalid answer from node 2" in r.stderr


def test_debug_shows_traceback_for_errors(sim: Sim) -> None:
    """--debug adds the traceback that is otherwise hidden."""
    r = invoke("-i", "sim", "-c", sim.channel, "--debug", "--timeout", "0.05", "get", "9", "kp")
    assert r.exit_code == 4
    assert "Traceback" in r.stderr


def test_internal_error_exits_1_and_says_how_to_report(sim: Sim, monkeypatch: object) -> None:
    """A bug (an unexpected exception) is exit 1 with a report hint, no traceback."""
    import pytest

    import tkcli.ops.scan

    assert isinstance(monkeypatch, pytest.MonkeyPatch)

    def broken(*args: object) -> None:
        raise RuntimeError("boom")

    monkeypatch.setattr(tkcli.ops.scan, "run", broken)
    r = sim("scan")
    assert r.exit_code == 1
    assert "internal error: RuntimeError: boom" in r.stderr
    assert "report" in r.stderr and "--debug" in r.stderr
    assert "Traceback" not in r.stderr
