"""python-canopen as an independent CANopen master against the virtual actuator (DESIGN §8,
§3.2): the EMCY codes in their CiA 301 classes, the sub-index and block-transfer aborts,
0x6502, the PDO configuration read, written and saved, SYNC-driven TPDOs, and
``BaseNode402`` run through the CiA 402 states, ``op_mode`` set.

The bench runs in this process on its session clock (simulated time is real time while it
runs). python-canopen's own timeouts are raised far above what the sim needs, so a busy
machine makes these tests slower, never wrong; every wait is a bounded wait for a frame
that must come, none a sleep.
"""

from __future__ import annotations

import contextlib
import struct
from collections.abc import Iterator
from typing import Any

import canopen
import pytest
from canopen.profiles.p402 import BaseNode402, OperationMode
from canopen.sdo.exceptions import SdoAbortedError
from conftest import Sim

from tkcli.device.emcy import decode_emcy, error_class
from tkcli.device.model import load_model, sim_channel
from tkcli.sim.session import sim_session, unique_channel

MODEL = load_model()
BOUND = 5.0  # s: the longest any wait here may take (never measured)

# the TK fault, its CiA 301/402 code, tkcli's class of it, python-canopen's description
# (python-canopen's table knows 0x70xx only of the 0x7000 class: no description there)
EMCY_CODES = [
    ("over-temperature", 0x4310, "temperature", "Temperature"),
    ("over-voltage", 0x3210, "voltage", "Voltage"),
    ("under-voltage", 0x3220, "voltage", "Voltage"),
    ("over-current", 0x2310, "current", "Current"),
    ("encoder", 0x7305, "additional modules", ""),
    ("fieldbus-timeout", 0x8100, "monitoring / communication", "Monitoring"),
    ("position-limit", 0x8612, "monitoring / communication", "Monitoring"),
]


@contextlib.contextmanager
def master(sim: Sim, *node_ids: int, cls: type[Any] = canopen.RemoteNode) \
        -> Iterator[dict[int, Any]]:
    """python-canopen nodes of ``cls`` for ``node_ids`` on the test's bench's 1 Mbit/s bus;
    they listen before the bench starts, so nothing it sends is missed."""
    name = unique_channel()
    net = canopen.Network()
    net.NOTIFIER_CYCLE = 0.1  # canopen-notes §4.1: a quick disconnect
    net.connect(interface="virtual", channel=sim_channel(name, 1_000_000))
    try:
        nodes = {n: _node(net, n, cls) for n in node_ids}
        with sim_session(sim.state, MODEL, name=name):
            yield nodes
    finally:
        net.disconnect()


def _node(net: canopen.Network, node_id: int, cls: type[Any]) -> Any:
    node = cls(node_id, MODEL.eds_path)
    net.add_node(node)
    node.sdo.RESPONSE_TIMEOUT = BOUND
    if cls is BaseNode402:
        for name in ("TIMEOUT_SWITCH_OP_MODE", "TIMEOUT_SWITCH_STATE_FINAL",
                     "TIMEOUT_SWITCH_STATE_SINGLE", "TIMEOUT_CHECK_TPDO"):
            setattr(node, name, BOUND)
    return node


def test_every_emcy_code_is_in_its_cia301_class(sim: Sim) -> None:
    """Each TK fault, injected on a node of its own, reaches python-canopen as an EMCY whose
    code is the standard one of its class, with the TK code in the manufacturer bytes; 0x603F
    and 0x1003 say the same."""
    assert sim.sim("init", "--nodes", f"1-{len(EMCY_CODES)}").exit_code == 0
    for n, (slug, *_) in enumerate(EMCY_CODES, 1):
        # due once the bench runs: the master listens by then
        assert sim.sim("inject", n, slug, "--after", "0.2").exit_code == 0
    with master(sim, *range(1, len(EMCY_CODES) + 1)) as nodes:
        for n, (slug, code, tk_class, description) in enumerate(EMCY_CODES, 1):
            fault = MODEL.fault_by_name(slug)
            emcy = nodes[n].emcy
            with emcy.emcy_received:
                assert emcy.emcy_received.wait_for(lambda e=emcy: e.log, BOUND), slug
            (err,) = emcy.log
            assert (err.code, err.get_desc(), error_class(err.code)) == \
                (code, description, tk_class), slug
            assert err.register == fault.error_register
            assert err.data[:2] == struct.pack("<H", fault.code)  # the TK code beside it
            assert str(err).startswith(f"Code 0x{code:04X}")
            # tkcli's own decoder takes the same frame back to the TK fault
            decoded = decode_emcy(MODEL, struct.pack("<HB", err.code, err.register) + err.data)
            assert decoded is not None and decoded.tk_code == fault.code
            assert nodes[n].sdo[0x603F].raw == code
            assert nodes[n].sdo[0x1003][1].raw == fault.code << 16 | code
            assert nodes[n].sdo[0x2040].raw == fault.code


def test_block_transfers_and_sub_indices_fail_cleanly_with_the_abort(sim: Sim) -> None:
    """python-canopen's block upload and block download end with abort 0x05040001 (not
    "Unexpected response 0x41"); a sub-index of a plain variable is 0x06090011 both ways;
    the server answers normally afterwards."""
    with master(sim, 3) as nodes:
        node = nodes[3]
        with pytest.raises(SdoAbortedError) as exc:
            node.sdo.open(0x1008, 0, "rb", block_transfer=True)
        assert exc.value.code == 0x05040001
        with pytest.raises(SdoAbortedError) as exc:
            node.sdo.open(0x2010, 0, "wb", size=4, block_transfer=True)
        assert exc.value.code == 0x05040001
        with pytest.raises(SdoAbortedError) as exc:
            node.sdo.upload(0x2010, 1)
        assert exc.value.code == 0x06090011
        with pytest.raises(SdoAbortedError) as exc:
            node.sdo.download(0x2010, 1, struct.pack("<f", 30.0))
        assert exc.value.code == 0x06090011
        assert node.sdo[0x1008].raw.startswith("TK-A")
        assert node.sdo[0x2010].raw == 20.0


def test_supported_drive_modes(sim: Sim) -> None:
    """0x6502 says CSP, CSV, CST (bits 7-9), so BaseNode402 accepts exactly those."""
    with master(sim, 3, cls=BaseNode402) as nodes:
        node = nodes[3]
        assert node.sdo[0x6502].raw == 0x0000_0380
        for mode, supported in (("CYCLIC SYNCHRONOUS POSITION", True),
                                ("CYCLIC SYNCHRONOUS VELOCITY", True),
                                ("CYCLIC SYNCHRONOUS TORQUE", True),
                                ("PROFILED POSITION", False), ("HOMING", False)):
            assert node.is_op_mode_supported(mode) is supported, mode


def test_base_node_402_through_its_states_and_op_mode(sim: Sim) -> None:
    """setup_402_state_machine() finds the default mapping (controlword and mode in RPDO1,
    statusword and mode display in TPDO1), op_mode switches among the cyclic-sync modes, the
    state setter walks the CiA 402 transitions; the master sends RPDO1 every 20 ms
    meanwhile, which feeds the drive's fieldbus watchdog."""
    with master(sim, 3, cls=BaseNode402) as nodes:
        node = nodes[3]
        node.nmt.state = "PRE-OPERATIONAL"  # setup asserts it (canopen-notes §3.5)
        node.setup_402_state_machine()
        assert {0x6040, 0x6060} <= set(node.rpdo_pointers)
        assert {0x6041, 0x6061} <= set(node.tpdo_values)
        node.nmt.state = "OPERATIONAL"
        assert node.tpdo[1].wait_for_reception(BOUND) is not None
        assert node.state == "SWITCH ON DISABLED"
        for mode in ("CYCLIC SYNCHRONOUS POSITION", "CYCLIC SYNCHRONOUS VELOCITY",
                     "CYCLIC SYNCHRONOUS TORQUE"):
            node.op_mode = mode
            assert node.op_mode == mode
            assert node.sdo[0x6061].raw == OperationMode.NAME2CODE[mode]
        with pytest.raises(TypeError):
            node.op_mode = "PROFILED POSITION"
        node.rpdo[1].start(0.02)
        try:
            for state in ("READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED",
                          "QUICK STOP ACTIVE", "SWITCH ON DISABLED", "OPERATION ENABLED",
                          "SWITCHED ON", "READY TO SWITCH ON", "SWITCH ON DISABLED"):
                node.state = state
                assert node.state == state
                assert node.sdo[0x6041].raw == node.statusword  # TPDO and SDO agree
        finally:
            node.rpdo[1].stop()
        node.nmt.state = "PRE-OPERATIONAL"
        # the bench handles frames in order: once this is answered, the NMT command is in
        assert node.sdo[0x1000].raw == 0x00020192
    a = sim.node(3)
    assert a["drive_state"] == "switch_on_disabled" and a["fault"] is None
    assert a["ram"]["control_mode"] == 10
    assert a["nmt_state"] == "pre-operational"


def test_pdo_mapping_read_written_saved_and_sync_driven(sim: Sim) -> None:
    """python-canopen reads the default TPDO mapping, maps the winding temperature into
    TPDO4 every 2nd SYNC, saves it (0x1010); after a reset node it reads it back; in
    OPERATIONAL a change is refused (0x08000022) and SYNC brings TPDO2 (statusword,
    position) and the new TPDO4."""
    sim.set(3, "position=1")
    with master(sim, 3) as nodes:
        node = nodes[3]
        node.nmt.state = "PRE-OPERATIONAL"
        node.tpdo.read()
        node.rpdo.read()
        t4 = node.tpdo[4]
        assert [v.index for v in t4.map] == [0x6041, 0x6077]
        assert (t4.cob_id, t4.trans_type, t4.enabled) == (0x483, 1, True)
        assert [v.index for v in node.rpdo[2].map] == [0x6040, 0x607A]
        t4.clear()
        t4.add_variable(0x2030)
        t4.trans_type = 2
        t4.save()
        node.store()  # 0x1010 'save'
        node.nmt.send_command(0x81)  # reset node: the stored configuration is reloaded
        node.tpdo.read()
        t4 = node.tpdo[4]
        assert [v.index for v in t4.map] == [0x2030] and t4.trans_type == 2
        node.nmt.state = "OPERATIONAL"
        with pytest.raises(SdoAbortedError) as exc:
            t4.save()
        assert exc.value.code == 0x08000022
        node.network.sync.start(0.01)
        try:
            assert t4.wait_for_reception(BOUND) is not None
            assert t4.map[0].raw == pytest.approx(25.0)
            assert node.tpdo[2].wait_for_reception(BOUND) is not None
            position = node.tpdo[2].map[1].raw
        finally:
            node.network.sync.stop()
        node.nmt.state = "PRE-OPERATIONAL"
    tk = MODEL.model_for(0x0000A080)
    assert tk is not None and position == tk.position_from_si(1.0)
    assert sim.node(3)["pdo_saved"] != {}
