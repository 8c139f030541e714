"""Progress of a running job on a terminal (DESIGN §6): rich, on stderr, transient.

A job that ends within DELAY shows nothing; a longer one shows a spinner, what it is doing
(the job's progress events), how many nodes are done and the time so far. The display
is erased before the result is printed, so each node's outcome is printed once (by the
result), never twice. It appears only on a terminal, never with --json or NO_COLOR:
:attr:`tkcli.cli.runtime.Runtime.progress_visible` decides.
"""

from __future__ import annotations

import threading
from typing import Any

import click

DELAY = 0.5  # s: shorter work needs no progress


class ProgressDisplay:
    """The display of one job; ``start`` arms it, ``stop`` erases it (thread-safe)."""

    def __init__(self, title: str, delay: float = DELAY) -> None:
        self._title = title
        self._text = ""
        self._done = 0
        self._delay = delay
        self._lock = threading.Lock()
        self._timer: threading.Timer | None = None
        self._progress: Any = None
        self._task: Any = None
        self._stopped = False

    def start(self) -> None:
        timer = threading.Timer(self._delay, self._show)
        timer.daemon = True
        self._timer = timer
        timer.start()

    def _show(self) -> None:
        from rich.console import Console
        from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

        with self._lock:
            if self._stopped:
                return
            progress = Progress(SpinnerColumn(), TextColumn("{task.description}"),
                                TextColumn("{task.fields[done]}"), TimeElapsedColumn(),
                                console=Console(stderr=True), transient=True,
                                redirect_stdout=False, redirect_stderr=False)
            self._task = progress.add_task(self._description(), total=None,
                                           done=self._done_text())
            progress.start()
            self._progress = progress

    def _description(self) -> str:
        return f"{self._title}: {self._text}" if self._text else self._title

    def _done_text(self) -> str:
        return f"{self._done} node(s) done" if self._done else ""

    def _refresh(self) -> None:
        if self._progress is not None:
            self._progress.update(self._task, description=self._description(),
                                  done=self._done_text())

    def title(self, text: str) -> None:
        with self._lock:
            self._title = text
            self._refresh()

    def step(self, text: str) -> None:
        """What the job is doing now (a progress event)."""
        with self._lock:
            self._text = text
            self._refresh()

    def node_done(self) -> None:
        with self._lock:
            self._done += 1
            self._refresh()

    def note(self, text: str) -> None:
        """A line on stderr (a warning, a backup) above the display, which stays."""
        with self._lock:
            if self._progress is not None:
                self._progress.console.print(text, markup=False, highlight=False,
                                             soft_wrap=True)
                return
        click.echo(text, err=True)

    def stop(self) -> None:
        with self._lock:
            self._stopped = True
            if self._timer is not None:
                self._timer.cancel()
            progress, self._progress = self._progress, None
        if progress is not None:
            progress.stop()
