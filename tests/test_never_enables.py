"""No command but `tune` ever enables a drive (DESIGN §7): every command of the tool runs
against the sim, and the sim's enable counter (transitions into Operation Enabled) stays at
zero on every actuator. A raw `sdo write` of a controlword and `sim set enabled=true` are
the user's explicit acts and are left out; so is `sim serve`, which relays frames and has
no motion of its own. A command added to the tool must be added here (the test checks
the list against the tool's command table).
"""

from __future__ import annotations

from pathlib import Path

from conftest import Sim, invoke

# (command name as in COMMANDS, argv after `-i sim -c CHANNEL` or after `tkcli`, exit code)
RUNS: list[tuple[str, tuple[str, ...], int]] = [
    ("scan", ("scan",), 0),
    ("info", ("info", "all"), 0),
    ("get", ("get", "3", "kp", "statusword"), 0),
    ("set", ("set", "3", "kp=30", "--save"), 0),
    ("set-impedance", ("set-impedance", "1-6", "--profile", "stiff", "--yes"), 0),
    ("mode", ("mode", "1-6", "impedance", "--yes"), 0),
    ("mode", ("mode", "all"), 0),
    ("save", ("save", "1-6", "--yes"), 0),
    ("status", ("status", "all"), 0),
    ("monitor", ("monitor", "all", "--duration", "0.2", "--rate", "20"), 0),
    ("dump", ("dump", "all", "-o", "{tmp}/bus.yaml"), 0),
    ("diff", ("diff", "{tmp}/bus.yaml"), 0),
    ("apply", ("apply", "soft", "--nodes", "1-6", "--yes"), 0),
    ("sdo", ("sdo", "read", "3", "0x6041"), 0),
    ("sdo", ("sdo", "write", "3", "0x2010", "25"), 0),
    ("nmt", ("nmt", "start", "all", "--yes"), 0),
    ("faults", ("faults", "all"), 8),
    ("faults", ("faults", "2", "--clear"), 0),
    ("faults", ("faults", "all", "--watch", "--duration", "0.2"), 0),
    ("restore-defaults", ("restore-defaults", "4", "--yes"), 0),
    ("set-node-id", ("set-node-id", "6", "9", "--yes"), 0),
    ("tune", ("tune", "3", "--step", "0.1", "--dry-run"), 0),
    ("batch", ("batch", "{tmp}/steps.tk", "--yes"), 0),
    ("lss", ("lss", "scan"), 4),  # a bench without LSS
    ("commission", ("commission", "{tmp}/robot.yaml", "--yes", "--records",
                    "{tmp}/records"), 0),
    ("backups", ("backups", "list"), 0),
    ("set", ("--record", "{tmp}/run.log", "set", "3", "kd=1.2"), 0),
    ("trace", ("trace", "{tmp}/run.log"), 0),
    ("trace", ("trace", "--until", "0.2"), 0),  # live, listen-only
    ("export", ("export", "ros2-canopen", "{tmp}/robot.yaml", "-o", "{tmp}/ros2"), 0),
    ("set-baud", ("set-baud", "all", "500k", "--yes"), 0),
]
# commands without a bus (`tkcli ...`): before the runs above, and after them
BEFORE: list[tuple[str, ...]] = [
    ("sim", "status"), ("sim", "set", "3", "winding_temp=40"),
    ("sim", "inject", "2", "over-voltage"), ("sim", "set", "2", "supply_voltage=48")]
AFTER: list[tuple[str, ...]] = [
    ("sim", "advance", "1"), ("sim", "power-cycle", "5"), ("completion", "bash"),
    ("sim", "init"), ("sim", "reset")]
LEFT_OUT = {"tune"}  # the one command that enables, with --enable-motion
ROBOT = """tkcli-robot: 1
name: bench
bus: {interface: sim, bitrate: 1M}
factory: {node_id: 1, bitrate: 1M}
defaults: {profile: default, mode: impedance, heartbeat: 100}
joints:
  j1: {node_id: 1, model: TK-A80}
  j2: {node_id: 2, model: TK-A80}
  j3: {node_id: 3, model: TK-A80}
  j4: {node_id: 4, model: TK-A40}
  j5: {node_id: 5, model: TK-A40}
  j6: {node_id: 9, model: TK-A40}
"""


def test_no_command_but_tune_enables_a_drive(sim: Sim, tmp_path: Path) -> None:
    from tkcli.cli.main import COMMANDS

    covered = {name for name, _, _ in RUNS} | {a[0] for a in BEFORE + AFTER}
    missing = set(COMMANDS) - covered - LEFT_OUT
    assert not missing, f"add these commands to the never-enables test: {sorted(missing)}"
    for args in BEFORE:  # over-voltage injected and its cause removed: --clear clears it
        r = invoke(*args)
        assert r.exit_code == 0, (args, r.stderr)
    (tmp_path / "robot.yaml").write_text(ROBOT, encoding="utf-8")
    (tmp_path / "steps.tk").write_text("status all\nmode 3 torque\nnmt preop all --yes\n"
                                       "faults all\n", encoding="utf-8")
    for name, argv, code in RUNS:
        args = [a.replace("{tmp}", str(tmp_path)) for a in argv]
        r = sim(*args)
        assert r.exit_code == code, (name, args, r.stdout, r.stderr)
    for args in AFTER[:3]:
        r = invoke(*args)
        assert r.exit_code == 0, (args, r.stderr)
    counts = {a["serial"]: a["enable_count"] for a in sim.nodes()}
    assert set(counts.values()) == {0}, counts
    assert all(a["drive_state"] != "operation_enabled" for a in sim.nodes())
    for args in AFTER[3:]:  # a fresh bench starts at zero too
        assert invoke(*args).exit_code == 0
    assert {a["enable_count"] for a in sim.nodes()} == {0}
