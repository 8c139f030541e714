"""Trace statistics: frames and bytes per node and kind, errors, bus load over time.

Bus load is the bits each frame occupies on the wire
(:func:`tkcli.device.canbits.frame_bits`, the wire-time sim's own count: stuff bits
exact, CRC, intermission), as a share of the bitrate, per time bucket. Buckets start at
``interval`` seconds; a trace longer than ``MAX_BUCKETS`` of them merges neighbours (the
width doubles), so memory stays bounded however long the log is.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from tkcli.device.canbits import frame_bits

MAX_BUCKETS = 600


@dataclass
class Count:
    frames: int = 0
    bytes: int = 0


@dataclass
class Bucket:
    frames: int = 0
    bits: int = 0


@dataclass
class Stats:
    """Counts of the frames fed to :meth:`add` (the ones the filters let through)."""

    interval: float = 1.0
    frames: int = 0
    octets: int = 0  # data bytes
    bits: int = 0
    first_t: float | None = None
    last_t: float | None = None
    per_node: dict[int | None, dict[str, Count]] = field(default_factory=dict)
    per_kind: dict[str, Count] = field(default_factory=dict)
    errors: dict[str, int] = field(default_factory=dict)
    buckets: dict[int, Bucket] = field(default_factory=dict)

    def add(self, t: float, cob_id: int, data: bytes, flags: int, node: int | None,
            kind: str) -> None:
        from tkcli.trace.source import ERROR, EXTENDED, REMOTE

        self.frames += 1
        size = len(data)
        self.octets += size
        if self.first_t is None:
            self.first_t = t
        self.last_t = t
        kinds = self.per_node.get(node)
        if kinds is None:
            kinds = self.per_node[node] = {}
        c = kinds.get(kind)
        if c is None:
            c = kinds[kind] = Count()
        c.frames += 1
        c.bytes += size
        k = self.per_kind.get(kind)
        if k is None:
            k = self.per_kind[kind] = Count()
        k.frames += 1
        k.bytes += size
        if flags & ERROR:
            self.error("error_frames")
            return  # an error frame's length on the wire is not known from a log
        bits = frame_bits(cob_id, data) if not flags else \
            frame_bits(cob_id, data, bool(flags & REMOTE), bool(flags & EXTENDED))
        self.bits += bits
        index = int(t // self.interval) if t > 0 else 0
        while index >= MAX_BUCKETS:
            self._merge()
            index = int(t // self.interval)
        b = self.buckets.get(index)
        if b is None:
            b = self.buckets[index] = Bucket()
        b.frames += 1
        b.bits += bits

    def error(self, what: str) -> None:
        self.errors[what] = self.errors.get(what, 0) + 1

    def _merge(self) -> None:
        merged: dict[int, Bucket] = {}
        for i, b in self.buckets.items():
            m = merged.setdefault(i // 2, Bucket())
            m.frames += b.frames
            m.bits += b.bits
        self.buckets = merged
        self.interval *= 2

    @property
    def duration(self) -> float:
        if self.first_t is None or self.last_t is None:
            return 0.0
        return self.last_t - self.first_t

    def load(self, bitrate: int | None, end: float | None = None) \
            -> list[tuple[float, float, Bucket, float | None]]:
        """``(start, width, bucket, load %)`` per bucket from the first to the last; the last
        bucket's width is cut at ``end`` (the trace's end), so a part-filled one is not
        shown emptier than it was."""
        if not self.buckets:
            return []
        out = []
        last = max(self.buckets)
        for i in range(min(self.buckets), last + 1):
            b = self.buckets.get(i, Bucket())
            start = i * self.interval
            width = self.interval
            if i == last and end is not None and start < end < start + width:
                width = end - start
            pct = None if not bitrate or width <= 0 else 100.0 * b.bits / (bitrate * width)
            out.append((start, width, b, pct))
        return out
