"""tkcli sim ...: the documents (``tkcli.sim-<sub>/1``) and human forms of the sim commands.

They describe the state file's bench, not a bus: every document says ``simulated`` and
names its ``state_file``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tkcli.device import codec
from tkcli.device.cia402 import NAMES as DRIVE_STATE_NAMES
from tkcli.device.model import DeviceModel, Fault, format_bitrate, format_firmware
from tkcli.device.nodes import format_nodes
from tkcli.render.common import fault_doc, fault_or_none, fault_text, schema
from tkcli.render.output import Out
from tkcli.sim.knobs import KNOBS, PHYSICS
from tkcli.sim.state import UNCONFIGURED

if TYPE_CHECKING:
    from tkcli.sim.control import Move, Plug, Setting
    from tkcli.sim.serve import SimServer
    from tkcli.sim.state import ActuatorState, BenchState


def sim_head(sub: str, path: Path) -> dict[str, Any]:
    return {"schema": schema(f"sim-{sub}"), "simulated": True, "state_file": str(path)}


def _hex(value: int, width: int) -> str:
    return f"0x{value:0{width}X}"


def _typed(model: DeviceModel, values: dict[str, float]) -> dict[str, int | float]:
    """RAM or EEPROM values in their object's type (the file keeps them as numbers)."""
    out: dict[str, int | float] = {}
    for key, value in values.items():
        p = model.params.get(key)
        out[key] = value if p is None or codec.is_float(p.dtype) else int(value)
    return out


def _defaults() -> dict[str, Any]:
    from tkcli.sim.state import ActuatorState

    return {f.name: f.default for f in dataclasses.fields(ActuatorState)
            if f.default is not dataclasses.MISSING}


def actuator_doc(model: DeviceModel, a: ActuatorState, now: float) -> dict[str, Any]:
    """Everything about one simulated device, hidden state included."""
    rate = model.baud_table.get(a.baud)
    doc: dict[str, Any] = {
        "node_id": a.node_id if a.configured else None,
        "pending_node_id": int(a.ram.get("node_id", a.node_id)),
        "saved_node_id": int(a.eeprom.get("node_id", a.node_id)),
        "serial": a.serial, "bus": a.bus, "kind": a.kind, "model": a.model,
        "vendor_id": a.vendor_id, "vendor_id_hex": _hex(a.vendor_id, 8),
        "product_code": a.product_code, "product_code_hex": _hex(a.product_code, 8),
        "revision": a.revision, "revision_hex": _hex(a.revision, 8),
        "firmware_version": format_firmware(a.firmware) if a.firmware else None,
        "firmware_hex": _hex(a.firmware, 8) if a.firmware else None,
        "powered": a.powered, "plugged": a.plugged, "lss": a.lss,
        "baud": a.baud, "bitrate": rate,
        "nmt_state": a.nmt,
        "drive_state": a.drive_state, "drive_state_name": DRIVE_STATE_NAMES[a.drive_state],
        "faulted": a.drive_state == "fault",
        "fault": fault_or_none(model, a.fault),
        "error_register": a.error_register, "error_register_hex": _hex(a.error_register, 2),
        "history": [fault_doc(model.fault(code & 0xFFFF)) for code in a.history],
        "pending_faults": [{"due_in_s": round(max(0.0, entry[0] - now), 6),
                            "fault": fault_doc(model.fault(int(entry[1]))),
                            "cause": bool(entry[2:] and entry[2])}
                           for entry in a.pending_faults],
        "winding_temp_c": round(a.winding_temp, 2),
        "housing_temp_c": round(a.housing_temp, 2),
        "ambient_temp_c": round(a.ambient_temp, 2),
        "supply_voltage_v": round(a.supply_voltage, 3),
        "position_rad": round(a.position, 6),
        "velocity_rad_s": round(a.velocity, 6),
        "torque_nm": round(a.torque, 4),
        "load_torque_nm": round(a.load_torque, 4),
    }
    # the knobs of `sim set` under their own names (the physical ones are above, with units)
    for key, knob in KNOBS.items():
        if knob.group != PHYSICS and key != "enabled" and key not in doc:
            doc[key] = getattr(a, key)
    doc.update(restore_pending=a.restore_pending, enable_count=a.enable_count,
               lss_selected=a.lss_selected, lss_configured=a.lss_configured,
               lss_stored=a.lss_stored, ram=_typed(model, a.ram),
               eeprom=_typed(model, a.eeprom), pdo=dict(a.pdo), pdo_saved=dict(a.pdo_saved))
    return doc


def bench_document(sub: str, model: DeviceModel, path: Path, bench: BenchState,
                   now: float) -> dict[str, Any]:
    """sim init, sim status, sim reset: the whole bench."""
    doc = sim_head(sub, path)
    doc.update(bitrate=bench.bitrate, clock=bench.clock, sim_time_s=round(now, 6),
               wire=bench.wire, buses=_buses_doc(bench),
               actuators=[actuator_doc(model, a, now) for a in bench.actuators])
    return doc


def _buses_doc(bench: BenchState) -> list[dict[str, Any]]:
    from tkcli.sim.buses import bitrate_of, names

    return [{"name": n, "bitrate": bitrate_of(bench, n),
             "actuator_count": sum(1 for a in bench.actuators if a.bus == n)}
            for n in names(bench)]


def _buses_text(bench: BenchState) -> str:
    """``1Mbit/s``, or with named buses ``buses arm (6, 1Mbit/s), hand (3, 500kbit/s)``."""
    if not bench.buses:
        return f"{format_bitrate(bench.bitrate)}bit/s"
    return "buses " + ", ".join(
        f"{b['name']} ({b['actuator_count']}, {format_bitrate(b['bitrate'])}bit/s)"
        for b in _buses_doc(bench))


def _ids(targets: list[ActuatorState]) -> str:
    return format_nodes([a.node_id for a in targets if a.configured])


def _where(targets: list[ActuatorState]) -> str:
    """``at node IDs 1-6``, ``3 unconfigured (LSS only)``, or both."""
    ids = _ids(targets)
    unconfigured = sum(1 for a in targets if not a.configured)
    parts = [f"at node IDs {ids}"] if ids else []
    if unconfigured:
        parts.append(f"{unconfigured} unconfigured (LSS only)")
    return ", ".join(parts)


def _who(targets: list[ActuatorState]) -> str:
    """``node(s) 1-3``, or by serial where an actuator has no node ID."""
    if all(a.configured for a in targets):
        return f"node(s) {_ids(targets)}"
    return ", ".join(f"node {a.node_id}" if a.configured else
                     f"serial {a.serial} (unconfigured)" for a in targets)


def init_human(path: Path, bench: BenchState, out: Out) -> None:
    unplugged = sum(1 for a in bench.actuators if not a.plugged)
    lss = " with LSS" if any(a.lss for a in bench.actuators) else ""
    out.line(f"sim bench: {len(bench.actuators)} simulated device(s){lss} "
             f"{_where(bench.actuators)}, {_buses_text(bench)}; {path}")
    if unplugged:
        out.line(f"  {unplugged} unplugged: `tkcli sim plug --next` connects the next one")


def reset_human(path: Path, bench: BenchState, out: Out) -> None:
    out.line(f"sim: reset to {len(bench.actuators)} actuators {_where(bench.actuators)}, "
             f"{format_bitrate(bench.bitrate)}bit/s; {path}")


def knobs_text(a: ActuatorState, now: float) -> str:
    """What is not as a fresh actuator has it, as ``sim set`` spells it."""
    defaults = _defaults()
    words = []
    for key, knob in KNOBS.items():
        if knob.column or key == "enabled":
            continue
        value = getattr(a, key)
        if value != defaults.get(key):
            text = str(value).lower() if isinstance(value, bool) else f"{value:g}" \
                if isinstance(value, float) else str(value)
            words.append(f"{key}={text}")
    for due, code, *_ in a.pending_faults:
        words.append(f"0x{int(code):04X} due in {max(0.0, due - now):g} s")
    if a.lss:
        words.append("lss")
    if a.enable_count:
        words.append(f"enabled {a.enable_count}x")
    return " ".join(words)


def status_human(model: DeviceModel, path: Path, bench: BenchState, now: float,
                 out: Out) -> None:
    out.line(f"sim bench at {_buses_text(bench)} ({path}); SIMULATED actuators")
    several = bool(bench.buses)
    rows = []
    for a in bench.actuators:
        pending = int(a.ram.get("node_id", a.node_id))
        nid = (f"{a.node_id}" if a.configured else "unconfigured") + \
            (f" (->{pending})" if pending != a.node_id else "")
        fault = "none" if not a.fault else fault_text(model, a.fault)
        nmt = a.nmt if a.on_bus else "off" if a.plugged else "unplugged"
        rows.append(([a.bus] if several else []) + [
            nid, a.serial, a.model, format_bitrate(model.baud_table.get(a.baud)),
            nmt, a.drive_state, fault,
            f"{a.winding_temp:.1f}", f"{a.supply_voltage:g}", f"{a.position:.3f}",
            knobs_text(a, now)])
    out.table((["bus"] if several else []) + [
        "node", "serial", "model", "baud", "nmt", "drive", "fault", "winding °C",
        "supply V", "position rad", "knobs"], rows)


def _target_docs(targets: list[ActuatorState]) -> list[dict[str, Any]]:
    return [{"node_id": a.node_id if a.configured else None, "serial": a.serial, "bus": a.bus}
            for a in targets]


def set_document(path: Path, targets: list[ActuatorState], settings: list[Setting]) \
        -> dict[str, Any]:
    doc = sim_head("set", path)
    doc.update(nodes=_target_docs(targets), set=dict(settings))
    return doc


def _setting_text(key: str, value: float | bool | str) -> str:
    if isinstance(value, bool):
        return f"{key}={str(value).lower()}"
    if isinstance(value, float):
        return f"{key}={value:g}"
    return f"{key}={value}"


def set_human(targets: list[ActuatorState], settings: list[Setting], out: Out) -> None:
    out.line(f"sim: {' '.join(_setting_text(k, v) for k, v in settings)} on "
             f"{_who(targets)}")


def _cause(model: DeviceModel, fault: Fault, latch_only: bool) -> str | None:
    from tkcli.sim import causes

    return None if latch_only else causes.setting(model, fault.code)


def inject_document(model: DeviceModel, path: Path, targets: list[ActuatorState],
                    fault: Fault, after: float, latch_only: bool = False) -> dict[str, Any]:
    from tkcli.sim import causes

    doc = sim_head("inject", path)
    cause = _cause(model, fault, latch_only)
    doc.update(nodes=_target_docs(targets), fault=fault_doc(fault), after_s=after,
               latched=after <= 0, latch_only=latch_only, cause=cause,
               remedy=causes.remedy(fault.code, _ids(targets)) if cause else None)
    return doc


def inject_human(model: DeviceModel, targets: list[ActuatorState], fault: Fault,
                 after: float, latch_only: bool, out: Out) -> None:
    from tkcli.sim import causes

    name = fault.name if fault.known else "unknown fault"
    when = "latched" if after <= 0 else f"due in {after:g} s (simulated time)"
    cause = _cause(model, fault, latch_only)
    if cause:
        what = f"; cause {cause} (to clear it: {causes.remedy(fault.code, _ids(targets))})"
    else:
        what = " (the bare code: a fault reset clears it)"
    out.line(f"sim: {fault.hex} {name} {when} on {_who(targets)}{what}")


def power_cycle_document(path: Path, moves: list[Move]) -> dict[str, Any]:
    doc = sim_head("power-cycle", path)
    def nid(n: int) -> int | None:
        return None if n == UNCONFIGURED else n

    doc["nodes"] = [{"node_id": nid(m.after), "previous_node_id": nid(m.before),
                     "serial": m.serial} for m in moves]
    return doc


def power_cycle_human(moves: list[Move], out: Out) -> None:
    for m in moves:
        who = f"node {m.before}" if m.before != UNCONFIGURED else \
            f"serial {m.serial} (unconfigured)"
        now = f"node ID {m.after}" if m.after != UNCONFIGURED else "unconfigured"
        out.line(f"sim: {who} power-cycled" + (f", now at {now}" if m.after != m.before else ""))


def plug_document(sub: str, path: Path, done: Plug) -> dict[str, Any]:
    doc = sim_head(sub, path)
    nid = done.node_id if done.node_id != UNCONFIGURED else None
    doc.update(serial=done.serial, node_id=nid, changed=done.changed)
    return doc


def plug_human(sub: str, done: Plug, out: Out) -> None:
    where = f"node ID {done.node_id}" if done.node_id != UNCONFIGURED else \
        "unconfigured (LSS only)"
    if not done.changed:
        out.line(f"sim: serial {done.serial} was {sub}ged already ({where})")
    elif sub == "plug":
        out.line(f"sim: serial {done.serial} plugged in: powered up at {where}")
    else:
        out.line(f"sim: serial {done.serial} unplugged (was at {where})")


def advance_document(path: Path, seconds: float, now: float) -> dict[str, Any]:
    doc = sim_head("advance", path)
    doc.update(advanced_s=seconds, sim_time_s=round(now, 6))
    return doc


def advance_human(seconds: float, out: Out) -> None:
    out.line(f"sim: clock advanced {seconds:g} s")


def serve_document(server: SimServer, path: Path) -> dict[str, Any]:
    doc = sim_head("serve", path)
    doc.update(url=server.url, host=server.host, port=server.port, bitrate=server.bitrate,
               channel=server.channel, actuator_count=server.actuator_count,
               buses=_served_buses(server))
    return doc


def _served_buses(server: SimServer) -> list[dict[str, Any]]:
    from tkcli.sim.buses import BusBenches

    bench = server.bench
    if not isinstance(bench, BusBenches):
        return [{"name": "default", "url": server.url, "bitrate": server.bitrate,
                 "actuator_count": server.actuator_count}]
    urls = server.urls()
    return [{"name": n, "url": urls[n], "bitrate": server.bitrate_of(n),
             "actuator_count": len(b.actuators)} for n, b in bench.benches.items()]


def serve_human(server: SimServer, path: Path, out: Out) -> None:
    """The first line (the URL, for scripts that start a server) on stdout, notes on stderr."""
    out.line(f"serving {server.actuator_count} simulated actuators on {server.url}")
    served = _served_buses(server)
    if len(served) > 1:
        for b in served:
            out.line(f"  bus {b['name']}: {b['actuator_count']} on {b['url']} "
                     f"({format_bitrate(b['bitrate'])}bit/s)")
    out.note(f"sim serve: bench at {format_bitrate(server.bitrate)}bit/s, state file {path}; "
             f"try: tkcli -i remote -c {server.url} scan; Ctrl-C stops")


def serve_warnings(server: SimServer, out: Out) -> None:
    """Said with --json too (on stderr)."""
    from tkcli.sim.serve import LOCAL_HOST

    if server.host != LOCAL_HOST:
        out.note(f"warning: listening on {server.host}: other machines can reach the "
                 "virtual actuators")


def serve_stopped(path: Path, out: Out) -> None:
    out.note(f"sim serve: stopped; state saved to {path}")
