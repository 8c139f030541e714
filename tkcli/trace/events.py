"""One decoded trace event: what happened, when, on which node, and its frames."""

from __future__ import annotations

from typing import TYPE_CHECKING, TypeAlias

if TYPE_CHECKING:
    from tkcli.device.model import Fault

# the kinds of event (``--kind``); every frame belongs to exactly one
NMT, HB, SDO, EMCY, SYNC, TIME, PDO, LSS, ERROR, RAW = (
    "nmt", "hb", "sdo", "emcy", "sync", "time", "pdo", "lss", "error", "raw")
KINDS = (NMT, HB, SDO, EMCY, SYNC, TIME, PDO, LSS, ERROR, RAW)

# a JSON value: what an event's fields hold (they go into the --json line as they are)
JsonValue: TypeAlias = "str | int | float | bool | list[JsonValue] | dict[str, JsonValue] | None"
Fields = dict[str, JsonValue]
FrameRef = tuple[int, bytes]  # (COB-ID, data); formatted only when shown


class Event:
    """A decoded event. ``t`` is seconds since the start of the trace; ``fields`` are the
    kind's own keys (``tkcli.trace/1``); ``frames`` the frames it was decoded from."""

    __slots__ = ("fault", "fields", "frames", "kind", "node", "seq", "t")

    def __init__(self, t: float, kind: str, node: int | None, fields: Fields,
                 frames: list[FrameRef], seq: int = 0, fault: Fault | None = None) -> None:
        self.t = t
        self.kind = kind
        self.node = node
        self.fields = fields
        self.frames = frames
        self.seq = seq
        self.fault = fault  # the TK fault an EMCY names, on a TK actuator

    def __lt__(self, other: Event) -> bool:  # the order of the trace: time, then arrival
        return (self.t, self.seq) < (other.t, other.seq)

    def __repr__(self) -> str:
        return f"Event({self.t:.6f}, {self.kind}, node {self.node}, {self.fields})"
