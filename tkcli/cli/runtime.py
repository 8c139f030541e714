"""What every command needs: options, the device model, the bus, output and confirmation."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from tkcli.errors import UsageError

if TYPE_CHECKING:
    from tkcli.device.model import DeviceModel
    from tkcli.link import Link


def state_dir() -> Path:
    base = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local",
                                                            "state")
    return Path(base) / "tkcli"


def config_dir() -> Path:
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"),
                                                             ".config")
    return Path(base) / "tkcli"


@dataclass
class Runtime:
    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    timeout: float = 0.3
    json: bool = False
    debug: bool = False
    sim_state: Path | None = None
    emitted: bool = False  # a JSON document went out: an error after it goes to stderr only
    _model: Any = field(default=None, repr=False)
    bench: Any = field(default=None, repr=False)

    @property
    def simulated(self) -> bool:
        return self.interface == "sim"

    @property
    def model(self) -> DeviceModel:
        if self._model is None:
            from tkcli.device.model import load_model

            self._model = load_model(str(config_dir() / "models"))
        return self._model  # type: ignore[no-any-return]

    @property
    def sim_state_path(self) -> Path:
        return self.sim_state or state_dir() / "sim-state.json"

    @property
    def stdout_tty(self) -> bool:
        return sys.stdout.isatty()

    @property
    def interactive(self) -> bool:
        """A person at a terminal who can answer a prompt."""
        return sys.stdin.isatty() and sys.stdout.isatty()

    @property
    def fancy(self) -> bool:
        """Colour and boxes: a terminal, no --json, no NO_COLOR."""
        return self.stdout_tty and not self.json and "NO_COLOR" not in os.environ

    def progress(self, text: str) -> None:
        if sys.stderr.isatty() and not self.json:
            click.echo(text, err=True)

    # -- bus -------------------------------------------------------------------------------

    @contextlib.contextmanager
    def link(self, bitrate: int | None = None) -> Iterator[Link]:
        """The open bus; with ``-i sim`` the bench of the state file runs meanwhile."""
        from tkcli.link import BusConfig, Link

        rate = bitrate or self.bitrate
        if self.simulated:
            from tkcli.sim.session import max_latency, sim_session

            with sim_session(self.sim_state_path, self.model, name=self.channel) as bench:
                self.bench = bench
                cfg = BusConfig("sim", bench.name, rate or bench.state.bitrate, self.timeout,
                                simulated=True, scan_window=0.01 + 2 * max_latency(bench))
                link = Link(cfg, self.model)
                try:
                    link.open()
                    yield link
                finally:
                    link.close()
                    self.bench = None
            return
        interface = self.interface
        if interface is None:
            interface = python_can_interface()
        cfg = BusConfig(interface, self.channel, rate, self.timeout)
        link = Link(cfg, self.model)
        try:
            link.open()
            yield link
        finally:
            link.close()

    # -- output ----------------------------------------------------------------------------

    def emit(self, doc: dict[str, Any], human: Callable[[], None]) -> None:
        if self.json:
            from tkcli.render.output import dump_json

            dump_json(doc)
            self.emitted = True
        else:
            human()

    def print_plan(self, steps: list[str]) -> None:
        """--dry-run: the exact sequence that would be sent; nothing is sent."""
        if self.json:
            from tkcli.render.output import dump_json

            dump_json({"dry_run": True, "steps": steps})
            return
        click.echo("dry run: nothing is sent. The sequence would be:")
        for i, s in enumerate(steps, 1):
            click.echo(f"  {i}. {s}")

    def confirm(self, question: str, yes: bool) -> None:
        """Ask on a TTY; off a TTY only ``--yes`` lets the change through."""
        if yes:
            return
        if self.interactive:
            if not click.confirm(question, default=False, err=True):
                raise UsageError("cancelled; nothing was changed")
            return
        raise UsageError(f"{question.rstrip('?')}: not a terminal, so pass --yes to confirm",
                         hint="add --yes to run this without a prompt")


def bus_line(bus: str, simulated: bool) -> str:
    """The line naming the bus a result came from; the sim always says it is simulated."""
    return f"bus: {bus}" + (" -- SIMULATED actuators" if simulated else "")


def python_can_interface() -> str | None:
    """python-can's own configuration (CAN_INTERFACE, ~/.canrc, can.ini), if any."""
    from can.util import load_config

    try:
        cfg = load_config()
    except Exception as exc:  # an unknown interface named in CAN_INTERFACE or ~/.canrc
        from tkcli.errors import BusError

        raise BusError(f"python-can configuration names an unusable interface: {exc}",
                       hint="fix CAN_INTERFACE / ~/.canrc, give -i, or use -i sim") from None
    value = cfg.get("interface")
    return str(value) if value else None


def runtime() -> Runtime:
    ctx = click.get_current_context()
    obj = ctx.find_object(Runtime)
    if obj is None:
        obj = ctx.ensure_object(Runtime)
    return obj


def set_json(ctx: click.Context, param: click.Parameter, value: bool) -> None:
    if value:
        ctx.ensure_object(Runtime).json = True


def json_option(f: Callable[..., Any]) -> Callable[..., Any]:
    return click.option("--json", "json_", is_flag=True, expose_value=False,
                        callback=set_json, help="Output one JSON document.")(f)


def yes_option(f: Callable[..., Any]) -> Callable[..., Any]:
    return click.option("-y", "--yes", is_flag=True,
                        help="Confirm without a prompt (needed off a terminal).")(f)


def positive_seconds(ctx: click.Context, param: click.Parameter, value: float | None) \
        -> float | None:
    """Callback for durations: more than 0 s (and at most a year)."""
    if value is not None and not 0 < value <= 86400 * 365:
        raise click.BadParameter(f"{value:g} is out of range; allowed: more than 0 s")
    return value


def boot_timeout_option(f: Callable[..., Any]) -> Callable[..., Any]:
    return click.option("--boot-timeout", type=click.FloatRange(0.01, 60), default=3.0,
                        show_default=True, metavar="S",
                        help="How long to wait for the boot-up after the reset.")(f)


def dry_run_option(f: Callable[..., Any]) -> Callable[..., Any]:
    return click.option("-n", "--dry-run", is_flag=True,
                        help="Print the exact SDO/NMT sequence; send nothing.")(f)
