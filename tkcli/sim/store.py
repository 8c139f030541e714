"""The sim state file: one lock per file, atomic replacement on every write."""

from __future__ import annotations

import contextlib
import fcntl
import json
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


def load(path: Path, model: DeviceModel) -> BenchState:
    """The bench in ``path``; a missing file is the default bench (6 actuators, IDs 1-6)."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return new_bench(model, list(range(1, 7)))
    try:
        return BenchState.from_dict(json.loads(text))
    except (ValueError, TypeError, KeyError) as exc:
        raise UsageError(f"{path}: not a usable sim state file ({exc})",
                         hint="`tkcli sim init` writes a fresh bench") from None


def save(path: Path, bench: BenchState) -> None:
    write_atomic(path, json.dumps(bench.to_dict(), indent=1, sort_keys=True))
