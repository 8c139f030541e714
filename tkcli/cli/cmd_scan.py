"""tkcli scan."""

from __future__ import annotations

import click

from tkcli.cli.runtime import json_option, runtime
from tkcli.errors import Mismatch


@click.command(epilog="""\b
Examples:
  tkcli -i sim scan
  tkcli -i sim scan --range 1-63 --expect 1-6
  tkcli -i socketcan -c can0 -b 1M scan --json""")
@click.option("--range", "id_range", default="1-127", metavar="NODES", show_default=True,
              help="Node IDs to probe.")
@click.option("--expect", metavar="NODES",
              help="Exit 9 unless exactly these nodes are found.")
@json_option
def scan(id_range: str, expect: str | None) -> None:
    """Find every node on the bus and identify it.

    Sends paced SDO probes to every ID in the range while listening for boot-up,
    heartbeat and EMCY frames, then reads identity, name, firmware, control mode and
    last fault of each node found. Two devices answering on one ID and CANopen devices
    that are not TK actuators are flagged, not hidden.
    """
    from tkcli.device.nodes import format_nodes, parse_nodes
    from tkcli.ops.scan import scan as do_scan

    rt = runtime()
    ids = parse_nodes(id_range, allow_all=False) or []
    expected = parse_nodes(expect, allow_all=False) if expect else None
    rt.progress(f"scanning {len(ids)} IDs ...")
    with rt.link() as link:
        result = do_scan(link, ids)
    doc = scan_doc(result)
    missing: list[int] = []
    unexpected: list[int] = []
    if expected is not None:
        found = set(result.found)
        missing = sorted(set(expected) - found)
        unexpected = sorted(found - set(expected))
        doc["expect"] = {"expected": expected, "missing": missing, "unexpected": unexpected,
                         "ok": not missing and not unexpected}

    def human() -> None:
        from tkcli.render.output import table

        rows = []
        for n in result.nodes:
            ident = n.identity
            serial = ",".join(str(s) for s in n.serials) if n.serials else (
                str(ident.serial) if ident and ident.serial is not None else "")
            if n.kind == "tk":
                kind = (ident.model if ident else None) or "TK (unknown model)"
            elif n.kind == "canopen":
                kind = "CiA 301 device (not TK)"
            else:
                kind = "?"
            fault = ""
            if n.last_fault is not None:
                fault = "none" if n.last_fault == 0 else f"0x{n.last_fault:04X} {n.fault_name}"
            flags = []
            if n.duplicate:
                flags.append(f"DUPLICATE ID: {max(n.answers, len(set(n.serials)))} devices")
            if "sdo" not in n.heard:
                flags.append("no SDO answer (" + "/".join(n.heard) + " only; STOPPED?)")
            flags.extend(n.errors)
            rows.append([n.node_id, kind, serial,
                         ident.firmware_text if ident and ident.firmware_text else "",
                         n.control_mode_name or "", fault, "; ".join(flags)])
        title = f"bus: {result.bus}"
        if result.simulated:
            title += " -- these actuators are SIMULATED, not hardware"
        table(["node", "device", "serial", "firmware", "mode", "fault", "notes"], rows,
              title=title, rich=rt.fancy)
        tk = sum(1 for n in result.nodes if n.kind == "tk")
        click.echo(f"{len(result.nodes)} node(s) found ({tk} TK actuator(s)) in "
                   f"{format_nodes(result.probed)}, {result.duration_s * 1000:.0f} ms")

    rt.emit(doc, human)
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"missing: {format_nodes(missing)}")
        if unexpected:
            parts.append(f"unexpected: {format_nodes(unexpected)}")
        raise Mismatch("found nodes differ from --expect: " + "; ".join(parts),
                       hint="check wiring, power, node IDs and bitrate of the missing nodes",
                       missing=missing, unexpected=unexpected)


def scan_doc(result: object) -> dict[str, object]:
    from tkcli.ops.scan import ScanResult

    assert isinstance(result, ScanResult)
    nodes = []
    for n in result.nodes:
        d: dict[str, object] = {
            "node_id": n.node_id,
            "kind": n.kind,
            "tk": n.kind == "tk",
            "heard": n.heard,
            "duplicate": n.duplicate,
            "answers": n.answers,
            "serials": n.serials,
            "nmt_state": n.nmt_state,
            "control_mode": n.control_mode,
            "control_mode_name": n.control_mode_name,
            "last_fault": n.last_fault,
            "last_fault_hex": None if n.last_fault is None else f"0x{n.last_fault:04X}",
            "fault_name": n.fault_name,
            "drive_state": n.drive_state,
            "errors": n.errors,
        }
        if n.identity is not None:
            d.update(n.identity.as_dict())
        nodes.append(d)
    return {"bus": result.bus, "simulated": result.simulated, "probed": len(result.probed),
            "duration_s": round(result.duration_s, 4), "nodes": nodes}
