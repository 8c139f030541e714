"""The sim state file: one lock per file, atomic replacement on every write."""

from __future__ import annotations

import contextlib
import fcntl
import json
import stat
from collections.abc import Iterator
from pathlib import Path

from tkcli.device.model import DeviceModel
from tkcli.errors import UsageError
from tkcli.files import write_atomic
from tkcli.sim.state import BenchState, new_bench


@contextlib.contextmanager
def locked(path: Path) -> Iterator[None]:
    """Serialise every process that uses one state file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "a+") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


MAX_SIZE = 16 * 1024 * 1024  # a 127-node bench is well under 1 MiB


def load(path: Path, model: DeviceModel) -> BenchState:
    """The bench in ``path``; a missing file is the default bench (6 actuators, IDs 1-6).

    Anything else than a regular file of a sensible size, or a file that parses but holds
    impossible values, is a UsageError naming the path and the key (DESIGN §7)."""
    hint = "`tkcli sim init` writes a fresh bench"
    try:
        st = path.stat()
    except FileNotFoundError:
        return new_bench(model, list(range(1, 7)))
    if not stat.S_ISREG(st.st_mode):
        raise UsageError(f"{path}: the sim state file is not a regular file",
                         hint="give --sim-state a file path")
    if st.st_size > MAX_SIZE:
        raise UsageError(f"{path}: {st.st_size} bytes is too large for a sim state file "
                         f"(at most {MAX_SIZE // (1024 * 1024)} MiB)", hint=hint)
    try:
        text = path.read_text(encoding="utf-8")
        return BenchState.from_dict(json.loads(text))
    except (ValueError, TypeError, KeyError) as exc:
        raise UsageError(f"{path}: not a usable sim state file ({exc})", hint=hint) from None


def save(path: Path, bench: BenchState) -> None:
    write_atomic(path, json.dumps(bench.to_dict(), indent=1, sort_keys=True))
