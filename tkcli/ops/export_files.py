"""Writing a set of files into a directory as one change (DESIGN §7): all of them or none.

Every target is checked first (only regular, writable files are replaced; through a
symlink its target), then every file
is written and synced as a temporary file beside its target, and only when all of them are
on disk are they renamed into place (renames within one directory). An error before the
renames removes the temporaries and the directories this call created: the directory is
never left half written.
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from collections.abc import Mapping
from pathlib import Path

from tkcli.errors import UsageError


def check_directory(directory: Path, option: str = "-o") -> None:
    """An output directory that exists is a writable directory; checked before any frame."""
    if directory.exists() and not directory.is_dir():
        raise UsageError(f"{option} {directory} is not a directory; give a directory (it is "
                         "created if missing)", hint="nothing was read or written")
    probe = directory
    while not probe.exists():
        probe = probe.parent
    if not os.access(probe, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {directory}: {probe} is not writable",
                         hint="nothing was read or written; choose another directory")


def write_files(directory: Path, files: Mapping[str, str | bytes]) -> list[Path]:
    """Write ``files`` (relative name -> content) under ``directory``; all or none.

    Returns the paths written; raises OSError (nothing changed) when one cannot be."""
    from tkcli.files import check_replaceable

    # through a symlink its target is written (the link stays), as tkcli.files does
    targets = [(check_replaceable(directory / name), content)
               for name, content in files.items()]
    created: list[Path] = []
    staged: list[tuple[str, Path]] = []
    umask = os.umask(0)
    os.umask(umask)
    try:
        for path, content in targets:
            _make_dirs(path.parent, created)
            try:
                mode = stat.S_IMODE(os.stat(path).st_mode)
            except FileNotFoundError:
                mode = 0o666 & ~umask
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
            staged.append((tmp, path))
            data = content.encode("utf-8") if isinstance(content, str) else content
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fchmod(fh.fileno(), mode)
                os.fsync(fh.fileno())
    except BaseException:
        for tmp, _ in staged:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        for d in reversed(created):
            with contextlib.suppress(OSError):
                d.rmdir()
        raise
    for tmp, path in staged:
        os.replace(tmp, path)
    return [path for _, path in staged]


def _make_dirs(directory: Path, created: list[Path]) -> None:
    missing = []
    probe = directory
    while not probe.exists():
        missing.append(probe)
        probe = probe.parent
    for d in reversed(missing):
        d.mkdir()
        created.append(d)
