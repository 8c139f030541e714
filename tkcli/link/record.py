"""``--record FILE``: every frame an invocation sent and received, through python-can's
writers, in the format of the file's extension (DESIGN §4).

A :class:`Recording` is a Link observer. Sent frames are observed just before they go to
the adapter, received ones as they arrive, so the file's order is the order of cause and
effect (a request before its answer). Timestamps are the host's clock: a received frame
keeps the adapter's timestamp when it is on the same clock (socketcan, virtual, remote),
else it gets its arrival time. The file is written next to its target and moved into
place when the recording closes (also after an error or Ctrl-C), so a reader never sees
half a file; a symlink is followed to its target and an existing file keeps its mode.
"""

from __future__ import annotations

import contextlib
import os
import re
import stat
import tempfile
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tkcli.errors import UsageError

if TYPE_CHECKING:
    from tkcli.link.link import Frame

FORMATS = (".log", ".asc", ".blf", ".trc", ".csv")
_SAME_CLOCK = 60.0  # s: an adapter timestamp this close to the host clock is on it
_CHANNEL = re.compile(r"[A-Za-z0-9_.-]{1,32}")


def check_target(path: Path) -> Path:
    """The file to record into: a known extension, and nothing there but a regular file
    (followed through a symlink). Checked before the bus is opened."""
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise UsageError(f"--record {path}: unknown format {suffix or '(no extension)'!r}; "
                         f"allowed: {', '.join(FORMATS)}")
    target = path.resolve() if path.is_symlink() else path
    if target.exists() and not target.is_file():
        raise UsageError(f"--record {path}: {target} exists and is not a regular file")
    parent = target.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"--record {path}: cannot write into {parent}")
    return target


class Recording:
    """An open recording; use :meth:`observe` as a Link observer, then :meth:`close`."""

    def __init__(self, path: Path) -> None:
        self.target = check_target(path)
        self.path = path
        self.frames = 0
        self._lock = threading.Lock()
        self._channel: str | None = None
        self._writer: Any = None
        self._tmp: str | None = None
        self._closed = False
        self.bus_opened = False  # no bus opened: nothing is put in place at close

    def start(self, channel: str | None) -> None:
        """Open the file (just before the first bus the invocation opens; a bus that
        then fails to open leaves the target as it was, see :attr:`bus_opened`)."""
        if self._writer is not None or self._closed:
            return
        from can.io.logger import MESSAGE_WRITERS

        self.target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.target.name}.", suffix=self.target.suffix,
                                   dir=self.target.parent)
        os.close(fd)
        self._tmp = tmp
        self._channel = channel if channel and _CHANNEL.fullmatch(channel) else None
        writer_class = MESSAGE_WRITERS[self.target.suffix.lower()]
        kwargs: dict[str, Any] = {}
        if self.target.suffix.lower() == ".log":
            kwargs["channel"] = self._channel or "can0"
        self._writer = writer_class(tmp, **kwargs)

    def observe(self, direction: str, frame: Frame) -> None:
        now = time.time()
        ts = frame.timestamp if direction == "rx" and \
            abs(frame.timestamp - now) < _SAME_CLOCK else now
        msg = message(direction, frame, ts, self._channel)
        with self._lock:
            if self._writer is None:
                return
            self._writer.on_message_received(msg)
            self.frames += 1

    def close(self) -> None:
        """Finish the file and move it into place (once; also on error and Ctrl-C)."""
        with self._lock:
            writer, self._writer = self._writer, None
            self._closed = True
        if writer is None or self._tmp is None:
            return
        try:
            writer.stop()
            if not self.bus_opened:
                os.unlink(self._tmp)
                return
            mode = stat.S_IMODE(self.target.stat().st_mode) if self.target.exists() else \
                0o666 & ~_umask()
            os.chmod(self._tmp, mode)
            os.replace(self._tmp, self.target)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(self._tmp)
            raise


def message(direction: str, frame: Frame, timestamp: float, channel: str | None = None) \
        -> Any:
    """The python-can Message of a frame a Link observer saw (an error frame as one, a
    remote frame as one, not as data frames)."""
    import can

    if frame.error:
        return can.Message(timestamp=timestamp, is_error_frame=True, is_rx=True,
                           channel=channel)
    return can.Message(timestamp=timestamp, arbitration_id=frame.cob_id,
                       is_extended_id=frame.extended, is_remote_frame=frame.remote,
                       data=frame.data, is_rx=direction != "tx", channel=channel)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
