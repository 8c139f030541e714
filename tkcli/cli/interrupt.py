"""Ctrl-C for the tkcli process (DESIGN §7), installed as the entry point's first act.

Standard library only, so it is in place before click, python-can or canopen load.

- Starting (until :func:`begin`): nothing has touched the bus or the sim state file, so
  Ctrl-C ends the process at once: one line on stderr (with ``--json`` also the error
  document on stdout) and exit 130, whatever import was running: no traceback, ever.
- Running (from :func:`begin`, called just before a command opens the bus or the state
  file): Ctrl-C only sets :data:`STOP`, the stop event of every job of this process. The
  SDO engine finishes the transfer in flight, the job stops at its next safe point and
  returns its Result, the command reports per node what was done and exits 130; a job that
  had already finished reports its result and exits as it would have. KeyboardInterrupt
  is never raised into a transfer, a wait, a rollback or the writing of a file; only a
  confirmation prompt (:func:`prompting`) still takes Ctrl-C as "no".

A process started with SIGINT ignored (a background job of a non-interactive shell) keeps
it ignored.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from types import FrameType, TracebackType

STOP = threading.Event()
STARTUP_MESSAGE = "interrupted before anything was sent; nothing was changed"
_state = {"installed": False, "running": False, "prompting": False}


def install() -> None:
    """Take over SIGINT (main thread only; idempotent)."""
    if _state["installed"] or threading.current_thread() is not threading.main_thread():
        return
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        return
    signal.signal(signal.SIGINT, _handler)
    # a Ctrl-C held back while the interpreter started (a parent that blocked SIGINT
    # around the spawn) is taken now, by this handler
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    _state["installed"] = True


def installed() -> bool:
    return _state["installed"]


def begin() -> None:
    """From now on the command may change something: Ctrl-C stops it at a safe point."""
    _state["running"] = True


def finished() -> None:
    """The command is over and has reported: a Ctrl-C from now on changes nothing (the
    interpreter's own shutdown would otherwise die of it, with -2 and no message)."""
    if _state["installed"]:
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def stop_event() -> threading.Event | None:
    """The event Ctrl-C sets, for the jobs of this process (None when not installed)."""
    return STOP if _state["installed"] else None


class prompting:
    """While a question waits for an answer, Ctrl-C is KeyboardInterrupt (the answer no)."""

    def __enter__(self) -> None:
        self._old = _state["prompting"]
        _state["prompting"] = True

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        _state["prompting"] = self._old


def _handler(signum: int, frame: FrameType | None) -> None:
    if not _state["running"]:
        _exit_now()
    if _state["prompting"]:
        raise KeyboardInterrupt
    STOP.set()


def _exit_now() -> None:
    """Nothing was sent: leave at once, without unwinding whatever was being imported."""
    try:
        os.write(2, f"error: {STARTUP_MESSAGE}\n".encode())
        if "--json" in sys.argv[1:]:
            import json

            doc = {"schema": "tkcli.error/1",
                   "error": {"type": "interrupted", "message": STARTUP_MESSAGE, "hint": None,
                             "node": None, "exit_code": 130}}
            os.write(1, (json.dumps(doc, indent=2) + "\n").encode())
    except OSError:
        pass
    os._exit(130)
