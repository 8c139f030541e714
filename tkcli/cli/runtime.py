"""What every command needs: options, the device model, the bus, confirmation, output.

A command is a thin wrapper: parse (ParamTypes), ``rt.gate`` (the --yes rule, before any
frame), ``plan``, ``rt.execute`` (dry run, or confirm + run), and rendering of the Result.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

import click

from tkcli import paths
from tkcli.errors import TkError, UsageError

if TYPE_CHECKING:
    from tkcli.cli.progress import ProgressDisplay
    from tkcli.cli.shared_link import SharedLink
    from tkcli.device.model import DeviceModel
    from tkcli.link import BusConfig, Link
    from tkcli.link.link import Observer
    from tkcli.ops.job import Event, JobContext
    from tkcli.render.output import Out

P = TypeVar("P")


class Renderer(Protocol):
    """A render module: the JSON document and the human form of one kind of Result."""

    def document(self, result: Any) -> dict[str, Any]: ...

    def human(self, result: Any, out: Out) -> None: ...


class HasFailure(Protocol):
    def failure(self) -> TkError | None: ...


R = TypeVar("R", bound=HasFailure)


@dataclass
class Runtime:
    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    timeout: float | None = None
    json: bool = False
    debug: bool = False
    sim_state: Path | None = None
    bus: str | None = None  # --bus / TKCLI_BUS as given: NAME, a,b or all (tkcli.cli.buses)
    # one bus of a --bus a,b run (tkcli.cli.fanout): its open Link, and where
    # the documents go instead of stdout
    bus_link: Link | None = None
    sink: Callable[[dict[str, Any]], None] | None = None
    emitted: bool = False  # a JSON document went out: an error after it goes to stderr only
    record: Path | None = None  # --record FILE: every frame of every bus opened
    record_given: bool = False  # --record on the command line (not TKCLI_RECORD)
    auto_bitrate: bool = False  # -b auto: find the rate (listen-only first) before the job
    autobaud: Any = None  # what -b auto found (tkcli.ops.autobaud.AutoResult)
    rate_found: int | None = None  # the one rate -b auto chose (a batch follows it)
    # `tkcli batch` (DESIGN §16): the bus every line shares, and what the batch decides for
    # each line: --yes, --dry-run, whether a line may prompt (None: a terminal decides;
    # never when the script comes on stdin) and why it may not
    shared: SharedLink | None = None
    yes_all: bool = False
    dry_run_all: bool = False
    can_prompt: bool | None = None
    no_prompt: str = "this is not a terminal"
    yes_hint: str = "pass --yes to confirm it"
    pin: tuple[int, int] | None = None  # (node, serial): checked when the bus is got
    pin_failed: bool = False
    interrupted: bool = False  # Ctrl-C ended the command (a stream ends normally on it)
    _model: Any = field(default=None, repr=False)
    _recording: Any = field(default=None, repr=False)
    _owns_recording: bool = field(default=True, repr=False)
    _display: ProgressDisplay | None = field(default=None, repr=False)
    _title: str | None = field(default=None, repr=False)

    @property
    def simulated(self) -> bool:
        return self.interface == "sim"

    @property
    def model(self) -> DeviceModel:
        if self._model is None:
            from tkcli.device.model import load_model

            self._model = load_model(str(paths.config_dir(os.environ) / "models"))
        return self._model  # type: ignore[no-any-return]

    @property
    def sim_state_path(self) -> Path:
        return self.sim_state or paths.sim_state_file(os.environ)

    @property
    def interactive(self) -> bool:
        """A person at a terminal who can answer a prompt."""
        if self.can_prompt is not None:
            return self.can_prompt
        return sys.stdin.isatty() and sys.stdout.isatty()

    def confirmed(self, yes: bool) -> bool:
        """--yes on the command, or on the batch it is a line of."""
        return yes or self.yes_all

    def dry(self, dry_run: bool) -> bool:
        """--dry-run on the command, or on the batch it is a line of."""
        return dry_run or self.dry_run_all

    @property
    def fancy(self) -> bool:
        """Colour and boxes: a terminal, no --json, no NO_COLOR."""
        return sys.stdout.isatty() and not self.json and "NO_COLOR" not in os.environ

    def out(self) -> Out:
        from tkcli.render.output import Out

        return Out(rich=self.fancy)

    # -- bus -------------------------------------------------------------------------------

    @contextlib.contextmanager
    def link(self, bitrate: int | None = None, *, find_rates: bool = False,
             listen: bool = False) -> Iterator[Link]:
        """The open bus; with ``-i sim`` the bench of the state file runs meanwhile. In a
        batch, the bus the batch holds open (opened for these options if it is not).

        With ``-b auto`` (or ``find_rates``: scan --all-bitrates) the rate is found first
        (DESIGN §4, :mod:`tkcli.ops.autobaud`) and the link opened there; nodes at several
        rates are a usage error unless ``find_rates`` (the caller then visits each).

        ``listen`` (trace): the adapter opened in its listen-only mode where python-can
        offers one for it (elsewhere as usual; the job itself sends nothing).

        While the bus is open, a job that takes longer than half a second shows its
        progress on a terminal (until its result is printed)."""
        from tkcli import bus as connect
        from tkcli.cli import interrupt

        if self.bus_link is not None:  # one bus of several (tkcli.cli.fanout)
            yield self.bus_link
            return
        if self.bus is not None:
            from tkcli.cli.buses import refuse_in_batch, several

            refuse_in_batch(self)

            if several(self):
                from tkcli.cli import fanout

                if self.record is not None:
                    raise UsageError(f"--record {self.record}: one file records one bus; "
                                     "with several buses record each on its own "
                                     "(--bus NAME --record FILE)")

                ctx = click.get_current_context()
                fanout.check(self, ctx.info_name or "", ctx.params)
                raise fanout.FanOut()
        auto = (self.auto_bitrate and bitrate is None) or find_rates
        if self.bus is not None:  # a named bus (tkcli.cli.buses)
            from tkcli.cli.buses import single_config

            config = single_config(self, bitrate or (None if auto else self.bitrate))
        else:
            config = connect.resolve(self.interface, self.channel,
                                     bitrate or (None if auto else self.bitrate),
                                     self.timeout, environ={})
        if auto:
            from tkcli.link.link import listen_only_kwargs
            from tkcli.ops import autobaud

            listen_only_kwargs(config.interface, config.simulated)  # refuse before opening
            if not config.simulated and config.bitrate is None:
                config = config.with_bitrate(autobaud.RATES[0])
        silent = auto
        if listen:
            from tkcli.link.link import supports_listen_only

            silent = silent or supports_listen_only(config.interface, config.simulated)
        observers = self._recorders(config)  # before the bus opens: no frame missed
        interrupt.begin()  # from here on Ctrl-C stops the job at a safe point
        self._arm_progress()
        try:
            with contextlib.ExitStack() as stack:
                if self.shared is not None:
                    link = self.shared.get(config, self.sim_state_path, listen_only=silent,
                                           observers=observers)
                else:
                    link = stack.enter_context(self._open(config, silent, observers))
                link.stop = interrupt.stop_event()
                if self._recording is not None and observers:
                    self._recording.bus_opened = True
                stack.enter_context(self._recorded(link, observers))
                if auto:
                    self._find_rate(link, find_rates)
                if self.pin is not None:
                    self._check_pin(link, *self.pin)
                yield link
        finally:
            self.quiet()

    def _open(self, config: Any, listen_only: bool, observers: tuple[Observer, ...] = ()) \
            -> contextlib.AbstractContextManager[Link]:
        """The one bus of this command: -i/-c/-b, or the one ``--bus`` names (the
        recording is attached to that one once it is open)."""
        from tkcli import bus as connect

        if self.bus is None:
            return connect.open_link(config, self.model, sim_state=self.sim_state_path,
                                     listen_only=listen_only, observers=observers)
        from tkcli.cli.buses import open_single

        return open_single(self, config, listen_only)

    def _check_pin(self, link: Link, node: int, serial: int) -> None:
        from tkcli.ops.batch import check_serial

        try:
            check_serial(link, node, serial)
        except TkError:
            self.pin_failed = True
            raise

    def _find_rate(self, link: Link, many: bool) -> None:
        from tkcli.device.model import format_bitrate
        from tkcli.ops import autobaud

        result = autobaud.run(link, autobaud.plan(), self.job_context())
        self.autobaud = result
        if not self.json:
            self._note(result.text())
        if many:
            failure = result.failure()
            if failure is not None:
                raise failure
            rate = result.found[0]
        else:
            rate = result.one_rate()
            self.rate_found = rate
            if not self.json:
                self._note(f"-b auto: using {format_bitrate(rate)}bit/s (next time: -b "
                           f"{format_bitrate(rate)})")
        link.reopen(rate)
        link.meter.reset()

    def _recorders(self, config: BusConfig) -> tuple[Observer, ...]:
        """With --record, the observer that records (the file opened at the first bus)."""
        if self.record is None:
            return ()
        if self._recording is None or self._recording.path != self.record:
            from tkcli.link.record import Recording

            self._recording = Recording(self.record)
            self._owns_recording = True
        channel = "sim" if config.simulated else \
            "remote" if config.interface == "remote" else config.channel
        try:
            self._recording.start(channel)
        except OSError as exc:
            raise UsageError(f"--record {self.record}: cannot write: "
                             f"{exc.strerror or exc}") from None
        return (self._recording.observe,)

    @contextlib.contextmanager
    def _recorded(self, link: Link, observers: tuple[Observer, ...]) -> Iterator[None]:
        """The recording sees the link's frames while the command has it (a batch's
        open bus too), and no longer."""
        for obs in observers:
            if obs not in link.observers:
                link.observers.append(obs)
        try:
            yield
        finally:
            for obs in observers:
                with contextlib.suppress(ValueError):
                    link.observers.remove(obs)

    def close_recording(self) -> None:
        """Finish the --record file (at the end of the invocation, whatever happened); a
        batch line leaves the batch's file to the batch."""
        rec, self._recording = self._recording, None
        if rec is not None and self._owns_recording:
            rec.close()

    def share_recording(self, line: Runtime) -> None:
        """A batch line records into the batch's --record file (one file, every line's
        frames), unless the line names a file of its own."""
        if self.record is None:
            return
        if self._recording is None:
            from tkcli.link.record import Recording

            self._recording = Recording(self.record)
            self._owns_recording = True
        line.record, line._recording, line._owns_recording = \
            self.record, self._recording, False

    def job_context(self) -> JobContext:
        from tkcli.cli import interrupt
        from tkcli.ops.job import JobContext

        return JobContext(events=self.on_event, backup_dir=paths.backup_dir(os.environ),
                          stop=interrupt.stop_event())

    def on_event(self, event: Event) -> None:
        display = self._display
        if event.kind == "warning":
            self._note(f"warning: {event.text}")
        elif event.kind in ("prompt", "motion"):
            # a job asks the person at the terminal to act; or (tune) the drive's power
            # changes: said even off a terminal
            self._note(event.text)
        elif event.kind == "backup":
            if not self.json:
                self._note(event.text)
        elif display is None:
            return  # progress is for a person at a terminal only
        elif event.kind == "node_done":
            display.node_done()  # the result prints the node's line, once
        else:
            display.step(event.text)

    def _note(self, text: str) -> None:
        if self._display is not None:
            self._display.note(text)
        else:
            click.echo(text, err=True)

    @property
    def progress_visible(self) -> bool:
        """Progress displays: stderr is a terminal, no --json, no NO_COLOR."""
        return sys.stderr.isatty() and not self.json and "NO_COLOR" not in os.environ

    def progress(self, text: str) -> None:
        """What the command is about to do, as the title of its progress display."""
        self._title = text
        if self._display is not None:
            self._display.title(text)

    def _arm_progress(self) -> None:
        if self._display is not None or not self.progress_visible:
            return
        from tkcli.cli.progress import ProgressDisplay

        title = self._title
        if title is None:
            ctx = click.get_current_context(silent=True)
            title = ctx.command_path if ctx is not None else "tkcli"
        self._display = ProgressDisplay(title)
        self._display.start()

    def quiet(self) -> None:
        """Erase the progress display (before a prompt, a result, a stream's output)."""
        display, self._display = self._display, None
        if display is not None:
            display.stop()

    # -- confirmation ----------------------------------------------------------------------

    def gate(self, needed: bool, yes: bool, dry_run: bool = False) -> None:
        """Off a terminal a change that asks for confirmation needs --yes: refused before
        the bus is opened, so nothing is sent (exit 2)."""
        if needed and not self.confirmed(yes) and not self.dry(dry_run) \
                and not self.interactive:
            raise UsageError(f"this change asks for confirmation and {self.no_prompt}: "
                             f"{self.yes_hint}")

    def confirm(self, question: str, yes: bool) -> None:
        """On a terminal, ask (after the plan is known); --yes skips the question."""
        if self.confirmed(yes) or not self.interactive:
            return
        from tkcli.cli import interrupt

        self.quiet()
        with interrupt.prompting():  # Ctrl-C at the question: no (nothing was sent yet)
            answer = click.confirm(question, default=False, err=True)
        if not answer:
            raise UsageError("cancelled; nothing was changed")

    # -- running and rendering -------------------------------------------------------------

    def execute(self, link: Link, command: str, plan: P,
                run: Callable[[Link, P, JobContext], R], renderer: Renderer, *,
                dry_run: bool = False, yes: bool = False,
                question: str | None = None) -> R | None:
        """The dry run of ``plan``, or (confirmed) its run and the rendered Result."""
        if self.dry(dry_run):
            self.show_plan(command, plan)
            return None
        if question is not None:
            with link.meter.paused():  # a person's time is no bus time
                self.confirm(question, yes)
        result = run(link, plan, self.job_context())
        self.finish(result, renderer)
        return result

    def show_plan(self, command: str, plan: Any) -> None:
        from tkcli.render import plan as render_plan

        self.quiet()
        skipped = getattr(plan, "skipped", ())
        if self.json:
            self.emit(render_plan.document(command, plan, skipped))
        else:
            render_plan.human(plan, self.out(), skipped)

    def report(self, doc: dict[str, Any], human: Callable[[Out], None]) -> None:
        """A document that is not a job's Result (sim, completion): JSON or human."""
        self.quiet()
        if self.json:
            self.emit(doc)
        else:
            human(self.out())

    def emit(self, doc: dict[str, Any]) -> None:
        from tkcli.render.output import dump_json

        if self.sink is not None:
            self.sink(doc)
        else:
            dump_json(doc)
        self.emitted = True

    def finish(self, result: HasFailure, renderer: Renderer) -> None:
        """Render the Result; its failure (if any) becomes the exit code (DESIGN §6).

        With --json a failure's one document is the error, with the result inside it."""
        self.quiet()
        error = result.failure()
        doc = renderer.document(result)
        if self.json:
            if error is None:
                self.emit(doc)
                return
            error.details.setdefault("result", doc)
            raise error
        renderer.human(result, self.out())
        if error is not None:
            raise error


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
                        callback=set_json, is_eager=True,
                        help="Output one JSON document.")(f)


def yes_option(f: Callable[..., Any]) -> Callable[..., Any]:
    return click.option("-y", "--yes", is_flag=True,
                        help="Confirm without a prompt (needed off a terminal).")(f)


def dry_run_option(f: Callable[..., Any]) -> Callable[..., Any]:
    return click.option("-n", "--dry-run", is_flag=True,
                        help="Read what is needed to plan, print the exact SDO/NMT "
                             "sequence; write nothing.")(f)


def save_option(f: Callable[..., Any]) -> Callable[..., Any]:
    return click.option("--save", is_flag=True,
                        help="Store to EEPROM (0x1010 'save', once) after the verified "
                             "writes; a backup is written first.")(f)


def boot_timeout_option(f: Callable[..., Any]) -> Callable[..., Any]:
    from tkcli.cli.types import Finite

    return click.option("--boot-timeout", type=Finite(0.01, 60, unit="s"), default=3.0,
                        show_default=True, metavar="S",
                        help="How long to wait for the boot-up after the reset.")(f)


def write_options(f: Callable[..., Any]) -> Callable[..., Any]:
    """--dry-run, --yes and --json: what every write command takes."""
    return dry_run_option(yes_option(json_option(f)))


def allow_enabled_option(f: Callable[..., Any]) -> Callable[..., Any]:
    return click.option("--allow-enabled", is_flag=True,
                        help="Reset a node even when its drive is enabled (the reset drops "
                             "its torque; refused without this, exit 9).")(f)
