"""tkcli batch (DESIGN §16): many commands in one process on one open bus, each exactly as
it would run alone."""

from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from conftest import DATA, FOREIGN_ID, Foreign, Recorder, Sim, check_schema, invoke, plan_frames

SCRIPT = DATA / "arm-60.tk"
TIMEOUT = "0.1"  # the SDO timeout of these tests: probes of free IDs wait for it


def _lines(doc_text: str) -> list[dict[str, Any]]:
    """The JSON lines of a batch, each checked against its schema (and the line's own
    document against its own)."""
    docs = [json.loads(ln) for ln in doc_text.splitlines()]
    for d in docs:
        check_schema(d)
        result = d.get("result")
        for r in result if isinstance(result, list) else [result]:
            if isinstance(r, dict):
                check_schema(r)
    return docs


def _script(tmp_path: Path, text: str, name: str = "steps.tk") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _commands(path: Path) -> list[list[str]]:
    """The script's commands as a shell gives them to tkcli (without --expect-serial,
    which is the batch's)."""
    out = []
    for raw in path.read_text(encoding="utf-8").splitlines():
        words = shlex.split(raw, comments=True)
        if words:
            if "--expect-serial" in words:
                i = words.index("--expect-serial")
                del words[i:i + 2]
            out.append(words)
    return out


# what the acceptance compares: the configuration, not temperatures, time or backup names
KEPT = ("node_id", "pending_node_id", "saved_node_id", "serial", "baud", "bitrate",
        "nmt_state", "drive_state", "faulted", "fault", "history", "error_register",
        "pending_faults", "ram", "eeprom", "restore_pending", "powered")


def _configuration(sim: Sim, state: Path) -> list[dict[str, Any]]:
    r = invoke("--sim-state", state, "sim", "status", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    return sorted(({k: a[k] for k in KEPT} for a in r.json["actuators"]),
                  key=lambda a: a["serial"])


def test_commissioning_script_as_batch_equals_separate_invocations(
        sim: Sim, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Acceptance: the 60-command commissioning script of a 6-DOF arm, as one batch and as
    60 separate invocations (each its own bus and sim session), leaves the same IDs,
    bitrates, RAM and EEPROM values, modes and faults, with the same exit code per
    command. (The speed of the two is bench/bench_batch.py's business.)"""
    commands = _commands(SCRIPT)
    assert len(commands) == 60
    base = ["-i", "sim", "-c", sim.channel, "--timeout", TIMEOUT]

    alone_state = tmp_path / "alone.json"
    (tmp_path / "alone").mkdir()
    monkeypatch.chdir(tmp_path / "alone")  # dump -o arm.yaml lands here
    assert invoke("--sim-state", alone_state, "sim", "init").exit_code == 0
    runs = [invoke(*base, "--sim-state", alone_state, *words) for words in commands]
    alone = [r.exit_code for r in runs]

    batch_state = tmp_path / "batch.json"
    (tmp_path / "batch").mkdir()
    monkeypatch.chdir(tmp_path / "batch")
    assert invoke("--sim-state", batch_state, "sim", "init").exit_code == 0
    r = invoke(*base, "--sim-state", batch_state, "batch", SCRIPT, "--keep-going", "--json")
    docs = _lines(r.stdout)
    summary = docs[-1]["summary"]
    in_batch = [d["exit_code"] for d in docs[:-1]]

    assert in_batch == alone, [
        (i, " ".join(words), runs[i].stdout + runs[i].stderr, docs[i])
        for i, words in enumerate(commands) if in_batch[i] != alone[i]]
    assert summary["run"] == 60 and summary["not_run"] == []
    # the script meets an absent node (4), a fault (8) and a difference (9) on purpose
    assert sorted(set(alone)) == [0, 4, 8, 9]
    assert r.exit_code == summary["exit_code"] == 7  # some lines failed, most did not
    assert _configuration(sim, batch_state) == _configuration(sim, alone_state)
    final = _configuration(sim, batch_state)
    assert sorted(a["node_id"] for a in final) == [11, 12, 13, 14, 15, 16]
    assert {a["bitrate"] for a in final} == {500_000}
    assert _bus_file(tmp_path / "batch" / "arm.yaml") == \
        _bus_file(tmp_path / "alone" / "arm.yaml")


def _bus_file(path: Path) -> dict[str, Any]:
    import yaml

    doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    doc.pop("comment")  # says when it was written
    return dict(doc)


def test_every_line_is_parsed_before_the_first_runs(sim: Sim, recorder: Recorder,
                                                    tmp_path: Path) -> None:
    """A typo on the last line stops the batch before anything is sent (exit 2, the line
    named, with the 'did you mean' of the single command)."""
    path = _script(tmp_path, "set 3 kp=35 --save\nmode 4 torque\n\nset 5 kpp=3\n")
    r = sim("batch", path)
    assert r.exit_code == 2
    assert "line 4" in r.stderr and "did you mean 'kp'" in r.stderr
    assert recorder.tool_frames() == []
    assert sim.node(3)["ram"]["kp"] == 20.0


@pytest.mark.parametrize("text, message", [
    ("set 3 'kp=35\n", "No closing quotation"),
    ("batch other.tk\n", "cannot run another batch"),
    ("sim serve\n", "runs until it is stopped"),
    ("set 3 -h\n", "help is not a batch line"),
    ("scna\n", "did you mean 'scan'"),
    ("sim set 3 latency_ms=1 --expect-serial 24110079\n", "does not talk to one"),
    ("set-impedance 1-3 --kp 3 --expect-serial 24110079\n", "does not name exactly one"),
    ("get 3 kp --expect-serial x1\n", "is not a serial number"),
])
def test_malformed_lines_are_refused_whole(sim: Sim, recorder: Recorder, tmp_path: Path,
                                           text: str, message: str) -> None:
    r = sim("batch", _script(tmp_path, "get 1 kp\n" + text), "--json")
    assert r.exit_code == 2
    assert message in r.stderr
    check_schema(r.json)  # the one error document; no line ran
    assert recorder.tool_frames() == []


def test_stops_at_the_first_failing_line_with_its_code(sim: Sim, tmp_path: Path) -> None:
    path = _script(tmp_path, "set 3 kp=30\nset 9 kp=31\nset 4 kp=32\n")
    r = sim("--timeout", TIMEOUT, "batch", path)
    assert r.exit_code == 4  # node 9's own code, not a summary 7
    assert "line 2" in r.stderr and "not run: line(s) 3" in r.stderr
    assert "--keep-going" in r.stderr
    assert sim.node(3)["ram"]["kp"] == 30.0
    assert sim.node(4)["ram"]["kp"] == 20.0  # line 3 did not run


def test_keep_going_sums_up_the_lines(sim: Sim, tmp_path: Path) -> None:
    """--keep-going runs on; the exit code is DESIGN §6's sum of the parts."""
    path = _script(tmp_path, "set 3 kp=30\nset 9 kp=31\nset 4 kp=32\n")
    r = sim("--timeout", TIMEOUT, "batch", path, "--keep-going", "--json")
    docs = _lines(r.stdout)
    assert [d["exit_code"] for d in docs[:-1]] == [0, 4, 0]
    assert r.exit_code == 7
    assert sim.node(4)["ram"]["kp"] == 32.0
    only_faults = _script(tmp_path, "sim inject 3 over-current\nfaults 3\nget 3 kp\n",
                          "faults.tk")
    assert sim("batch", only_faults, "--keep-going").exit_code == 8


def test_keep_going_never_passes_a_failed_node_id_change(sim: Sim, tmp_path: Path) -> None:
    path = _script(tmp_path, "set-node-id 7 9 --yes\nset 3 kp=30\n")
    r = sim("--timeout", TIMEOUT, "batch", path, "--keep-going")
    assert r.exit_code == 4
    assert "not run: line(s) 2" in r.stderr
    assert sim.node(3)["ram"]["kp"] == 20.0


def test_expect_serial_pins_the_node(sim: Sim, recorder: Recorder, tmp_path: Path) -> None:
    """A pin that does not hold stops the batch (even with --keep-going) before anything of
    the line is sent to that node: exit 9, both serials named."""
    serial = sim.node(3)["serial"]
    ok = _script(tmp_path, f"set 3 kp=30 --expect-serial {serial}\n", "ok.tk")
    assert sim("batch", ok).exit_code == 0
    assert sim.node(3)["ram"]["kp"] == 30.0
    recorder.clear()
    bad = _script(tmp_path, f"set 3 kp=31 --expect-serial={serial + 1}\nset 4 kp=5\n")
    r = sim("batch", bad, "--keep-going", "--json")
    assert r.exit_code == 9
    docs = _lines(r.stdout)
    err = docs[0]["result"]["error"]
    assert err["type"] == "mismatch" and err["serial"] == serial
    assert str(serial + 1) in err["message"]
    assert docs[-1]["summary"]["not_run"] == [2]
    assert recorder.downloads(3) == [] and recorder.downloads(4) == []
    assert sim.node(3)["ram"]["kp"] == 30.0


def test_follows_set_baud_all_and_says_so(sim: Sim, tmp_path: Path) -> None:
    """After `set-baud all` the lines without -b run at the new rate; a line's own -b
    wins for that line only."""
    path = _script(tmp_path, "set-baud all 500k --yes\nscan --expect 1-6\n"
                             "-b 1M scan --range 1-8\nset 3 kp=33\n")
    r = sim("--timeout", TIMEOUT, "batch", path, "--keep-going", "--json")
    docs = _lines(r.stdout)
    assert [d["exit_code"] for d in docs[:-1]] == [0, 0, 4, 0]
    assert docs[0]["followed_bitrate"] == 500_000
    assert "the nodes run at 500kbit/s after line 1" in r.stderr
    assert docs[1]["result"]["bus"].endswith("@ 500kbit/s)")
    assert sim.node(3)["ram"]["kp"] == 33.0
    assert {a["bitrate"] for a in sim.nodes()} == {500_000}


def test_sim_lines_see_the_state_file_as_it_is_now(sim: Sim, tmp_path: Path) -> None:
    """A sim line between bus lines works on the state file the earlier lines left, and the
    lines after it see what it changed."""
    path = _script(tmp_path, "set 3 kp=30\nsim set 3 winding_temp=95\nfaults 3\n"
                             "sim set 3 winding_temp=30\nsim advance 1\nfaults 3 --clear\n")
    r = sim("batch", path, "--keep-going", "--json")
    docs = _lines(r.stdout)
    assert [d["exit_code"] for d in docs[:-1]] == [0, 0, 8, 0, 0, 0]
    assert docs[2]["result"]["error"]["result"]["nodes"][0]["fault"]["slug"] == \
        "over-temperature"
    node = sim.node(3)
    assert node["ram"]["kp"] == 30.0 and node["fault"] is None


def test_confirmations_are_the_single_commands(sim: Sim, recorder: Recorder,
                                               tmp_path: Path) -> None:
    """Off a terminal a line that asks needs --yes (on the line or the batch); from stdin
    the message says the script cannot answer. Nothing is sent for it."""
    text = "set-impedance 1-2 --kp 30\n"
    r = sim("batch", "-", input=text)
    assert r.exit_code == 2
    assert "comes on stdin" in r.stderr and r.stderr.count("--yes") == 1
    assert recorder.tool_frames() == []
    assert sim("batch", "-", "--yes", input=text).exit_code == 0
    assert sim.node(2)["ram"]["kp"] == 30.0
    assert sim("batch", _script(tmp_path, "set-impedance 1-2 --kp 31 --yes\n")).exit_code == 0
    assert sim.node(1)["ram"]["kp"] == 31.0


def test_dry_run_plans_every_line_and_sends_no_write(sim: Sim, recorder: Recorder,
                                                     tmp_path: Path) -> None:
    """Each line's plan against the bus as it is now; sim lines and streams are not run;
    the note says later lines cannot see what earlier ones would change. Then the real
    batch sends exactly the frames of those plans."""
    path = _script(tmp_path, "set 3 kp=35 --save\nmode 4 torque\nsim inject 5 encoder\n"
                             "monitor 1 --duration 0.2\nget 3 kp\n")
    r = sim("batch", path, "--dry-run", "--json")
    assert r.exit_code == 0, r.stderr
    docs = _lines(r.stdout)
    assert recorder.sent() == []
    assert [d.get("skipped") is not None for d in docs[:-1]] == [False, False, True, True,
                                                               False]
    plans = [d["result"] for d in docs[:-1] if d["exit_code"] is not None]
    assert {p["schema"] for p in plans} == {"tkcli.plan/1"}
    assert "does not see what the lines before it would change" in docs[-1]["summary"]["note"]
    assert sim.node(5)["fault"] is None
    human = sim("batch", path, "--dry-run")
    assert human.stdout.startswith("dry run: each line is planned against the bus as it is")

    recorder.clear()
    assert sim("batch", path, "--keep-going").exit_code == 0
    assert [f for f in recorder.sent() if f.startswith("603")] == plan_frames(plans[0], 3)
    assert [f for f in recorder.sent() if f.startswith("604")] == plan_frames(plans[1], 4)


def test_human_output_heads_each_line(sim: Sim, tmp_path: Path) -> None:
    path = _script(tmp_path, "# the bench\ntkcli get 3 kp\n\nget 4 kd  # damping\n")
    r = sim("batch", path)
    assert r.exit_code == 0, r.stderr
    assert r.lines() == ["== line 2: get 3 kp", "20.0", "== line 4: get 4 kd", "1.5"]
    assert "2 ok" in r.stderr


def test_foreign_and_shared_ids_are_refused_as_alone(sim: Sim, foreign: Foreign,
                                                     recorder: Recorder,
                                                     tmp_path: Path) -> None:
    """The identity guard holds in a batch: a foreign node (exit 9, zero downloads), a
    shared ID (exit 9, both serials)."""
    r = sim("batch", _script(tmp_path, f"set {FOREIGN_ID} kp=5\n"))
    assert r.exit_code == 9 and "not a TK actuator" in r.stderr
    assert recorder.downloads(FOREIGN_ID) == []
    assert sim.sim("init", "--duplicate", "3").exit_code == 0
    r = sim("batch", _script(tmp_path, "set 3 kp=5\n", "dup.tk"), "--json")
    assert r.exit_code == 9
    assert len(_lines(r.stdout)[0]["result"]["error"]["serials"]) == 2
    assert recorder.downloads(3) == []


def test_ctrl_c_stops_the_batch(sim: Sim, tmp_path: Path) -> None:
    """Ctrl-C ends the line in flight as that command ends (a stream: normally) and the
    batch with 130; the lines after it do not run."""
    path = _script(tmp_path, "monitor 1 --rate 20\nset 3 kp=33\n")
    env = dict(os.environ)
    proc = subprocess.Popen([sys.executable, "-m", "tkcli", "-i", "sim", "-c", sim.channel,
                             "batch", str(path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    assert proc.stdout is not None
    while True:  # the stream is running once its first sample is out
        line = proc.stdout.readline()
        assert line, proc.stderr.read() if proc.stderr else ""
        if line.startswith("{"):
            break
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted during line 1" in err and "not run: line(s) 2" in err
    assert sim.node(3)["ram"]["kp"] == 20.0


def test_stream_lines_and_odd_scripts(sim: Sim, tmp_path: Path) -> None:
    """A stream's result is the list of its objects; an empty script does nothing (exit
    0); a directory is not a script (exit 2)."""
    path = _script(tmp_path, "monitor 1 --rate 20 --duration 0.1\n")
    r = sim("batch", path, "--json")
    assert r.exit_code == 0, r.stderr
    samples = _lines(r.stdout)[0]["result"]
    assert isinstance(samples, list) and samples[0]["schema"] == "tkcli.monitor/1"
    empty = sim("batch", _script(tmp_path, "# nothing yet\n\n", "empty.tk"))
    assert empty.exit_code == 0 and "0 line(s)" in empty.stderr
    r = sim("batch", tmp_path)
    assert r.exit_code == 2 and "is a directory" in r.stderr


def test_b_auto_finds_the_rate_once(sim: Sim, tmp_path: Path) -> None:
    """`-b auto batch`: the first line that opens the bus finds the rate (listen-only
    first), and the lines after it use that rate, as after a set-baud all."""
    assert sim.sim("init", "--bitrate", "500k").exit_code == 0
    path = _script(tmp_path, "set 3 kp=33\nget 3 kp\n")
    r = sim("-b", "auto", "batch", path, "--json")
    assert r.exit_code == 0, r.stderr
    docs = _lines(r.stdout)
    assert docs[0]["followed_bitrate"] == 500_000
    assert docs[1]["result"]["bus"].endswith("@ 500kbit/s)")
    assert docs[1]["result"]["params"]["kp"]["value"] == 33.0
