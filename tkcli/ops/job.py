"""The shape every job shares (DESIGN §2.1): planned steps, events, the job context.

A job module offers ``plan(link, ...) -> Plan`` (validated inputs and the exact ordered
steps; it may read, never writes) and ``run(link, plan, ctx) -> Result``. A dry run renders
``plan.steps``; ``run`` sends exactly those steps' frames.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tkcli.clock import MONOTONIC, Clock
from tkcli.device import codec
from tkcli.device.model import Param, Value
from tkcli.link import frames
from tkcli.link.frames import CanFrame

# kinds of step; those in SENDS put frames on the bus that change something
READ, WRITE, SAVE, RESTORE, NMT, BACKUP, LISTEN, WAIT, POLL, REOPEN, NOTE = (
    "read", "write", "save", "restore", "nmt", "backup", "listen", "wait", "poll", "reopen",
    "note")
SENDS = frozenset({WRITE, SAVE, RESTORE, NMT})

SAVE_SIGNATURE = b"save"  # 0x65766173 little-endian: wire bytes 73 61 76 65
LOAD_SIGNATURE = b"load"  # 0x64616F6C: wire bytes 6C 6F 61 64
STORE_INDEX, RESTORE_INDEX = 0x1010, 0x1011


@dataclass(frozen=True)
class Step:
    """One thing a job does, in order: what a dry run prints and what ``run`` sends."""

    node: int | None  # None: the bus as a whole
    kind: str
    text: str
    frames: tuple[CanFrame, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        return {"node_id": self.node, "kind": self.kind, "text": self.text,
                "frames": [f.text for f in self.frames]}


@dataclass(frozen=True)
class Event:
    """Progress told while a job runs (the CLI shows it on stderr, or records it)."""

    kind: str  # progress, backup, warning, node_done, prompt (a person is asked to act)
    text: str
    node: int | None = None
    data: dict[str, Any] = field(default_factory=dict)


def _ignore(event: Event) -> None:
    pass


@dataclass
class JobContext:
    """What the caller decides for a running job: time, progress, backups, stopping."""

    clock: Clock = MONOTONIC
    events: Callable[[Event], None] = _ignore
    backup_dir: Path | None = None  # None: no backup files (library callers choose)
    stop: threading.Event | None = None

    def tell(self, kind: str, text: str, node: int | None = None, **data: Any) -> None:
        self.events(Event(kind, text, node, data))


# -- the steps every job is made of -------------------------------------------------------


def read_step(node: int, label: str, index: int, subindex: int, why: str = "") -> Step:
    tail = f" ({why})" if why else ""
    return Step(node, READ, f"SDO read  node {node} {label}{tail}",
                (frames.sdo_upload(node, index, subindex),))


def reads_step(node: int, labels: str, why: str = "") -> Step:
    """Several reads of one node summarised in one line (planning reads, polls)."""
    tail = f" ({why})" if why else ""
    return Step(node, READ, f"SDO read  node {node} {labels}{tail}")


def write_step(node: int, param: Param, value: Value, shown: str) -> Step:
    data = codec.encode(param.dtype, value)
    return Step(node, WRITE, f"SDO write node {node} {param.name} ({param.object}) = {shown}",
                frames.sdo_download(node, param.index, param.subindex, data))


def raw_write_step(node: int, index: int, subindex: int, data: bytes, label: str) -> Step:
    return Step(node, WRITE, f"SDO write node {node} {label}",
                frames.sdo_download(node, index, subindex, data))


def save_step(node: int) -> Step:
    return Step(node, SAVE,
                f"SDO write node {node} 0x1010:1 = 'save' (store to EEPROM, once)",
                frames.sdo_download(node, STORE_INDEX, 1, SAVE_SIGNATURE))


def restore_step(node: int) -> Step:
    return Step(node, RESTORE,
                f"SDO write node {node} 0x1011:1 = 'load' (restore defaults, once)",
                frames.sdo_download(node, RESTORE_INDEX, 1, LOAD_SIGNATURE))


def nmt_step(node: int, command: str, note: str = "") -> Step:
    target = "all nodes (broadcast)" if node == 0 else f"node {node}"
    tail = f" ({note})" if note else ""
    return Step(None if node == 0 else node, NMT, f"NMT {command} {target}{tail}",
                (frames.nmt(command, node),))


def backup_step(node: int) -> Step:
    return Step(node, BACKUP, f"write a backup file of node {node}'s configuration "
                              "(read during planning)")


def sent_frames(steps: tuple[Step, ...] | list[Step], node: int | None = None) \
        -> list[CanFrame]:
    """The frames of the steps that change something, in order (optionally one node's)."""
    return [f for s in steps if s.kind in SENDS and (node is None or s.node == node)
            for f in s.frames]
