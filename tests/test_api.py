"""tkcli.api: a commissioning script in Python, without click."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from conftest import FOREIGN_ID, Foreign, Sim

import tkcli
from tkcli.errors import FaultActive, NotTkActuator


def test_scan_set_impedance_save_faults_through_the_library(sim: Sim, isolated: Path) -> None:
    events: list[str] = []
    with tkcli.connect("sim", sim.channel, sim_state=sim.state,
                       backup_dir=isolated / "backups", environ={},
                       events=lambda e: events.append(e.kind)) as bus:
        found = bus.scan()
        tk = [n.node_id for n in found.nodes if n.kind == "tk"]
        assert tk == [1, 2, 3, 4, 5, 6]
        result = bus.set_impedance(tk, kp=35, kd=2)
        assert all(o.status == "applied" for o in result.outcomes)
        saved = bus.save([3, 4])
        assert [o.saved for o in saved.outcomes] == [True, True]
        assert all(o.backup is not None and o.backup.is_file() for o in saved.outcomes)
        report = bus.faults("all")
        assert report.failure() is None
    assert "backup" in events
    a = sim.node(3)
    assert a["ram"]["kp"] == 35.0 and a["eeprom"]["kp"] == 35.0
    assert sim.node(1)["eeprom"]["kp"] == 20.0  # set but not saved


def test_a_failure_raises_the_cli_s_error_with_the_result(sim: Sim, isolated: Path) -> None:
    assert sim.sim("inject", "2", "over-current").exit_code == 0
    with tkcli.connect("sim", sim.channel, sim_state=sim.state, environ={}) as bus:
        with pytest.raises(FaultActive) as info:
            bus.faults([2])
        assert info.value.exit_code == 8
        assert info.value.result is not None
        report = bus.faults([2], check=False)
        assert report.failure() is not None


def test_the_identity_guard_holds_for_library_callers(sim: Sim, foreign: Foreign,
                                                      isolated: Path) -> None:
    before = foreign.value(0x2010)
    with tkcli.connect("sim", sim.channel, sim_state=sim.state, environ={}) as bus:
        with pytest.raises(NotTkActuator):
            bus.set(FOREIGN_ID, {"kp": 5})
        plan = bus.set(3, {"kp": 5}, save=True, dry_run=True)
        assert [s.kind for s in plan.steps][-3:] == ["write", "read", "save"]
    assert foreign.value(0x2010) == before
    assert sim.node(3)["ram"]["kp"] == 20.0  # a dry run writes nothing


def test_importing_tkcli_loads_no_bus_library() -> None:
    code = ("import sys, tkcli; assert 'can' not in sys.modules and 'canopen' not in "
            "sys.modules; tkcli.connect; assert 'can' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_find_bitrates_and_expect_firmware_through_the_library(sim: Sim) -> None:
    """-b auto as a call: the 500k bench is found and the bus left open there; the firmware
    condition of scan --expect-firmware as an argument."""
    assert sim.sim("init", "--bitrate", "500k").exit_code == 0
    sim.set("1-6", "heartbeat=0")
    with tkcli.connect("sim", sim.channel, sim_state=sim.state, environ={}) as bus:
        found = bus.find_bitrates()
        assert found.found == [500_000]
        assert bus.link.bitrate == 500_000
        result = bus.scan(expect_firmware=">=2.3.0")
        assert result.found == [1, 2, 3, 4, 5, 6] and result.firmware_outside == []
        with pytest.raises(tkcli.errors.Mismatch):
            bus.scan(expect_firmware=">=2.4.0")
