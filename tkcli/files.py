"""The files tkcli reads and writes (DESIGN §7), each through one function.

Reading: only a regular file, up to a size cap, opened without blocking (a FIFO or a
device never hangs the command), decoded as UTF-8; anything else is a UsageError (exit 2)
that names the file. Writing: atomically (a reader sees the old or the new file, never
half; a crash or SIGKILL leaves the old one), into the target's own directory, through a
symlink to its target, keeping an existing file's mode (a new file gets the umask's), and
never replacing what is not a regular file or what is marked read-only.
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
import tempfile
from pathlib import Path

from tkcli.errors import UsageError

MIB = 1024 * 1024
TEXT_LIMIT = 4 * MIB  # profiles, bus files, EDS files, model files (DESIGN §7)


class NotRegularFile(OSError):
    """The target exists and is not a regular file: tkcli does not replace it."""


class ReadOnlyFile(OSError):
    """The target is marked read-only (no write permission bit): tkcli does not replace it."""


def read_bytes(path: Path, *, limit: int = TEXT_LIMIT) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` of them.

    UsageError (its message starts with the path) for a missing file, a directory, a FIFO,
    a socket, a device, a file over ``limit`` bytes or one that cannot be read."""
    def refused(why: str) -> UsageError:
        return UsageError(f"{path}: {why}", file=str(path))

    try:
        # O_NONBLOCK: opening a FIFO must not wait for a writer; it is refused below
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | os.O_CLOEXEC)
    except FileNotFoundError:
        raise refused("no such file") from None
    except OSError as exc:
        raise refused(f"cannot read: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise refused("is a directory, not a regular file")
        if not stat.S_ISREG(st.st_mode):
            raise refused("is not a regular file (a FIFO, socket or device)")
        if st.st_size > limit:
            raise refused(f"is larger than {_size(limit)}")
        chunks: list[bytes] = []
        got = 0
        while got <= limit:
            try:
                chunk = os.read(fd, min(1 << 20, limit + 1 - got))
            except OSError as exc:
                raise refused(f"cannot read: {exc.strerror or exc}") from None
            if not chunk:
                break
            chunks.append(chunk)
            got += len(chunk)
        if got > limit:  # it grew while we read
            raise refused(f"is larger than {_size(limit)}")
        return b"".join(chunks)
    finally:
        os.close(fd)


def read_text(path: Path, *, limit: int = TEXT_LIMIT) -> str:
    """:func:`read_bytes` decoded as UTF-8 (else UsageError naming the byte)."""
    data = read_bytes(path, limit=limit)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UsageError(f"{path}: cannot read: not UTF-8 text ({exc.reason} at byte "
                         f"{exc.start})", file=str(path)) from None


def _size(limit: int) -> str:
    return f"{limit // MIB} MiB" if limit >= MIB and limit % MIB == 0 else f"{limit} bytes"


def target_of(path: Path) -> Path:
    """Where a write of ``path`` lands: through a symlink (chains included), its target."""
    return Path(os.path.realpath(path)) if path.is_symlink() else path


def check_replaceable(path: Path) -> Path:
    """The file a write of ``path`` replaces, or NotRegularFile / ReadOnlyFile / an OSError
    before anything is written; a missing file is fine (it will be created)."""
    target = target_of(path)
    try:
        st = os.stat(target)
    except FileNotFoundError:
        return target
    if stat.S_ISDIR(st.st_mode):
        raise IsADirectoryError(errno.EISDIR, "is a directory", str(target))
    if not stat.S_ISREG(st.st_mode):
        raise NotRegularFile(errno.EEXIST, "is not a regular file (a FIFO, socket or "
                                           "device); tkcli replaces only regular files",
                             str(target))
    mode = stat.S_IMODE(st.st_mode)
    if not mode & 0o222:
        # root may write anything: the mode bits still say the user wants it kept
        raise ReadOnlyFile(errno.EACCES, f"is read-only (mode {mode:04o})", str(target))
    if not os.access(target, os.W_OK):
        raise ReadOnlyFile(errno.EACCES, f"is not writable (mode {mode:04o}: immutable, or "
                                         "another user's)", str(target))
    return target


def write_atomic(path: Path, text: str | bytes) -> Path:
    """Replace (or create) ``path`` with ``text`` atomically; returns the file written.

    Through a symlink its target is written (the link stays); an existing file keeps its
    mode, a new one gets the umask's; a directory, FIFO, device or socket, and a file with
    no write permission, are refused with an OSError (NotRegularFile, ReadOnlyFile) before
    anything is written. The temporary file is in the target's directory, so the final
    rename never crosses file systems."""
    target = check_replaceable(path)
    try:
        mode = stat.S_IMODE(os.stat(target).st_mode)
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        mode = 0o666 & ~umask
    target.parent.mkdir(parents=True, exist_ok=True)
    data = text.encode("utf-8") if isinstance(text, str) else text
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fchmod(fh.fileno(), mode)
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return target
