"""Files are input and output like any other (DESIGN §7, issue 10).

Reading: only regular files, up to their cap (profiles, bus files, EDS files 4 MiB; the
sim state file 16 MiB); FIFOs, devices and directories are exit 2 at once (no hang, no
MemoryError). Writing: atomically into the target's directory, through a symlink to its
target, keeping the file's mode (a new one: the umask's), never replacing what is not a
regular file or what is read-only. The sim state file is written only when a command
changed the bench: read-only commands leave it alone, so a read-only or immutable state
file still serves them; a state file that parses but holds nonsense is exit 2 naming the
key.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import stat
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import Recorder, Sim, backups, check_schema, invoke

# -- reading ---------------------------------------------------------------------------------

READERS = [
    ("apply", "{}", "--yes", "--nodes", "1"),
    ("diff", "{}"),
    ("set-impedance", "1", "--profile", "{}"),
    ("sdo", "read", "3", "0x2010", "--eds", "{}"),
    ("batch", "{}"),
]


def _special(kind: str, tmp: Path) -> str:
    if kind == "device":
        return "/dev/zero"
    if kind == "fifo":
        path = tmp / "pipe.yaml"
        os.mkfifo(path)
        return str(path)
    if kind == "directory":
        d = tmp / "dir.yaml"
        d.mkdir()
        return str(d)
    big = tmp / "big.yaml"
    with big.open("wb") as fh:
        fh.write(b"# " + b"x" * (4 * 1024 * 1024) + b"\n")
    return str(big)


@pytest.mark.parametrize("kind", ["device", "fifo", "directory", "too large"])
@pytest.mark.parametrize("args", READERS, ids=lambda a: a[0])
def test_special_or_huge_input_file_is_exit_2_at_once(sim: Sim, recorder: Recorder,
                                                      tmp_path: Path, kind: str,
                                                      args: tuple[str, ...]) -> None:
    """`apply /dev/zero`, `diff /dev/zero`, `set-impedance --profile /dev/zero` read until
    MemoryError; a FIFO hung: now exit 2 naming the file, and nothing sent."""
    path = _special(kind, tmp_path)
    r = sim(*[a.replace("{}", path) for a in args])
    assert r.exit_code == 2, r.stderr
    assert path in r.stderr
    why = {"device": "not a regular file", "fifo": "not a regular file",
           "directory": "is a directory", "too large": "larger than 4 MiB"}[kind]
    assert why in r.stderr
    assert r.stderr.count("\n") == 1
    assert recorder.tool_frames() == []


def test_user_model_file_that_is_a_fifo_is_exit_2(sim: Sim, isolated: Path) -> None:
    """A model file in the config dir is read the same way."""
    models = isolated / "config" / "tkcli" / "models"
    models.mkdir(parents=True)
    os.mkfifo(models / "mine.json")
    r = sim("get", "1", "kp")
    assert r.exit_code == 2, r.stderr
    assert "not a regular file" in r.stderr


@pytest.mark.parametrize("kind", ["fifo", "device", "directory"])
def test_state_path_that_is_not_a_regular_file_is_exit_2(sim: Sim, tmp_path: Path,
                                                         kind: str) -> None:
    """A FIFO as --sim-state hung `get`: now exit 2 naming it."""
    path = _special(kind, tmp_path)
    r = sim("--sim-state", path, "get", "1", "kp")
    assert r.exit_code == 2, r.stderr
    assert "not a regular file" in r.stderr or "directory" in r.stderr


def test_lock_path_that_is_a_directory_is_exit_2(sim: Sim) -> None:
    """The state file's lock (`<state>.lock`) a directory: exit 2 naming it (was exit 1)."""
    assert sim.sim("init").exit_code == 0
    lock = sim.state.with_name(sim.state.name + ".lock")
    lock.unlink()
    lock.mkdir()
    for r in (sim("get", "1", "kp"), sim.sim("status")):
        assert r.exit_code == 2, r.stderr
        assert str(lock) in r.stderr
        assert "internal error" not in r.stderr


# -- the state file's contents ---------------------------------------------------------------


def _edit(sim: Sim, change: Callable[[Any], object]) -> None:
    """The state file of a fresh bench, changed: a document (JSON) or raw bytes."""
    assert sim.sim("init").exit_code == 0
    doc = change(json.loads(sim.state.read_text()))
    sim.state.write_bytes(doc if isinstance(doc, bytes) else json.dumps(doc).encode())


def _set(path: tuple[str | int, ...], value: object) -> Callable[[Any], object]:
    def change(doc: Any) -> object:
        target = doc
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value
        return doc
    return change


STATE_CASES = [
    ("non-UTF-8 bytes", lambda doc: b"\xff\xfe{garbage", "not UTF-8"),
    ("a top-level list", lambda doc: [doc], "not a tkcli-sim-state v1 file"),
    ('actuators: ["x"]', _set(("actuators",), ["x"]), "actuators[0]: not an object"),
    ('node_id: "abc"', _set(("actuators", 0, "node_id"), "abc"),
     "actuators[0].node_id: 'abc' is not an integer"),
    ("a RAM kp of NaN", _set(("actuators", 1, "ram", "kp"), float("nan")),
     "actuators[1].ram.kp: nan is not a finite number"),
    ("a RAM kp of 1e300", _set(("actuators", 1, "ram", "kp"), 1e300),
     "actuators[1].ram.kp"),
    ("a fault code near 2^64", _set(("actuators", 2, "fault"), 2**64 - 1),
     "actuators[2].fault"),
    ("a history code near 2^64", _set(("actuators", 2, "history"), [2**64 - 1]),
     "actuators[2].history[0]"),
    ("a NaN sim time", _set(("sim_time",), float("nan")), "sim_time: nan is not a finite"),
    ("a latency of 1e9 ms", _set(("actuators", 0, "latency_ms"), 1e9),
     "actuators[0].latency_ms"),
    ("a bitrate index of 7", _set(("actuators", 0, "ram", "baud"), 7),
     "actuators[0].ram.baud"),
    ("a bench bitrate of 123", _set(("bitrate",), 123), "bitrate: 123"),
    ("a control mode of 77", _set(("actuators", 0, "eeprom", "control_mode"), 77),
     "actuators[0].eeprom.control_mode"),
    ("a winding at 1e308 °C", _set(("actuators", 0, "winding_temp"), 1e308),
     "actuators[0].winding_temp"),
    ("nested 100000 deep", lambda doc: b"[" * 100_000, "nested too deeply"),
]


@pytest.mark.parametrize(("case", "change", "expected"), STATE_CASES,
                         ids=[c[0] for c in STATE_CASES])
def test_state_file_nonsense_is_exit_2_naming_the_key(
        sim: Sim, case: str, change: Callable[[Any], object], expected: str) -> None:
    """Each of these was exit 1 "internal error" or loaded with exit 0: now exit 2 naming
    the key, for `sim` commands and `-i sim` alike, and the file is left as it was."""
    _edit(sim, change)
    before = sim.state.read_bytes()
    for r in (sim.sim("status"), sim("get", "1", "kp")):
        assert r.exit_code == 2, r.stderr
        assert expected in r.stderr
        assert r.stderr.count("\n") == 1
    assert sim.state.read_bytes() == before


# -- writing: dump -o ------------------------------------------------------------------------


def test_dump_to_a_device_leaves_the_device(sim: Sim, recorder: Recorder) -> None:
    """`dump 1 -o <character device>` replaced the device node: now exit 2 before the
    first frame, the device untouched."""
    r = sim("dump", "1", "-o", "/dev/null")
    assert r.exit_code == 2, r.stderr
    assert "not a regular file" in r.stderr
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)
    assert recorder.tool_frames() == []


def test_dump_to_a_fifo_or_directory_is_exit_2(sim: Sim, recorder: Recorder,
                                               tmp_path: Path) -> None:
    for kind in ("fifo", "directory"):
        path = _special(kind, tmp_path)
        r = sim("dump", "1", "-o", path)
        assert r.exit_code == 2, r.stderr
    assert recorder.tool_frames() == []


def test_dump_through_a_symlink_writes_its_target_keeping_the_mode(sim: Sim,
                                                                    tmp_path: Path) -> None:
    """A symlinked output was replaced by a regular file, with mode 0600: now the target is
    written (the link stays a link) and keeps its mode."""
    real = tmp_path / "real" / "arm.yaml"
    real.parent.mkdir()
    real.write_text("old\n")
    real.chmod(0o640)
    link = tmp_path / "arm.yaml"
    link.symlink_to(real)
    r = sim("dump", "1", "-o", str(link))
    assert r.exit_code == 0, r.stderr
    assert link.is_symlink()
    assert "format: tkcli-bus" in real.read_text()
    assert stat.S_IMODE(real.stat().st_mode) == 0o640
    assert [p.name for p in real.parent.iterdir()] == ["arm.yaml"]  # no temporary left


@contextlib.contextmanager
def _umask(mask: int) -> Iterator[None]:
    old = os.umask(mask)
    try:
        yield
    finally:
        os.umask(old)


@pytest.mark.parametrize(("mask", "mode"), [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_new_files_get_the_umask_mode(sim: Sim, mask: int, mode: int, isolated: Path) -> None:
    """Every write forced 0600: a new file now has the umask's mode (dump -o, backups,
    the state file)."""
    with _umask(mask):
        assert sim("dump", "1", "-o", "new.yaml").exit_code == 0
        assert sim("set", "1", "kp=31", "--save").exit_code == 0
    assert stat.S_IMODE(Path("new.yaml").stat().st_mode) == mode
    assert stat.S_IMODE(sim.state.stat().st_mode) == mode
    assert stat.S_IMODE(backups(isolated)[0].stat().st_mode) == mode


def test_dump_to_a_read_only_file_is_exit_2_and_keeps_it(sim: Sim, recorder: Recorder) -> None:
    Path("kept.yaml").write_text("mine\n")
    Path("kept.yaml").chmod(0o444)
    r = sim("dump", "1", "-o", "kept.yaml")
    assert r.exit_code == 2, r.stderr
    assert "read-only (mode 0444)" in r.stderr
    assert Path("kept.yaml").read_text() == "mine\n"
    assert recorder.tool_frames() == []


# -- writing: the sim state file -------------------------------------------------------------

READ_ONLY_COMMANDS = [
    ("get", "1", "kp"), ("info", "1"), ("scan",), ("status",), ("faults", "all"),
    ("mode", "all"), ("dump", "all"), ("monitor", "1", "--duration", "0.2"),
    ("sdo", "read", "2", "0x1008"), ("set", "1", "kp=20", "--dry-run"),
]


def test_read_only_commands_never_rewrite_the_state_file(sim: Sim) -> None:
    """Every `-i sim` invocation wrote the state file back; now only a change is written:
    the reads (and dry runs) leave its bytes and its inode alone, even as simulated time
    passes during them."""
    assert sim("set", "1", "kp=25").exit_code == 0  # a change: written
    before = (sim.state.read_bytes(), sim.state.stat().st_ino)
    for args in READ_ONLY_COMMANDS:
        r = sim(*args)
        assert r.exit_code == 0, (args, r.stderr)
        assert (sim.state.read_bytes(), sim.state.stat().st_ino) == before, args
    assert sim("set", "1", "kp=26").exit_code == 0
    assert sim.state.read_bytes() != before[0]


def test_a_read_only_state_file_serves_reads_and_refuses_changes(sim: Sim) -> None:
    """A 0444 state file was rewritten silently: reads work, a change is exit 2 naming
    the file, which keeps its bytes and its mode."""
    assert sim.sim("init").exit_code == 0
    sim.state.chmod(0o444)
    before = sim.state.read_bytes()
    assert sim("get", "1", "kp").exit_code == 0
    r = sim("set", "1", "kp=30")
    assert r.exit_code == 2, r.stderr
    assert str(sim.state) in r.stderr and "read-only (mode 0444)" in r.stderr
    r = sim.sim("set", "1", "winding_temp=50", "--json")
    assert r.exit_code == 2
    check_schema(r.json)
    assert sim.state.read_bytes() == before
    assert stat.S_IMODE(sim.state.stat().st_mode) == 0o444


@pytest.fixture
def immutable(sim: Sim) -> Iterator[Path]:
    """The state file with the immutable attribute (chattr +i), where the system allows."""
    assert sim.sim("init").exit_code == 0
    chattr = shutil.which("chattr")
    if chattr is None or subprocess.run([chattr, "+i", str(sim.state)],
                                        capture_output=True).returncode != 0:
        pytest.skip("chattr +i is not available here")
    try:
        yield sim.state
    finally:
        subprocess.run([chattr, "-i", str(sim.state)], capture_output=True)


def test_an_immutable_state_file_does_not_break_reads(sim: Sim, immutable: Path) -> None:
    """`get` on an immutable state file was exit 1: reads now work, a change is exit 2."""
    for args in (("get", "1", "kp"), ("scan",), ("faults", "all")):
        r = sim(*args)
        assert r.exit_code == 0, (args, r.stderr)
    r = sim("set", "1", "kp=30")
    assert r.exit_code == 2, r.stderr
    assert "not writable" in r.stderr


def test_state_file_through_a_symlink_keeps_link_and_mode(sim: Sim, tmp_path: Path) -> None:
    """A symlinked state file was replaced by a regular file: its target is written."""
    real = tmp_path / "benches" / "arm.json"
    real.parent.mkdir()
    link = tmp_path / "bench.json"
    link.symlink_to(real)
    assert invoke("--sim-state", str(link), "sim", "init").exit_code == 0
    real.chmod(0o640)
    r = invoke("--sim-state", str(link), "-i", "sim", "-c", sim.channel, "set", "1", "kp=33")
    assert r.exit_code == 0, r.stderr
    assert link.is_symlink()
    assert stat.S_IMODE(real.stat().st_mode) == 0o640
    doc = json.loads(real.read_text())
    assert next(a for a in doc["actuators"] if a["node_id"] == 1)["ram"]["kp"] == 33.0
