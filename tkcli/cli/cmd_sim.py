"""tkcli sim: manage the virtual actuators through their state file (no -i needed)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import click

from tkcli.cli.runtime import json_option, runtime
from tkcli.device.nodes import parse_nodes


@click.group(epilog="""\b
Examples:
  tkcli sim init                      # 6 actuators at IDs 1-6, 1 Mbit/s
  tkcli sim init --factory 4          # a factory batch: 4 actuators all at ID 1
  tkcli sim set 3 winding_temp=91
  tkcli sim inject 3 over-current
  tkcli sim power-cycle 3
  tkcli sim status""")
def sim() -> None:
    """Manage the virtual actuators used with -i sim.

    These commands work on the sim state file directly (--sim-state or TKCLI_SIM_STATE;
    default under $XDG_STATE_HOME/tkcli), so a script of many tkcli calls sees one
    consistent set of actuators.
    """


@contextlib.contextmanager
def _bench(write: bool = True) -> Iterator[Any]:
    from tkcli.sim import store

    rt = runtime()
    path = rt.sim_state_path
    with store.locked(path):
        bench = store.load(path, rt.model)
        _catch_up(rt, bench)
        yield bench
        if write:
            store.save(path, bench)


def _catch_up(rt: Any, bench: Any) -> None:
    from tkcli.sim.control import catch_up

    catch_up(rt.model, bench)


@sim.command("init", epilog="""\b
Examples:
  tkcli sim init --nodes 1-63
  tkcli sim init --bitrate 500k
  tkcli sim init --factory 8
  tkcli sim init --generic 20 --duplicate 3""")
@click.option("--nodes", default="1-6", show_default=True, metavar="NODES",
              help="Node IDs of the simulated actuators.")
@click.option("--bitrate", default="1M", show_default=True, metavar="RATE",
              help="Bitrate of the bench: 250k, 500k or 1M.")
@click.option("--factory", type=click.IntRange(1, 127), metavar="N",
              help="A factory batch: N actuators all at node ID 1 (instead of --nodes).")
@click.option("--generic", multiple=True, metavar="ID",
              help="Add a generic CiA 301 device (not a TK actuator) at ID.")
@click.option("--duplicate", multiple=True, metavar="ID",
              help="Add a second actuator at an ID that is already used.")
@click.option("--clock", type=click.Choice(["session", "wall"]), default="session",
              show_default=True,
              help="session: simulated time runs only while a tool talks to the bench "
                   "(deterministic scripts); wall: it follows the wall clock.")
@json_option
def sim_init(nodes: str, bitrate: str, factory: int | None, generic: tuple[str, ...],
             duplicate: tuple[str, ...], clock: str) -> None:
    """Start a fresh bench (replaces the state file)."""
    from tkcli.device.model import parse_bitrate
    from tkcli.device.nodes import parse_node, parse_nodes
    from tkcli.errors import UsageError
    from tkcli.sim import store
    from tkcli.sim.control import init_bench

    rt = runtime()
    ids = parse_nodes(nodes, allow_all=False) or []
    rate = parse_bitrate(bitrate)
    if rate not in rt.model.baud_table.values():
        raise UsageError(f"--bitrate {bitrate}: the TK actuator supports 250k, 500k, 1M")
    gen = [parse_node(g) for g in generic]
    dup = [parse_node(d) for d in duplicate]
    bench = init_bench(rt.model, ids, rate, factory, gen, dup, clock)
    path = rt.sim_state_path
    with store.locked(path):
        store.save(path, bench)
    doc = {"state_file": str(path), "bitrate": rate,
           "actuators": [_act_doc(a) for a in bench.actuators]}
    rt.report(doc, lambda out: out.line(
        f"sim bench: {len(bench.actuators)} simulated device(s) at "
        f"{', '.join(str(a.node_id) for a in bench.actuators)}; {path}"))


def _act_doc(a: Any) -> dict[str, Any]:
    return {
        "node_id": a.node_id, "pending_node_id": int(a.ram.get("node_id", a.node_id)),
        "saved_node_id": int(a.eeprom.get("node_id", a.node_id)),
        "serial": a.serial, "kind": a.kind, "model": a.model, "baud": a.baud,
        "powered": a.powered, "nmt": a.nmt, "drive_state": a.drive_state,
        "fault": a.fault, "fault_hex": f"0x{a.fault:04X}", "history": a.history,
        "winding_temp": round(a.winding_temp, 2), "housing_temp": round(a.housing_temp, 2),
        "supply_voltage": a.supply_voltage, "position": round(a.position, 5),
        "latency_ms": a.latency_ms, "mute": a.mute, "garble": a.garble,
        "ram": a.ram, "eeprom": a.eeprom,
    }


@sim.command("status", epilog="""\b
Example:
  tkcli sim status --json""")
@json_option
def sim_status() -> None:
    """Show every simulated device, hidden state included."""
    
    rt = runtime()
    with _bench(write=False) as bench:
        acts = list(bench.actuators)
        rate = bench.bitrate
    doc = {"state_file": str(rt.sim_state_path), "bitrate": rate,
           "actuators": [_act_doc(a) for a in acts]}

    def human(out: Any) -> None:
        from tkcli.device.model import format_bitrate

        out.line(f"sim bench at {format_bitrate(rate)}bit/s ({rt.sim_state_path}); "
                   "SIMULATED actuators")
        rows = []
        for a in acts:
            pending = int(a.ram.get("node_id", a.node_id))
            nid = f"{a.node_id}" + (f" (->{pending})" if pending != a.node_id else "")
            knobs = []
            if a.mute:
                knobs.append("mute" if a.mute is True else "mute on reset")
            if a.garble:
                knobs.append("garble")
            if a.latency_ms:
                knobs.append(f"latency {a.latency_ms:g} ms")
            if not a.powered:
                knobs.append("off")
            rows.append([nid, a.serial, a.model, format_bitrate(rt.model.baud_table.get(a.baud)),
                         a.nmt, a.drive_state, "none" if not a.fault else f"0x{a.fault:04X}",
                         f"{a.winding_temp:.1f}", f"{a.supply_voltage:g}", " ".join(knobs)])
        out.table(["node", "serial", "model", "baud", "nmt", "drive", "fault", "winding °C",
               "supply V", "knobs"], rows)

    rt.report(doc, human)


@sim.command("set", epilog="""\b
Examples:
  tkcli sim set 3 winding_temp=91
  tkcli sim set 2 enabled=true
  tkcli sim set 4 latency_ms=5 mute=on-reset
  tkcli sim set all supply_voltage=30""")
@click.argument("nodes")
@click.argument("assignments", nargs=-1, required=True, metavar="KEY=VALUE...")
@json_option
def sim_set(nodes: str, assignments: tuple[str, ...]) -> None:
    """Change hidden state: winding_temp, supply_voltage, latency_ms, mute, enabled, ...

    Keys: winding_temp, housing_temp, ambient_temp, supply_voltage, position,
    latency_ms, mute (true|false|on-reset), garble, enabled, encoder_ok, overcurrent,
    powered, has_history_object, and the saved parameters (node_id, baud, kp, kd,
    theta_ref, tau_sat, control_mode, heartbeat).
    """
    from tkcli.sim.control import select, set_values

    rt = runtime()
    spec = parse_nodes(nodes)
    with _bench() as bench:
        targets = select(bench, spec)
        applied = set_values(rt.model, targets, list(assignments), bench.sim_time)
        ids = [a.node_id for a in targets]
    doc = {"nodes": ids, "set": applied}
    rt.report(doc, lambda out: out.line(f"sim: {' '.join(applied)} on node(s) "
                                    f"{', '.join(map(str, ids))}"))


@sim.command("inject", epilog="""\b
Examples:
  tkcli sim inject 3 over-temperature
  tkcli sim inject 1-6 0x5000
  tkcli sim inject 3 encoder --after 0.5     # latches 0.5 s later, while a tool runs""")
@click.argument("nodes")
@click.argument("fault")
@click.option("--after", type=click.FloatRange(0, 3600), default=0.0, metavar="S",
              help="Latch the fault S seconds from now (so a running tool sees the EMCY).")
@json_option
def sim_inject(nodes: str, fault: str, after: float) -> None:
    """Latch a fault: over-temperature, over-voltage, under-voltage, over-current,
    encoder, fieldbus-timeout, position-limit, or a code like 0x1000."""
    from tkcli.sim.control import inject, select

    rt = runtime()
    spec = parse_nodes(nodes)
    f = rt.model.fault_by_name(fault)
    with _bench() as bench:
        targets = select(bench, spec)
        if after > 0:
            for a in targets:
                a.pending_faults.append([bench.sim_time + after, f.code])
        else:
            inject(rt.model, targets, f.code)
        ids = [a.node_id for a in targets]
    doc = {"nodes": ids, "fault": f.code, "fault_hex": f.hex, "name": f.name, "after_s": after}
    rt.report(doc, lambda out: out.line(f"sim: {f.hex} {f.name} "
                                    f"{'latched' if not after else f'due in {after:g} s'} "
                                    f"on node(s) {', '.join(map(str, ids))}"))


@sim.command("power-cycle", epilog="""\b
Example:
  tkcli sim power-cycle 3""")
@click.argument("nodes")
@json_option
def sim_power_cycle(nodes: str) -> None:
    """Switch actuators off and on: RAM reloads from EEPROM, saved node ID/bitrate apply."""
    from tkcli.sim.control import power_cycle, select

    rt = runtime()
    spec = parse_nodes(nodes)
    with _bench() as bench:
        targets = select(bench, spec)
        before = [a.node_id for a in targets]
        power_cycle(rt.model, bench, targets)
        after = [a.node_id for a in targets]
    doc = {"nodes": [{"was": b, "now": a} for b, a in zip(before, after)]}

    def human(out: Any) -> None:
        for b, a in zip(before, after):
            out.line(f"sim: node {b} power-cycled" + (f", now at node ID {a}" if a != b
                                                       else ""))

    rt.report(doc, human)


@sim.command("reset", epilog="""\b
Example:
  tkcli sim reset""")
@json_option
def sim_reset() -> None:
    """Back to the default bench: 6 actuators at IDs 1-6, 1 Mbit/s, factory settings."""
    from tkcli.sim import store
    from tkcli.sim.control import init_bench

    rt = runtime()
    path = rt.sim_state_path
    bench = init_bench(rt.model, list(range(1, 7)), 1_000_000, None, [], [])
    with store.locked(path):
        store.save(path, bench)
    rt.report({"state_file": str(path), "actuators": len(bench.actuators)},
            lambda out: out.line(f"sim: reset to 6 actuators at IDs 1-6; {path}"))


@sim.command("advance", epilog="""\b
Example:
  tkcli sim advance 300     # five minutes pass: windings cool""")
@click.argument("seconds", type=click.FloatRange(0, 86400 * 365))
@json_option
def sim_advance(seconds: float) -> None:
    """Move the simulated clock forward (physics, cooling, timeouts) without waiting."""
    rt = runtime()
    from tkcli.sim.control import advance

    with _bench() as bench:
        advance(rt.model, bench, seconds)
    rt.report({"advanced_s": seconds}, lambda out: out.line(f"sim: clock advanced {seconds:g} s"))


@sim.command("serve", epilog="""\b
Examples:
  tkcli sim serve &                   # serving 6 simulated actuators on ws://127.0.0.1:54701/
  tkcli sim serve --port 0            # any free port (printed)
  tkcli -i remote -c ws://127.0.0.1:54701/ scan
  python -m can.logger -i remote -c ws://127.0.0.1:54701/
  tkcli sim inject 3 over-current     # seen by the remote clients at once""")
@click.option("--port", type=click.IntRange(0, 65535), default=54701, show_default=True,
              metavar="N", help="TCP port; 0 picks a free one (printed on start).")
@click.option("--host", default="127.0.0.1", show_default=True, metavar="ADDR",
              help="Address to listen on. Anything but 127.0.0.1 needs --allow-remote-host.")
@click.option("--allow-remote-host", is_flag=True,
              help="Allow --host other than 127.0.0.1: anyone who reaches the port can "
                   "drive the virtual actuators (no authentication).")
@click.option("--bitrate", metavar="RATE",
              help="Serve the nodes at this bitrate (default: the bench's, from sim init "
                   "--bitrate); nodes at another bitrate stay silent, as on a real bus.")
@json_option
def sim_serve(port: int, host: str, allow_remote_host: bool, bitrate: str | None) -> None:
    """Share the virtual actuators with other processes over python-can-remote.

    Runs the bench of the state file on a python-can-remote server (pip install
    "tkcli[sim]") until Ctrl-C or SIGTERM, then saves it and exits 0. Other processes
    reach the actuators with -i remote -c ws://127.0.0.1:N/, python-can's own tools
    included. The state file stays shared: tkcli sim set/inject/advance from other
    processes take effect in the running server within about 50 ms, and the server
    writes its state back as it changes. While it runs, simulated time runs.

    Do not use -i sim on the same state file meanwhile: that runs a second copy of
    the actuators.
    """
    import signal
    import threading

    from tkcli.device.model import format_bitrate, parse_bitrate
    from tkcli.sim.serve import SimServer, check_host

    rt = runtime()
    bind = check_host(host, allow_remote_host)
    rate = None
    if bitrate is not None:
        rate = parse_bitrate(bitrate)
        if rate not in rt.model.baud_table.values():
            from tkcli.errors import UsageError

            raise UsageError(f"--bitrate {bitrate}: the TK actuator supports 250k, 500k, 1M")
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    server = SimServer(rt.sim_state_path, rt.model, host=bind, port=port, bitrate=rate)
    try:
        url = server.start()
        try:
            doc = {"url": url, "host": bind, "port": server.port, "bitrate": server.bitrate,
                   "channel": server.channel, "actuators": server.actuator_count,
                   "state_file": str(rt.sim_state_path)}
            rt.report(doc, lambda out: out.line(
                f"serving {server.actuator_count} simulated actuators on {url}"))
            if not rt.json:
                click.echo(f"sim serve: bench at {format_bitrate(server.bitrate)}bit/s, state "
                           f"file {rt.sim_state_path}; try: tkcli -i remote -c {url} scan; "
                           "Ctrl-C stops", err=True)
            if bind != "127.0.0.1":
                click.echo(f"warning: listening on {bind}: other machines can reach the "
                           "virtual actuators", err=True)
            server.run(stop)
        finally:
            server.stop()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if not rt.json:
        click.echo(f"sim serve: stopped; state saved to {rt.sim_state_path}", err=True)
