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
    from tkcli.device.model import DeviceModel
    from tkcli.link import Link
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
    emitted: bool = False  # a JSON document went out: an error after it goes to stderr only
    record: Path | None = None  # --record FILE: every frame of every bus opened
    record_given: bool = False  # --record on the command line (not TKCLI_RECORD)
    _model: Any = field(default=None, repr=False)
    _recording: Any = field(default=None, repr=False)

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
        return sys.stdin.isatty() and sys.stdout.isatty()

    @property
    def fancy(self) -> bool:
        """Colour and boxes: a terminal, no --json, no NO_COLOR."""
        return sys.stdout.isatty() and not self.json and "NO_COLOR" not in os.environ

    def out(self) -> Out:
        from tkcli.render.output import Out

        return Out(rich=self.fancy)

    # -- bus -------------------------------------------------------------------------------

    @contextlib.contextmanager
    def link(self, bitrate: int | None = None) -> Iterator[Link]:
        """The open bus; with ``-i sim`` the bench of the state file runs meanwhile."""
        from tkcli import bus as connect

        config = connect.resolve(self.interface, self.channel, bitrate or self.bitrate,
                                 self.timeout, environ={})
        with connect.open_link(config, self.model, sim_state=self.sim_state_path) as link, \
                self._recorded(link):
            yield link

    @contextlib.contextmanager
    def _recorded(self, link: Link) -> Iterator[None]:
        """With --record, the link's frames go to the recording (one per invocation)."""
        if self.record is None:
            yield
            return
        if self._recording is None:
            from tkcli.link.record import Recording

            self._recording = Recording(self.record)
        channel = "sim" if link.config.simulated else \
            "remote" if link.config.interface == "remote" else link.config.channel
        try:
            self._recording.start(channel)
        except OSError as exc:
            raise UsageError(f"--record {self.record}: cannot write: "
                             f"{exc.strerror or exc}") from None
        link.observers.append(self._recording.observe)
        try:
            yield
        finally:
            link.observers.remove(self._recording.observe)

    def close_recording(self) -> None:
        """Finish the --record file (at the end of the invocation, whatever happened)."""
        if self._recording is not None:
            rec, self._recording = self._recording, None
            rec.close()

    def job_context(self) -> JobContext:
        from tkcli.ops.job import JobContext

        return JobContext(events=self.on_event, backup_dir=paths.backup_dir(os.environ))

    def on_event(self, event: Event) -> None:
        if event.kind == "warning":
            click.echo(f"warning: {event.text}", err=True)
        elif event.kind == "backup":
            if not self.json:
                click.echo(event.text, err=True)
        elif self.progress_visible:
            click.echo(event.text, err=True)

    @property
    def progress_visible(self) -> bool:
        return sys.stderr.isatty() and not self.json and "NO_COLOR" not in os.environ

    def progress(self, text: str) -> None:
        if self.progress_visible:
            click.echo(text, err=True)

    # -- confirmation ----------------------------------------------------------------------

    def gate(self, needed: bool, yes: bool, dry_run: bool = False) -> None:
        """Off a terminal a change that asks for confirmation needs --yes: refused before
        the bus is opened, so nothing is sent (exit 2)."""
        if needed and not yes and not dry_run and not self.interactive:
            raise UsageError("this change asks for confirmation and this is not a terminal: "
                             "pass --yes to confirm it")

    def confirm(self, question: str, yes: bool) -> None:
        """On a terminal, ask (after the plan is known); --yes skips the question."""
        if yes or not self.interactive:
            return
        if not click.confirm(question, default=False, err=True):
            raise UsageError("cancelled; nothing was changed")

    # -- running and rendering -------------------------------------------------------------

    def execute(self, link: Link, command: str, plan: P,
                run: Callable[[Link, P, JobContext], R], renderer: Renderer, *,
                dry_run: bool = False, yes: bool = False,
                question: str | None = None) -> R | None:
        """The dry run of ``plan``, or (confirmed) its run and the rendered Result."""
        if dry_run:
            self.show_plan(command, plan)
            return None
        if question is not None:
            self.confirm(question, yes)
        result = run(link, plan, self.job_context())
        self.finish(result, renderer)
        return result

    def show_plan(self, command: str, plan: Any) -> None:
        from tkcli.render import plan as render_plan

        skipped = getattr(plan, "skipped", ())
        if self.json:
            self.emit(render_plan.document(command, plan, skipped))
        else:
            render_plan.human(plan, self.out(), skipped)

    def report(self, doc: dict[str, Any], human: Callable[[Out], None]) -> None:
        """A document that is not a job's Result (sim, completion): JSON or human."""
        if self.json:
            self.emit(doc)
        else:
            human(self.out())

    def emit(self, doc: dict[str, Any]) -> None:
        from tkcli.render.output import dump_json

        dump_json(doc)
        self.emitted = True

    def finish(self, result: HasFailure, renderer: Renderer) -> None:
        """Render the Result; its failure (if any) becomes the exit code (DESIGN §6).

        With --json a failure's one document is the error, with the result inside it."""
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
