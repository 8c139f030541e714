"""The sim state file: one lock per file, atomic replacement, written only on a change.

The file is input like any other (DESIGN §7): only a regular file of a sensible size is
read, and one that parses but holds nonsense is a UsageError naming the key. It is
rewritten only when a command changed the bench (see :func:`fingerprint`): a read-only
command leaves it untouched, so a read-only or immutable state file still serves `get`.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from tkcli.device.model import DeviceModel
from tkcli.errors import UsageError
from tkcli.files import ReadOnlyFile, read_bytes, write_atomic
from tkcli.sim.state import BenchState, check_against, new_bench

MAX_SIZE = 16 * 1024 * 1024  # a 127-node bench is well under 1 MiB
HINT = "`tkcli sim init` writes a fresh bench"
# what follows from simulated time alone: a command that changed only these changed
# nothing worth a write (the next command continues from the moment in the file)
TIME_KEYS = ("sim_time",)
DRIFT_KEYS = ("position", "velocity", "torque", "winding_temp", "housing_temp",
              "last_command")


def lock_path(path: Path) -> Path:
    return path.with_name(path.name + ".lock")


def _open_lock(path: Path) -> int:
    """The lock file's descriptor; UsageError when it cannot be one (a directory, ...)."""
    lock = lock_path(path)
    hint = f"remove {lock} if it is not a regular file, or give --sim-state another path"
    flags = os.O_NONBLOCK | os.O_NOCTTY | os.O_CLOEXEC
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | flags, 0o666)
        except PermissionError:  # a read-only directory or lock file: reading still works
            fd = os.open(lock, os.O_RDONLY | flags)
    except OSError as exc:
        raise UsageError(f"{lock}: cannot use it as the lock of the sim state file: "
                         f"{exc.strerror or exc}", hint=hint) from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise UsageError(f"{lock}: the lock of the sim state file is not a regular file",
                         hint=hint)
    return fd


@contextlib.contextmanager
def locked(path: Path, wait: bool = True) -> Iterator[bool]:
    """Serialise every process that uses one state file. With ``wait=False`` the block
    gets False (and runs unlocked) when another process holds the lock."""
    fd = _open_lock(path)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
            got = True
        except BlockingIOError:
            got = False
        try:
            yield got
        finally:
            if got:
                fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def load(path: Path, model: DeviceModel) -> BenchState:
    """The bench in ``path``; a missing file is the default bench (6 actuators, IDs 1-6).

    Anything else than a regular file of a sensible size, or a file that parses but holds
    impossible values, is a UsageError naming the path and the key (DESIGN §7)."""
    try:
        data = read_bytes(path, limit=MAX_SIZE)
    except UsageError as exc:
        if exc.message.endswith(": no such file"):
            return new_bench(model, list(range(1, 7)))
        raise UsageError(f"{exc.message} (the sim state file)", hint=_hint(exc)) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UsageError(f"{path}: not a usable sim state file (not UTF-8 text: {exc.reason} "
                         f"at byte {exc.start})", hint=HINT) from None
    try:
        bench = BenchState.from_dict(json.loads(text))
        check_against(bench, model)
        return bench
    except RecursionError:
        raise UsageError(f"{path}: not a usable sim state file (nested too deeply)",
                         hint=HINT) from None
    except (ValueError, TypeError, KeyError) as exc:
        raise UsageError(f"{path}: not a usable sim state file ({exc})", hint=HINT) from None


def _hint(exc: UsageError) -> str:
    if "not a regular file" in exc.message or "directory" in exc.message:
        return "give --sim-state a file path"
    return HINT


def fingerprint(bench: BenchState) -> str:
    """The bench without what simulated time alone changes (the clock, motion, heat, the
    watchdog's last-command time). Equal fingerprints: nothing worth a write happened."""
    doc: dict[str, Any] = bench.to_dict()
    for key in TIME_KEYS:
        doc.pop(key, None)
    for a in doc["actuators"]:
        for key in DRIFT_KEYS:
            a.pop(key, None)
    return json.dumps(doc, sort_keys=True)


def save(path: Path, bench: BenchState) -> None:
    """Write the bench (atomically, through a symlink, keeping the file's mode).

    A read-only or unwritable state file is a UsageError naming it: the change is not
    silently dropped, and the file is not silently replaced."""
    try:
        write_atomic(path, json.dumps(bench.to_dict(), indent=1, sort_keys=True))
    except ReadOnlyFile as exc:
        raise UsageError(f"{exc.filename or path}: the sim state file {exc.strerror}: the "
                         "changes this command made to the virtual actuators were not kept",
                         hint="make it writable (chmod u+w), or give another --sim-state")\
            from None
    except OSError as exc:
        raise UsageError(f"{exc.filename or path}: cannot write the sim state file: "
                         f"{exc.strerror or exc}; the changes this command made to the "
                         "virtual actuators were not kept",
                         hint="check the file and its directory, or give another --sim-state")\
            from None


def save_if_changed(path: Path, bench: BenchState, before: str) -> bool:
    """Save when the bench's fingerprint moved from ``before``; whether it was written."""
    if fingerprint(bench) == before:
        return False
    save(path, bench)
    return True
