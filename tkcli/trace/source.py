"""Where trace frames come from: a log file, or the bus live (listen-only).

A frame here is a plain tuple ``(timestamp, cob_id, data, flags)`` (the hot path of a
million-frame log cannot afford an object per frame). candump ``.log`` files, the format
of `candump -L` and python-can's own writer, are parsed here (python-can's reader alone
is about as fast as the whole decoder must be, DESIGN §11); every other format python-can
reads (``.asc``, ``.blf``, ``.trc``, ``.csv``, ``.db``, ``.mf4``, gzip-compressed ones)
goes through python-can's readers. Files are streamed: memory does not grow with them.
"""

from __future__ import annotations

import gzip
import os
import queue
import stat
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import IO, TYPE_CHECKING, NamedTuple

from tkcli.errors import UsageError

if TYPE_CHECKING:
    from tkcli.link import Link
    from tkcli.link.link import Frame

# flags of a frame
REMOTE, ERROR, EXTENDED, FD = 1, 2, 4, 8
RawFrame = tuple[float, int, bytes, int]

# SocketCAN's error-frame flag in a candump identifier (can-utils, python-can canutils.py)
_CAN_ERR_FLAG = 0x20000000
_CAN_EFF_FLAG = 0x80000000

# suffix -> the name shown to the user; every other suffix python-can reads is accepted too
FORMATS = {".log": "candump", ".asc": "Vector ASC", ".blf": "Vector BLF",
           ".trc": "PEAK TRC", ".csv": "python-can CSV"}
LIVE_QUEUE = 200_000  # frames waiting for the decoder before the live trace drops some


class FileInfo(NamedTuple):
    path: Path
    suffix: str  # ".log", ".asc", ... (without a ".gz")
    compressed: bool

    @property
    def format(self) -> str:
        return FORMATS.get(self.suffix, self.suffix.lstrip(".") or "unknown")


def check_file(path: Path) -> FileInfo:
    """A log trace can read: a regular file whose suffix python-can has a reader for."""
    suffixes = [s.lower() for s in path.suffixes]
    compressed = bool(suffixes) and suffixes[-1] == ".gz"
    suffix = (suffixes[-2] if len(suffixes) >= 2 else "") if compressed else \
        (suffixes[-1] if suffixes else "")
    readable = _readers()
    if suffix not in readable:
        allowed = ", ".join(sorted(readable))
        raise UsageError(f"{path}: cannot tell the log format from the name "
                         f"{path.name!r}; allowed suffixes: {allowed} (optionally .gz)")
    try:
        st = os.stat(path)
    except OSError as exc:
        raise UsageError(f"cannot read {path}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise UsageError(f"{path} is not a regular file (a FIFO, device or directory "
                         "cannot be traced; copy it to a file first)")
    return FileInfo(path, suffix, compressed)


def _readers() -> set[str]:
    from can.io.player import MESSAGE_READERS

    return set(MESSAGE_READERS)


def read_file(info: FileInfo) -> Iterator[RawFrame]:
    """The frames of a log, in file order."""
    if info.suffix == ".log":
        opener = gzip.open if info.compressed else open
        with opener(info.path, "rt", encoding="ascii", errors="replace") as fh:
            yield from parse_candump(fh, str(info.path))
        return
    yield from _python_can(info)


def parse_candump(lines: IO[str], name: str) -> Iterator[RawFrame]:
    """``(1718000000.123456) can0 603#4018100100000000 [R|T]`` per line (candump -L)."""
    fromhex = bytes.fromhex
    lineno = 0
    for line in lines:
        lineno += 1
        parts = line.split()
        if not parts:
            continue
        try:
            stamp = parts[0]
            ident, sep, payload = parts[2].partition("#")
            if len(ident) == 3 and sep and stamp[0] == "(" and stamp[-1] == ")" and \
                    (not payload or payload[0] not in "Rr#"):
                # the common case: an 11-bit data frame
                yield float(stamp[1:-1]), int(ident, 16), fromhex(payload), 0
                continue
            frame = _unusual(stamp, ident, sep, payload)
        except (ValueError, IndexError):
            frame = None
        if frame is None:
            raise UsageError(f"{name} line {lineno}: not a candump -L frame: "
                             f"{line.strip()[:80]!r}")
        yield frame


def _unusual(stamp: str, ident: str, sep: str, payload: str) -> RawFrame | None:
    """Error, remote, extended and CAN FD frames; None when the line is no frame."""
    if not sep or stamp[0] != "(" or stamp[-1] != ")" or not ident:
        return None
    ts = float(stamp[1:-1])
    cob = int(ident, 16)
    flags = 0
    if len(ident) > 3:
        if cob & _CAN_ERR_FLAG and not cob & _CAN_EFF_FLAG and len(ident) == 8:
            return ts, 0, b"", ERROR
        flags = EXTENDED
        cob &= 0x1FFFFFFF
    if payload[:1] in ("R", "r"):
        return ts, cob, b"", flags | REMOTE
    if payload[:1] == "#":  # CAN FD: one flags nibble, then the data
        flags |= FD
        payload = payload[2:]
    return ts, cob, bytes.fromhex(payload), flags


# an expedited 4-byte upload answer of 0x1018 sub 1 (vendor), 2 (product) or 4 (serial)
_IDENTITY_MARK = "#4318100"
_IDENTITY_SUBS = (1, 2, 4)
_CHUNK = 1 << 20


def identities(info: FileInfo) -> list[tuple[int, int, bytes]]:
    """The first identity answers (vendor, product, serial) of each node in the file, in
    file order: ``(node, sub, data)``. A file is read twice so that a node's frames before
    its identity answer (an EMCY at power-up, a read the log caught first) are decoded
    with the dictionary its identity names. Bounded: one answer per node and sub."""
    first: dict[tuple[int, int], tuple[int, bytes]] = {}
    for position, (node, sub, data) in enumerate(_identity_answers(info)):
        first.setdefault((node, sub), (position, data))
    return [(node, sub, data) for (node, sub), (_, data) in
            sorted(first.items(), key=lambda kv: kv[1][0])]


def _identity_answers(info: FileInfo) -> Iterator[tuple[int, int, bytes]]:
    if info.suffix != ".log":
        for _, cob, data, flags in _python_can(info):
            if not flags and 0x581 <= cob <= 0x5FF and len(data) == 8 and \
                    data[:3] == b"\x43\x18\x10" and data[3] in _IDENTITY_SUBS:
                yield cob - 0x580, data[3], bytes(data[4:8])
        return
    # candump: find the answers by their text (C speed), parse only those lines
    opener = gzip.open if info.compressed else open
    with opener(info.path, "rt", encoding="ascii", errors="replace") as fh:
        carry = ""
        while True:
            block = fh.read(_CHUNK)
            if not block:
                break
            text = carry + block
            cut = text.rfind("\n") + 1
            text, carry = text[:cut], text[cut:]
            yield from _marked(text)
        yield from _marked(carry)


def _marked(text: str) -> Iterator[tuple[int, int, bytes]]:
    at = text.find(_IDENTITY_MARK)
    while at >= 0:
        start = text.rfind("\n", 0, at) + 1
        end = text.find("\n", at)
        end = len(text) if end < 0 else end
        parts = text[start:end].split()
        try:
            ident, _, payload = parts[2].partition("#")
            cob = int(ident, 16)
            data = bytes.fromhex(payload)
        except (ValueError, IndexError):
            data, cob = b"", 0
        if len(ident) == 3 and 0x581 <= cob <= 0x5FF and len(data) == 8 and \
                data[3] in _IDENTITY_SUBS:
            yield cob - 0x580, data[3], data[4:8]
        at = text.find(_IDENTITY_MARK, end)


def _python_can(info: FileInfo) -> Iterator[RawFrame]:
    import can

    try:
        reader = can.LogReader(str(info.path))
    except Exception as exc:  # python-can's readers raise many types on a bad header
        raise UsageError(f"{info.path}: not a readable {info.format} file: {exc}") from None
    count = 0
    try:
        with reader:
            for msg in reader:
                count += 1
                flags = 0
                if msg.is_error_frame:
                    yield float(msg.timestamp or 0.0), 0, b"", ERROR
                    continue
                if msg.is_extended_id:
                    flags |= EXTENDED
                if msg.is_fd:
                    flags |= FD
                if msg.is_remote_frame:
                    yield float(msg.timestamp or 0.0), msg.arbitration_id, b"", \
                        flags | REMOTE
                    continue
                yield float(msg.timestamp or 0.0), msg.arbitration_id, bytes(msg.data), flags
    except UsageError:
        raise
    except Exception as exc:  # a truncated BLF, a garbled ASC line...
        raise UsageError(f"{info.path}: not a readable {info.format} file after "
                         f"{count} frame(s): {exc}") from None


class LiveFrames:
    """Every frame the Link receives, queued for the decoder (bounded: if the decoder
    falls behind, frames are dropped and counted, never buffered without limit)."""

    def __init__(self, link: Link, capacity: int = LIVE_QUEUE) -> None:
        self._link = link
        self._queue: queue.Queue[RawFrame] = queue.Queue(maxsize=capacity)
        self.dropped = 0
        self._lock = threading.Lock()

    def attach(self) -> LiveFrames:
        """Start queueing the link's frames (once); the ``with`` block detaches."""
        if self._observe not in self._link.observers:
            self._link.observers.append(self._observe)
        return self

    def __enter__(self) -> LiveFrames:
        return self.attach()

    def __exit__(self, *exc: object) -> None:
        if self._observe in self._link.observers:
            self._link.observers.remove(self._observe)

    def _observe(self, direction: str, frame: Frame) -> None:
        flags = (REMOTE if frame.remote else 0) | (ERROR if frame.error else 0) | \
            (EXTENDED if frame.extended else 0)
        try:
            self._queue.put_nowait((frame.timestamp, frame.cob_id, frame.data, flags))
        except queue.Full:
            with self._lock:
                self.dropped += 1

    def get(self, timeout: float, drain: bool = False) -> list[RawFrame]:
        """The frames waiting (up to ``timeout`` s for the first one; ``drain``: all of
        them, else at most a few thousand)."""
        try:
            first = (self._queue.get(timeout=timeout) if timeout > 0 else
                     self._queue.get_nowait())
        except queue.Empty:
            return []
        out = [first]
        while drain or len(out) < 4096:
            try:
                out.append(self._queue.get_nowait())
            except queue.Empty:
                break
        return out
