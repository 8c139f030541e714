"""Running a batch script (DESIGN §16): every line through the same click tree and jobs
as a single command, in this process, on one bus kept open across the lines.

Each line runs in a Runtime of its own (``tkcli.cli.main.run``: the same error boundary
and exit code as the command alone) that shares the batch's :class:`SharedLink`, gets
the batch's --yes and --dry-run, and the batch's bus options before its own (so a
line's ``-b 500k`` wins for that line). Every line is parsed (options, values, node
IDs) before the first one runs: a typo on the last line stops the batch before anything
is sent. A ``sim`` line works on the state file directly, so the bus (and its running
bench) is closed before it and reopened after it: the state file is then exactly what
separate invocations would have left.
"""

from __future__ import annotations

import contextlib
import io
import json
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import click

from tkcli.cli.runtime import Runtime
from tkcli.cli.shared_link import SharedLink
from tkcli.cli.types import NodeList, NodesType, NodeType
from tkcli.errors import UsageError
from tkcli.ops import batch as job
from tkcli.ops.batch import BatchResult, LineOutcome, Parsed, ScriptLine

# commands that never open the bus (a sim line closes the batch's bus first)
BUS_FREE = frozenset({"sim", "backups", "completion"})
# what a batch cannot run: itself, a server, help texts
REFUSED = {("batch",): "a batch cannot run another batch",
           ("sim", "serve"): "`sim serve` runs until it is stopped; start it beside the "
                             "batch and point the batch at it with -i remote -c URL"}
HELP_WORDS = frozenset({"-h", "--help", "-V", "--version"})


@dataclass
class Batch:
    """What the batch command was given."""

    rt: Runtime  # the batch's own (its global options, --json)
    yes: bool
    dry_run: bool
    keep_going: bool
    from_stdin: bool
    bitrate: int | None = None  # the rate lines use without -b: -b, or followed

    def base_args(self) -> list[str]:
        """The batch's bus options, given to every line before its own words."""
        rt = self.rt
        out: list[str] = []
        if rt.interface:
            out += ["-i", rt.interface]
        if rt.channel:
            out += ["-c", rt.channel]
        if self.bitrate:
            out += ["-b", str(self.bitrate)]
        elif rt.auto_bitrate:
            out += ["-b", "auto"]  # until a line found the rate: then that rate
        if rt.timeout is not None:
            out += ["--timeout", repr(rt.timeout)]
        if rt.sim_state is not None:
            out += ["--sim-state", str(rt.sim_state)]
        if rt.debug:
            out.append("--debug")
        return out

    def line_runtime(self, shared: SharedLink, parsed: Parsed) -> Runtime:
        pin = None
        if parsed.line.serial is not None:
            assert parsed.node is not None
            pin = (parsed.node, parsed.line.serial)
        # decided before a line's stdout is collected (--json): a person at the terminal
        # answers the line's question on stderr, as for the command alone
        terminal = sys.stdin.isatty() and sys.stdout.isatty()
        rt = Runtime(json=self.rt.json, shared=shared, yes_all=self.yes,
                     dry_run_all=self.dry_run, can_prompt=terminal and not self.from_stdin,
                     no_prompt="the batch script comes on stdin" if self.from_stdin
                     else "this is not a terminal",
                     yes_hint="pass --yes on the line, or to `tkcli batch` for every line",
                     pin=pin)
        self.rt.share_recording(rt)  # --record on the batch: every line's frames
        rt.progress(f"line {parsed.line.number}: {parsed.line.text}")
        return rt


# -- parsing every line first ----------------------------------------------------------------


def parse_lines(batch: Batch, lines: list[ScriptLine], source: str) -> list[Parsed]:
    return [parse_line(batch, line, source) for line in lines]


def parse_line(batch: Batch, line: ScriptLine, source: str) -> Parsed:
    """The line through the click tree (options, values, node IDs checked), nothing run;
    UsageError naming the line otherwise."""
    from tkcli.cli.main import cli

    where = f"{source}, line {line.number}"
    words = list(line.words)
    if HELP_WORDS & set(words[:words.index("--")] if "--" in words else words):
        raise UsageError(f"{where}: help is not a batch line ({line.text}); see "
                         "'tkcli COMMAND -h'")
    try:
        path, leaf, params = _resolve(cli, [*batch.base_args(), *words])
    except click.UsageError as exc:
        cmd = exc.ctx.command_path if exc.ctx is not None else "tkcli"
        raise UsageError(f"{where}: {exc.format_message()} ({line.text})",
                         hint=f"see '{cmd} -h'") from None
    except click.exceptions.Exit:
        raise UsageError(f"{where}: incomplete command ({line.text})") from None
    refused = REFUSED.get(path[:2]) or REFUSED.get(path[:1])
    if refused:
        raise UsageError(f"{where}: {refused} ({line.text})")
    node = _node_of(leaf, params)
    if line.serial is not None:
        if path[0] in BUS_FREE:
            raise UsageError(f"{where}: --expect-serial pins a node on the bus; "
                             f"`{' '.join(path)}` does not talk to one")
        if node is None:
            raise UsageError(f"{where}: --expect-serial pins one node, and this line does "
                             f"not name exactly one ({line.text})")
    stream = path[0] == "monitor" or (path[0] == "faults" and bool(params.get("watch")))
    return Parsed(line, path, node, stream)


def _resolve(root: click.Command, args: list[str]) \
        -> tuple[tuple[str, ...], click.Command, dict[str, Any]]:
    """The command path of ``args``, its command and its parsed parameters (click's own
    parsing and conversion; no callback of a command runs)."""
    with contextlib.ExitStack() as stack:
        ctx = stack.enter_context(root.make_context("tkcli", list(args), obj=Runtime()))
        cmd: click.Command = root
        path: list[str] = []
        while isinstance(cmd, click.Group):
            rest = [*_protected(ctx), *ctx.args]
            if not rest:
                raise click.UsageError("missing command", ctx)
            name, sub, rest = cmd.resolve_command(ctx, rest)
            if sub is None or name is None:
                raise click.UsageError(f"no such command {rest[:1]}", ctx)
            path.append(name)
            ctx = stack.enter_context(sub.make_context(name, rest, parent=ctx))
            cmd = sub
        return tuple(path), cmd, dict(ctx.params)


def _protected(ctx: click.Context) -> list[str]:
    # click 8.2 renamed protected_args (deprecated since) to _protected_args
    value = getattr(ctx, "_protected_args", None)
    if value is None:
        value = getattr(ctx, "protected_args", [])
    return list(value)


def _node_of(cmd: click.Command, params: dict[str, Any]) -> int | None:
    """The one node a line names: its first NODE/NODES argument (else ``--nodes``)."""
    ordered = [p for p in cmd.params if isinstance(p, click.Argument)] + \
        [p for p in cmd.params if isinstance(p, click.Option) and p.name == "nodes"]
    for p in ordered:
        if not isinstance(p.type, (NodeType, NodesType)) or p.name is None:
            continue
        value = params.get(p.name)
        if isinstance(value, int):
            return value
        if isinstance(value, NodeList):
            return value.ids[0] if value.ids is not None and len(value.ids) == 1 else None
    return None


# -- running ---------------------------------------------------------------------------------


def run(batch: Batch, lines: list[Parsed], source: str,
        on_line: Callable[[LineOutcome], None],
        before: Callable[[Parsed], None]) -> BatchResult:
    """Every line in order until one stops the batch; ``before(line)`` as a line starts,
    ``on_line(outcome)`` after each (skipped ones too)."""
    from tkcli.cli import interrupt

    result = BatchResult(source, lines, dry_run=batch.dry_run, keep_going=batch.keep_going)
    shared = SharedLink(batch.rt.model)
    ctrl_c = interrupt.stop_event()
    start = time.monotonic()
    try:
        for parsed in lines:
            outcome = _one(batch, shared, parsed, before)
            result.outcomes.append(outcome)
            on_line(outcome)
            code = outcome.exit_code
            if outcome.interrupted or (ctrl_c is not None and ctrl_c.is_set()):
                # a line that finished before Ctrl-C reached it keeps its result; the
                # batch stops there
                result.interrupted = True
                break
            if code is None:
                continue
            if batch.dry_run:
                continue  # every line is planned; none changes what the next one sees
            if job.stops(parsed.command, code, keep_going=batch.keep_going,
                         pinned_failed=outcome.pin_failed):
                break
    except KeyboardInterrupt:
        result.interrupted = True
    finally:
        shared.close()
        result.elapsed_s = time.monotonic() - start
    return result


def _one(batch: Batch, shared: SharedLink, parsed: Parsed,
         before: Callable[[Parsed], None]) -> LineOutcome:
    from tkcli.cli.main import run as run_line

    if batch.dry_run and parsed.command == "sim":
        return LineOutcome(parsed, None, skipped="sim commands change the virtual "
                           "actuators' state file directly: not run in a dry run")
    if batch.dry_run and parsed.stream:
        return LineOutcome(parsed, None, skipped="a stream (monitor, faults --watch): "
                                                 "not run in a dry run")
    if parsed.command == "sim":
        shared.close()  # the state file, as the next process would find it
    rt = batch.line_runtime(shared, parsed)
    args = [*batch.base_args(), *parsed.line.words]
    before(parsed)
    with _captured(batch.rt.json) as out:
        code = run_line(args, rt=rt)
    outcome = LineOutcome(parsed, code, _documents(out.getvalue()) if batch.rt.json else None,
                          pin_failed=rt.pin_failed, interrupted=rt.interrupted or code == 130)
    if code == 3:
        shared.close()  # a bus that failed is opened afresh for the next line
    # the nodes moved (set-baud all) or -b auto found their rate: the later lines use it
    moved = shared.moved() if parsed.command == "set-baud" or rt.rate_found else None
    if moved is None and rt.rate_found and shared.link is not None:
        moved = rt.rate_found
    if moved is not None:
        batch.bitrate = moved
        shared.followed(moved)
        outcome.followed = moved
    return outcome


@contextlib.contextmanager
def _captured(on: bool) -> Iterator[io.StringIO]:
    """With --json, a line's stdout (its JSON document) is collected for the line object."""
    buf = io.StringIO()
    if not on:
        yield buf
        return
    with contextlib.redirect_stdout(buf):
        yield buf


def _documents(text: str) -> Any:
    """The line's JSON output: one document, a list of them (a stream), the text itself
    when it is not JSON, or None when it printed nothing."""
    body = text.strip()
    if not body:
        return None
    try:
        return json.loads(body)
    except ValueError:
        pass
    docs = []
    for ln in body.splitlines():
        try:
            docs.append(json.loads(ln))
        except ValueError:
            return body
    return docs
