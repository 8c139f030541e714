"""What the streaming commands (faults --watch, monitor) share: Ctrl-C as their normal end.

A stream runs until its duration or Ctrl-C. Ctrl-C sets the job's stop event (the SDO
engine finishes the transfer in flight), the job returns its Result, and the command
ends as that Result says, like one that ran out its duration.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from typing import Any

from tkcli.cli.runtime import HasFailure, Runtime


@contextlib.contextmanager
def ctrl_c_stops(stop: threading.Event) -> Iterator[None]:
    """While the block runs, Ctrl-C sets ``stop`` instead of raising KeyboardInterrupt."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        stop.set()

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def emit_line(rt: Runtime, doc: dict[str, Any]) -> None:
    """One object of a JSON stream: one compact line, flushed at once."""
    from tkcli.render.output import dump_json

    dump_json(doc, compact=True)
    rt.emitted = True


def finish(rt: Runtime, result: HasFailure, summary: str) -> None:
    """The summary on stderr; the Result's failure (if any) becomes the exit code.

    A stream ended by Ctrl-C ends normally, and says so to whoever runs it (a batch stops
    after it)."""
    rt.interrupted = rt.interrupted or bool(getattr(result, "interrupted", False))
    rt.out().note(summary)
    error = result.failure()
    if error is not None:
        raise error
