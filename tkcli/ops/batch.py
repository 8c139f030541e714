"""batch (DESIGN §16): a script of tkcli command lines, and what a batch of them decides.

The script: one tkcli command per line, the same words as on a shell's command line
without the leading ``tkcli`` (which is allowed too), quoted as in a POSIX shell, ``#``
comments, blank lines. A line may pin the node it means with ``--expect-serial S``
anywhere among its words: the batch checks that serial before the line runs.

Running the lines is the CLI's business (each line goes through the same click tree as
a single command, and the same jobs); what is here needs no CLI: reading and splitting
the script, the serial pin, and the exit code of the whole batch (DESIGN §6).
"""

from __future__ import annotations

import shlex
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from tkcli.errors import (
    BusError,
    DeviceRefused,
    FaultActive,
    Interrupted,
    Mismatch,
    NoResponse,
    PartialFailure,
    TkError,
    UsageError,
    VerifyError,
)
from tkcli.link import Link

MAX_BYTES = 4 * 1024 * 1024  # like a profile: a script is far smaller
PIN = "--expect-serial"
# a failure of these lines stops the batch even with --keep-going: the lines after them
# were written for nodes at their new ID or bitrate (DESIGN §16)
NEVER_PAST = frozenset({"set-node-id", "set-baud"})


@dataclass(frozen=True)
class ScriptLine:
    """One command of a script."""

    number: int  # its line in the file, from 1
    text: str  # as written (shell-quoted), without a leading tkcli and a trailing comment
    words: tuple[str, ...]  # the command's words (no leading tkcli, no --expect-serial)
    serial: int | None = None  # --expect-serial: the node the line means has this serial


@dataclass(frozen=True)
class Parsed:
    """A line as the click tree understood it."""

    line: ScriptLine
    path: tuple[str, ...]  # ("set",), ("sim", "inject")
    node: int | None  # the one node it names (where --expect-serial is checked)
    stream: bool  # monitor, faults --watch: output until a duration or Ctrl-C

    @property
    def command(self) -> str:
        return self.path[0]


@dataclass
class LineOutcome:
    parsed: Parsed
    exit_code: int | None  # None: not run (a dry run skips it)
    result: Any = None  # with --json: the line's document(s)
    skipped: str | None = None
    followed: int | None = None  # the batch follows the nodes to this bitrate after it
    pin_failed: bool = False  # its --expect-serial did not hold: nothing of it ran
    interrupted: bool = False  # Ctrl-C ended it (a stream ends normally on it, exit 0)


@dataclass
class BatchResult:
    source: str
    lines: list[Parsed]
    outcomes: list[LineOutcome] = field(default_factory=list)
    interrupted: bool = False
    dry_run: bool = False
    keep_going: bool = False
    elapsed_s: float = 0.0

    @property
    def not_run(self) -> list[Parsed]:
        done = {o.parsed.line.number for o in self.outcomes}
        return [p for p in self.lines if p.line.number not in done]

    @property
    def exit_code(self) -> int:
        """Without --keep-going the batch stops at its first failing line and exits with
        that line's code; else the lines' codes summed up (DESIGN §6)."""
        codes = [o.exit_code for o in self.outcomes if o.exit_code is not None]
        if not (self.keep_going or self.dry_run or self.interrupted):
            return next((c for c in codes if c != 0), 0)
        return exit_code(codes, interrupted=self.interrupted)

    def failure(self) -> TkError | None:
        code = self.exit_code
        if code == 0:
            return None
        hint = None
        if self.not_run and not (self.keep_going or self.dry_run or self.interrupted):
            hint = ("--keep-going runs the lines after a failed one (never past a failed "
                    "node-ID or bitrate change)")
        return error_for(code, self.summary(), hint)

    def summary(self) -> str:
        """One line: what ran, what failed, what was not run."""
        ran = [o for o in self.outcomes if o.exit_code is not None]
        failed = [o for o in ran if o.exit_code != 0]
        not_run = [p.line.number for p in self.not_run]
        what = "dry run of " if self.dry_run else ""
        parts = [f"{len(ran) - len(failed)} ok"]
        if failed:
            parts.append("failed: " + ", ".join(
                f"line {o.parsed.line.number} (exit {o.exit_code})" for o in failed))
        skipped = [o.parsed.line.number for o in self.outcomes if o.exit_code is None]
        if skipped:
            parts.append(f"not run in a dry run: line(s) {_numbers(skipped)}")
        if self.interrupted:
            last = self.outcomes[-1].parsed.line.number if self.outcomes else None
            parts.append("interrupted" + (f" during line {last}" if last else ""))
        elif failed and not_run:
            parts.append(f"stopped after line {failed[-1].parsed.line.number}")
        if not_run:
            parts.append(f"not run: line(s) {_numbers(not_run)}")
        return (f"batch: {what}{len(self.lines)} line(s) of {self.source}: "
                f"{'; '.join(parts)} ({self.elapsed_s:.1f} s)")


def _numbers(numbers: list[int]) -> str:
    """``3-7, 9``: line numbers, runs of them joined."""
    runs: list[list[int]] = []
    for n in numbers:
        if runs and n == runs[-1][-1] + 1:
            runs[-1].append(n)
        else:
            runs.append([n])
    return ", ".join(f"{r[0]}-{r[-1]}" if len(r) > 2 else ", ".join(map(str, r))
                     for r in runs)


def read_script(path: Path) -> str:
    """The text of a script file: a regular UTF-8 file of at most MAX_BYTES (a FIFO or a
    device is refused; those come through ``-``, stdin)."""
    from tkcli.files import read_text

    try:
        return read_text(path, limit=MAX_BYTES)
    except UsageError as exc:
        raise UsageError(exc.message, hint="give a text file with one tkcli command per "
                                           "line, or - for stdin") from None


def read_stream(stream: BinaryIO, source: str) -> str:
    """The text of a script that comes on a stream (stdin), of at most MAX_BYTES."""
    data = stream.read(MAX_BYTES + 1)
    if len(data) > MAX_BYTES:
        raise UsageError(f"the script on {source} is larger than "
                         f"{MAX_BYTES // (1024 * 1024)} MiB")
    return decode(data, source)


def decode(data: bytes, source: str) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UsageError(f"{source}: not UTF-8 text ({exc.reason} at byte {exc.start})") \
            from None


def parse_script(text: str, source: str) -> list[ScriptLine]:
    """Every command of ``text``; UsageError naming the line of a malformed one."""
    out: list[ScriptLine] = []
    for number, raw in enumerate(text.splitlines(), 1):
        try:
            words = shlex.split(raw, comments=True)
        except ValueError as exc:  # an unclosed quote
            raise UsageError(f"{source}, line {number}: {exc}: {raw.strip()}") from None
        if not words:
            continue
        if words[0] == "tkcli":
            words = words[1:]
        shown = " ".join(shlex.quote(w) for w in words)
        words, serial = _pin(words, f"{source}, line {number}")
        if not words:
            raise UsageError(f"{source}, line {number}: no command: {raw.strip()}")
        out.append(ScriptLine(number, shown, tuple(words), serial))
    return out


def _pin(words: list[str], where: str) -> tuple[list[str], int | None]:
    """The words without ``--expect-serial S`` (or ``--expect-serial=S``), and S."""
    rest: list[str] = []
    serial: int | None = None
    i = 0
    while i < len(words):
        w = words[i]
        if w == "--":
            rest += words[i:]
            break
        if w == PIN or w.startswith(PIN + "="):
            if w == PIN:
                if i + 1 >= len(words):
                    raise UsageError(f"{where}: {PIN} needs a serial number")
                value, i = words[i + 1], i + 2
            else:
                value, i = w.partition("=")[2], i + 1
            if serial is not None:
                raise UsageError(f"{where}: {PIN} is given twice")
            serial = parse_serial(value, where)
            continue
        rest.append(w)
        i += 1
    return rest, serial


def parse_serial(text: str, where: str) -> int:
    try:
        value = int(text.strip(), 0)
    except ValueError:
        raise UsageError(f"{where}: {PIN} {text!r} is not a serial number (e.g. 24110079 "
                         "or 0x016FE0FF)") from None
    if not 0 <= value <= 0xFFFFFFFF:
        raise UsageError(f"{where}: {PIN} {text} does not fit 0x1018:4 (32 bits)")
    return value


def check_serial(link: Link, node: int, serial: int) -> None:
    """The node ``node`` answers with serial ``serial`` (0x1018:4), one device alone;
    else the error that stops the batch: Mismatch (exit 9), SharedId, NoResponse."""
    from tkcli.ops import identity

    ident = identity.identify(link, [node])[node]
    action = f"the line pins node {node} to serial {serial}; nothing of it was run"
    if ident.shared:
        raise identity.shared_error(ident, action)
    if ident.serial is None:
        err = ident.error or UsageError(f"node {node} did not give its serial")
        raise type(err)(f"{err.message}; {action}", hint=err.hint, node=node, **err.details)
    if ident.serial != serial:
        raise Mismatch(f"node {node} has serial {ident.serial}, not {serial}: {action}",
                       node=node, serial=ident.serial, expected_serial=serial,
                       hint="a node ID changed since the script was written, or another "
                            "actuator is connected; `tkcli scan` shows which serial is "
                            "where")


def exit_code(codes: Sequence[int], *, interrupted: bool = False) -> int:
    """The exit code of the lines that ran (DESIGN §6): 130 when interrupted; the lines'
    code when they all failed alike; 8 or 9 when those are the only failures (9 before 8);
    7 when some lines succeeded and others failed; 0 when all succeeded."""
    failed = [c for c in codes if c != 0]
    if interrupted or 130 in failed:
        return 130
    if not failed:
        return 0
    if len(failed) == len(codes) and len(set(failed)) == 1:
        return failed[0]
    if set(failed) <= {8, 9}:
        return max(failed)
    return 7


def stops(command: str, code: int, *, keep_going: bool, pinned_failed: bool) -> bool:
    """Whether the batch ends after a line of ``command`` that exited ``code``."""
    if code == 0:
        return False
    if code == 130 or pinned_failed or not keep_going:
        return True
    return command in NEVER_PAST


def error_for(code: int, text: str, hint: str | None = None) -> TkError:
    """The batch's own error with the exit code of its lines (the lines' errors were
    reported as they ran; this one sums them up)."""
    classes: dict[int, type[TkError]] = {
        2: UsageError, 3: BusError, 4: NoResponse, 5: DeviceRefused, 6: VerifyError,
        7: PartialFailure, 8: FaultActive, 9: Mismatch, 130: Interrupted}
    return classes.get(code, TkError)(text, hint=hint)
