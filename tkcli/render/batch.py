"""batch: one JSON object per line (schema tkcli.batch/1), a summary; the human headers."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from tkcli.device.model import format_bitrate
from tkcli.ops.batch import BatchResult, LineOutcome, Parsed
from tkcli.render.common import schema
from tkcli.render.output import Out, dump_json

DRY_RUN_NOTE = ("dry run: each line is planned against the bus as it is now; a line does "
                "not see what the lines before it would change (node IDs, bitrates, "
                "values), so its plan can differ when the batch runs")


def line_document(o: LineOutcome, dry_run: bool) -> dict[str, Any]:
    d: dict[str, Any] = {"schema": schema("batch"), "line": o.parsed.line.number,
                         "command": o.parsed.line.text, "exit_code": o.exit_code,
                         "result": o.result}
    if dry_run:
        d["dry_run"] = True
    if o.skipped is not None:
        d["skipped"] = o.skipped
    if o.followed is not None:
        d["followed_bitrate"] = o.followed
    if o.parsed.line.serial is not None:
        d["expect_serial"] = o.parsed.line.serial
    return d


def summary_document(result: BatchResult) -> dict[str, Any]:
    ran = [o for o in result.outcomes if o.exit_code is not None]
    summary: dict[str, Any] = {
        "source": result.source, "lines": len(result.lines), "run": len(ran),
        "ok": sum(1 for o in ran if o.exit_code == 0),
        "failed": [o.parsed.line.number for o in ran if o.exit_code != 0],
        "skipped": [o.parsed.line.number for o in result.outcomes if o.exit_code is None],
        "not_run": [p.line.number for p in result.not_run],
        "interrupted": result.interrupted, "dry_run": result.dry_run,
        "keep_going": result.keep_going, "exit_code": result.exit_code,
        "elapsed_s": round(result.elapsed_s, 3)}
    if result.dry_run:
        summary["note"] = DRY_RUN_NOTE
    return {"schema": schema("batch"), "summary": summary}


def header(line: Parsed) -> str:
    """The line a human sees before each command's own output."""
    return f"== line {line.line.number}: {line.line.text}"


def follow_text(o: LineOutcome) -> str:
    rate = format_bitrate(o.followed)
    return (f"batch: the nodes run at {rate}bit/s after line {o.parsed.line.number}; "
            f"the lines after it use -b {rate} (unless they give -b)")


class Report:
    """What a batch prints as it runs: with --json one object per line and the summary;
    else a head line before each line's own output (the note first in a dry run). The
    bitrate the batch follows goes to stderr either way."""

    def __init__(self, out: Out, *, as_json: bool, dry_run: bool,
                 emitted: Callable[[], None]) -> None:
        self.out, self.as_json, self.dry_run, self._emitted = out, as_json, dry_run, emitted
        if dry_run and not as_json:
            out.line(DRY_RUN_NOTE)

    def before(self, line: Parsed) -> None:
        if not self.as_json:
            self.out.line(header(line))

    def after(self, o: LineOutcome) -> None:
        if self.as_json:
            dump_json(line_document(o, self.dry_run), compact=True)
            self._emitted()
        elif o.skipped is not None:
            self.out.line(header(o.parsed))
            self.out.line(f"not run: {o.skipped}")
        if o.followed is not None:
            self.out.note(follow_text(o))

    def end(self, result: BatchResult) -> None:
        if self.as_json:
            dump_json(summary_document(result), compact=True)
            self._emitted()
