"""The ``tkcli`` group: global options, lazy subcommands, and the error boundary.

Subcommand modules are imported only when their command runs, so ``tkcli --help`` and
``tkcli --version`` stay well under the cost of importing canopen (DESIGN §11).
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path
from typing import Any

import click

from tkcli import __version__
from tkcli.cli.auto_rate import RATE_OR_AUTO
from tkcli.cli.buses import BUS_HELP, add_bus_option, set_bus
from tkcli.cli.complete import complete_interfaces
from tkcli.cli.runtime import Runtime, set_json
from tkcli.cli.types import Finite, Group
from tkcli.errors import TkError

# name -> (module:attribute, short help); the short help is here so --help imports nothing
COMMANDS: dict[str, tuple[str, str]] = {
    "scan": ("tkcli.cli.cmd_scan:scan", "Find every node on the bus and identify it."),
    "info": ("tkcli.cli.cmd_info:info", "Everything a node tells about itself."),
    "get": ("tkcli.cli.cmd_get:get", "Read named parameters."),
    "set": ("tkcli.cli.cmd_set:set_", "Write named parameters (read back, optional save)."),
    "set-node-id": ("tkcli.cli.cmd_set_node_id:set_node_id", "Change a node's ID (verified)."),
    "set-baud": ("tkcli.cli.cmd_set_baud:set_baud", "Change the bitrate of one or all nodes."),
    "set-impedance": ("tkcli.cli.cmd_set_impedance:set_impedance",
                      "Tune Kp, Kd, theta_ref, tau_sat."),
    "mode": ("tkcli.cli.cmd_mode:mode", "Read or set the control mode."),
    "save": ("tkcli.cli.cmd_save:save", "Store the configuration to EEPROM."),
    "restore-defaults": ("tkcli.cli.cmd_restore_defaults:restore_defaults",
                         "Restore factory defaults (0x1011), reset, report."),
    "faults": ("tkcli.cli.cmd_faults:faults", "Decode active faults and history; clear them."),
    "status": ("tkcli.cli.cmd_status:status", "One line per node: NMT, drive, mode, fault."),
    "monitor": ("tkcli.cli.cmd_monitor:monitor", "Stream position, velocity, torque, temps."),
    "tune": ("tkcli.cli.cmd_tune:tune", "Measure a joint's step response (moves it)."),
    "dump": ("tkcli.cli.cmd_dump:dump", "Write a bus file from live devices."),
    "diff": ("tkcli.cli.cmd_diff:diff", "Compare a bus file with the devices."),
    "apply": ("tkcli.cli.cmd_apply:apply", "Bring the devices to a bus or gain file."),
    "sdo": ("tkcli.cli.cmd_sdo:sdo", "Raw SDO read and write of any object."),
    "nmt": ("tkcli.cli.cmd_nmt:nmt", "Send NMT commands (start, stop, preop, reset...)."),
    "commission": ("tkcli.cli.cmd_commission:commission",
                   "Bring up a robot from factory-fresh actuators, recorded."),
    "export": ("tkcli.cli.cmd_export:export", "Export a robot for ROS 2 (ros2_canopen)."),
    "lss": ("tkcli.cli.cmd_lss:lss", "CiA 305 LSS: find unconfigured actuators, assign IDs."),
    "sim": ("tkcli.cli.cmd_sim:sim", "Manage the virtual actuators (-i sim)."),
    "trace": ("tkcli.cli.cmd_trace:trace", "Decode bus traffic, live or from a log file."),
    "completion": ("tkcli.cli.cmd_completion:completion", "Print a shell completion script."),
    "batch": ("tkcli.cli.cmd_batch:batch", "Run many tkcli commands in one process, one bus."),
    "backups": ("tkcli.cli.cmd_backups:backups", "List, show and prune configuration backups."),
}


def available_commands() -> dict[str, tuple[str, str]]:
    out = {}
    for name, (target, short) in COMMANDS.items():
        module = target.split(":")[0]
        if importlib.util.find_spec(module) is not None:
            out[name] = (target, short)
    return out


class LazyGroup(Group):
    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(available_commands())

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        entry = available_commands().get(cmd_name)
        if entry is None:
            return None
        module, _, attr = entry[0].partition(":")
        cmd = getattr(importlib.import_module(module), attr)
        assert isinstance(cmd, click.Command)
        add_bus_option(cmd)
        return cmd

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, short) for name, (_, short) in available_commands().items()]
        with formatter.section("Commands"):
            formatter.write_dl(rows)


EPILOG = """\b
Examples:
  tkcli -i sim scan                 # the bundled virtual actuators
  tkcli -i socketcan -c can0 scan   # a real bus
  tkcli -i sim get 3 kp
  tkcli -i sim faults all --clear

Exit codes: 0 ok, 1 internal error, 2 usage, 3 bus unavailable, 4 no response,
5 refused by device, 6 verification failed, 7 partial, 8 fault active,
9 mismatch, 130 interrupted.  See tkcli(1)."""


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]},
             epilog=EPILOG)
@click.version_option(__version__, "-V", "--version", prog_name="tkcli",
                      message="%(prog)s %(version)s")
@click.option("-i", "--interface", envvar="TKCLI_INTERFACE", metavar="NAME",
              shell_complete=complete_interfaces,
              help="python-can interface (socketcan, pcan, kvaser, slcan, remote, ...) or "
                   "'sim' for the virtual actuators. [env: TKCLI_INTERFACE]")
@click.option("-c", "--channel", envvar="TKCLI_CHANNEL", metavar="CHANNEL",
              help="Interface channel (can0, PCAN_USBBUS1, ws://127.0.0.1:N/ ...). "
                   "[env: TKCLI_CHANNEL]")
@click.option("-b", "--bitrate", envvar="TKCLI_BITRATE", metavar="RATE", type=RATE_OR_AUTO,
              help="Bitrate of the CiA 301 table: 10k 20k 50k 125k 250k 500k 800k 1M (or "
                   "250000, ...; the TK actuators use 250k, 500k, 1M), or auto (find it: "
                   "listen-only first, then probes). Default: as the adapter is configured. "
                   "[env: TKCLI_BITRATE]")
@click.option("--timeout", envvar="TKCLI_TIMEOUT", metavar="S",
              type=Finite(0.001, 60, unit="s"),
              help="SDO response timeout in seconds (default 0.3). [env: TKCLI_TIMEOUT]")
@click.option("--sim-state", envvar="TKCLI_SIM_STATE", metavar="PATH",
              type=click.Path(dir_okay=False, path_type=Path),
              help="State file of the virtual actuators. [env: TKCLI_SIM_STATE]")
@click.option("--record", envvar="TKCLI_RECORD", metavar="FILE",
              type=click.Path(dir_okay=False, path_type=Path),
              help="Write every frame this invocation sends and receives to FILE "
                   "(.log candump, .asc, .blf, .trc, .csv); decode it with `tkcli trace "
                   "FILE`. [env: TKCLI_RECORD]")
@click.option("--json", "json_", is_flag=True, expose_value=False, callback=set_json,
              help="Output one JSON document (streams: one object per line).")
@click.option("--bus", "bus_", envvar="TKCLI_BUS", metavar="NAME[,NAME]|all",
              expose_value=False, callback=set_bus, help=BUS_HELP)
@click.option("--debug", is_flag=True, help="Show tracebacks and library logs.")
@click.pass_context
def cli(ctx: click.Context, interface: str | None, channel: str | None,
        bitrate: int | str | None, timeout: float | None, sim_state: Path | None,
        record: Path | None, debug: bool) -> None:
    """Configure and diagnose Tendonkindle TK actuators over CANopen."""
    rt = ctx.ensure_object(Runtime)
    if rt.bus is not None and ctx.invoked_subcommand == "batch":
        raise click.UsageError("--bus (or TKCLI_BUS) with batch: a batch runs every line on "
                               "one bus; give it -i/-c/-b", ctx)
    rt.interface = interface.strip().lower() if interface else None
    rt.auto_bitrate = bitrate == "auto"
    rt.channel, rt.timeout = channel, timeout
    rt.bitrate = bitrate if isinstance(bitrate, int) else None
    rt.sim_state, rt.debug = sim_state, debug
    if record is not None:
        from tkcli.link.record import check_target

        check_target(record)
        rt.record = record
        rt.record_given = ctx.get_parameter_source("record") is \
            click.core.ParameterSource.COMMANDLINE
    _quiet_libraries(debug)


def _quiet_libraries(debug: bool) -> None:
    import logging

    if debug:
        logging.basicConfig(level=logging.DEBUG, stream=sys.stderr,
                            format="%(name)s: %(message)s")
        return
    # canopen and python-can log transfer errors; tkcli reports them itself
    for name in ("canopen", "can", "can_remote", "tkcli"):
        log = logging.getLogger(name)
        log.addHandler(logging.NullHandler())
        log.propagate = False


def main(argv: list[str] | None = None) -> None:
    """Entry point: run the group, map every failure onto the exit codes of DESIGN §6.

    ``tkcli.__main__`` installs the Ctrl-C handler before this module is imported; a
    script generated for this entry point gets it here, as early as it can."""
    from tkcli.cli import interrupt

    interrupt.install()
    args = list(sys.argv[1:] if argv is None else argv)
    code = run(args)
    interrupt.finished()
    sys.exit(code)


def run(args: list[str], prog_name: str = "tkcli", rt: Runtime | None = None) -> int:
    """One command line through the click tree and the error boundary: its exit code.

    ``rt`` is the Runtime it runs in (a batch line's: the batch's open bus, --yes...).
    The --record file is finished here, whatever happened."""
    rt = rt or Runtime()
    code = 1
    try:
        code = _run(rt, args, prog_name)
    finally:
        try:
            rt.close_recording()
        except OSError as exc:
            click.echo(f"error: the --record file could not be written: {exc}", err=True)
            code = code or 2
    return code


def _run(rt: Runtime, args: list[str], prog_name: str) -> int:
    from tkcli.cli.fanout import FanOut

    try:
        try:
            cli.main(args=args, prog_name=prog_name, standalone_mode=False, obj=rt)
        except FanOut:  # --bus a,b: the line again on each bus, in parallel
            from tkcli.cli import fanout

            return fanout.run(args, rt, prog_name)
        return 0
    except click.exceptions.Exit as exc:
        return int(exc.exit_code)
    except click.exceptions.Abort:  # Ctrl-C (or end of input) at a question
        return _report(rt, "interrupted", "interrupted at the question; nothing was changed",
                       None, 130)
    except click.UsageError as exc:
        # the help of the command that was actually given, from click's own context
        path = exc.ctx.command_path if exc.ctx is not None else prog_name
        hint = f"see '{path} -h'"
        return _report(rt, "usage", exc.format_message(), hint, 2)
    except TkError as exc:
        if rt.debug:
            import traceback

            traceback.print_exc()
        return _report(rt, exc.kind, exc.message, exc.hint, exc.exit_code, exc.as_dict())
    except KeyboardInterrupt:
        return _report(rt, "interrupted", "interrupted", None, 130)
    except BrokenPipeError:
        return 0
    except Exception as exc:
        import traceback

        if rt.debug:
            traceback.print_exc()
        msg = f"internal error: {type(exc).__name__}: {exc}"
        return _report(rt, "internal", msg, "this is a bug in tkcli; please report it with "
                       "the output of the same command with --debug", 1)


def _report(rt: Runtime, kind: str, message: str, hint: str | None, code: int,
            doc: dict[str, Any] | None = None) -> int:
    line = f"error: {message}" + (f" ({hint})" if hint else "")
    if rt.sink is None:  # one bus of several: the merged report says it (tkcli.cli.fanout)
        click.echo(line, err=True)
    if rt.json and not rt.emitted:
        from tkcli.render.common import schema

        err = doc or {"type": kind, "message": message, "hint": hint, "node": None,
                      "exit_code": code}
        rt.emit({"schema": schema("error"), "error": err})
    return code
