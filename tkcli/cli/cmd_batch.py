"""tkcli batch."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from tkcli.cli.complete import complete_files
from tkcli.cli.runtime import dry_run_option, json_option, runtime, yes_option


@click.command("batch", epilog="""\b
Examples:
  tkcli -i sim batch commission.tk             # one command per line, one process
  tkcli -i sim batch commission.tk --dry-run   # every line planned, nothing written
  tkcli -i sim batch - --yes < steps.tk        # from stdin: lines that ask need --yes
  tkcli -i sim batch steps.tk --keep-going --json

\b
A script (# comments, blank lines, shell quoting; a leading 'tkcli' is allowed):
  scan --expect 1-6
  set-node-id 1 11 --yes --expect-serial 24110001
  set-impedance 11 --profile stiff --save
  set-baud all 500k --yes         # the lines after it follow the nodes to 500k
  -b 500k scan                    # a line's own bus options win for that line
  sim inject 12 over-current      # sim lines see the state file as it is now

\b
Every line is parsed first (a typo stops the batch before anything is sent), then
run in order on one open bus, with the batch's bus options before the line's own.
Confirmations are those of the single commands: on a terminal they ask; --yes here
confirms every line; a script on stdin cannot answer, so lines that ask need --yes.
The batch stops at the first failing line and exits with its code; with --keep-going
it runs on (never past a failed set-node-id or set-baud, nor a --expect-serial that
does not hold) and exits 0 when every line did, else with the lines' code when all
that failed failed alike and no line succeeded, 8 or 9 when faults or mismatches are
the only failures, else 7. Ctrl-C ends the line in flight as that command would and
exits 130. --dry-run plans every line against the bus as it is now (sim lines and
streams are not run): a line does not see what earlier lines would change.""")
@click.argument("script", metavar="FILE|-", shell_complete=complete_files)
@click.option("--keep-going", is_flag=True,
              help="Run the lines after a failed one (not after a failed node-ID or "
                   "bitrate change, nor a pin that did not hold).")
@dry_run_option
@yes_option
@json_option
def batch(script: str, keep_going: bool, dry_run: bool, yes: bool) -> None:
    """Run a script of tkcli commands, one per line, in one process on one open bus.

    Each line is a tkcli command line without the word tkcli, run exactly as the
    command alone would run (same checks, confirmations, safety rules, exit code),
    without the start-up of a new process per line. With --json: one JSON object per
    line (schema tkcli.batch/1: line, command, exit_code, result = the line's own
    document), then a summary object. A line may pin the node it means with
    --expect-serial S. After a `set-baud all` line the batch follows the nodes to
    their new bitrate and says so.
    """
    from tkcli.cli import batch as runner
    from tkcli.ops import batch as job
    from tkcli.render import batch as render

    rt = runtime()
    source = "stdin" if script == "-" else script
    text = job.read_stream(sys.stdin.buffer, source) if script == "-" \
        else job.read_script(Path(script))
    lines = job.parse_script(text, source)
    plan = runner.Batch(rt, yes=yes, dry_run=dry_run, keep_going=keep_going,
                        from_stdin=script == "-", bitrate=rt.bitrate)
    parsed = runner.parse_lines(plan, lines, source)

    def emitted() -> None:
        rt.emitted = True  # an error after this goes to stderr only

    report = render.Report(rt.out(), as_json=rt.json, dry_run=dry_run, emitted=emitted)
    result = runner.run(plan, parsed, source, report.after, report.before)
    report.end(result)
    error = result.failure()
    if error is not None:
        raise error
    rt.out().note(result.summary())
