"""Trace statistics: frames and bytes per node and kind, errors, bus load over time.

Bus load is the bits each frame occupies on the wire (a CAN 2.0 frame with its stuff bits
counted exactly, CRC included, plus the 3-bit intermission), as a share of the bitrate,
per time bucket. Buckets start at ``interval`` seconds; a trace longer than
``MAX_BUCKETS`` of them merges neighbours (the width doubles), so memory stays bounded
however long the log is.
"""

from __future__ import annotations

from dataclasses import dataclass, field

MAX_BUCKETS = 600
_CACHE_LIMIT = 1 << 16
# fixed tail of every frame: CRC delimiter, ACK slot and delimiter, EOF (7), intermission (3)
_TAIL_BITS = 1 + 1 + 1 + 7 + 3
_CRC_POLY = 0x4599  # CAN CRC-15: x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1


def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 7
        for _ in range(8):
            crc = ((crc << 1) ^ _CRC_POLY) if crc & 0x4000 else crc << 1
            crc &= 0x7FFF
        table.append(crc)
    return table


_CRC_TABLE = _crc_table()


def _crc_bits(crc: int, bits: int, count: int) -> int:
    """The CRC-15 register after ``count`` more bits (MSB first)."""
    for i in range(count - 1, -1, -1):
        top = ((bits >> i) & 1) ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if top:
            crc ^= _CRC_POLY
    return crc


# Bit stuffing, 8 bits at a time. A state is (the last bit, how many equal bits end the
# stream so far, 1-5); a stuff bit (the complement, after five equal bits) starts a run
# of its own. _STUFF[state][byte] = (stuff bits inserted, the state after the byte).
def _stuff_step(last: int, run: int, bit: int) -> tuple[int, int, int]:
    run = run + 1 if bit == last else 1
    if run == 5:
        return 1, 1 - bit, 1
    return 0, bit, run


def _stuff_table() -> list[list[tuple[int, int]]]:
    table = []
    for state in range(12):  # last * 6 + run; run 0: no bit yet
        last, run = divmod(state, 6)
        row = []
        for byte in range(256):
            count, b_last, b_run = 0, last, run
            for i in range(7, -1, -1):
                n, b_last, b_run = _stuff_step(b_last, b_run, (byte >> i) & 1)
                count += n
            row.append((count, b_last * 6 + b_run))
        table.append(row)
    return table


_STUFF = _stuff_table()


def _stuff_bits(value: int, length: int) -> int:
    """Stuff bits a transmitter inserts into the ``length`` bits of ``value`` (SOF to the
    CRC's end, MSB first)."""
    count, state = 0, 0
    full, rest = divmod(length, 8)
    for i in range(full):
        n, state = _STUFF[state][(value >> (length - 8 * (i + 1))) & 0xFF]
        count += n
    last, run = divmod(state, 6)
    for i in range(rest - 1, -1, -1):
        n, last, run = _stuff_step(last, run, (value >> i) & 1)
        count += n
    return count


_HEAD_CRC: dict[tuple[int, int, int, bool], tuple[int, int, int]] = {}


def _head(cob_id: int, rtr: int, dlc: int, extended: bool) -> tuple[int, int, int]:
    """(bits, length, CRC register) of SOF, arbitration and control fields."""
    key = (cob_id, rtr, dlc, extended)
    got = _HEAD_CRC.get(key)
    if got is not None:
        return got
    if extended:
        base, ext = (cob_id >> 18) & 0x7FF, cob_id & 0x3FFFF
        # SOF, base ID, SRR=1, IDE=1, extended ID, RTR, r1, r0, DLC
        head = ((((((base << 1 | 1) << 1 | 1) << 18 | ext) << 1 | rtr) << 2) << 4) | dlc
        length = 1 + 11 + 1 + 1 + 18 + 1 + 2 + 4
    else:
        # SOF, ID, RTR, IDE=0, r0=0, DLC
        head = (((cob_id & 0x7FF) << 1 | rtr) << 2) << 4 | dlc
        length = 1 + 11 + 1 + 2 + 4
    got = (head, length, _crc_bits(0, head, length))
    if len(_HEAD_CRC) < _CACHE_LIMIT:
        _HEAD_CRC[key] = got
    return got


def frame_bits(cob_id: int, data: bytes, remote: bool = False, extended: bool = False,
               dlc: int | None = None) -> int:
    """Bits a classic CAN frame occupies on the wire, stuff bits and intermission included
    (a standard 8-byte frame: 111 plus 0 to 24 stuff bits)."""
    payload = b"" if remote else data
    head, length, crc = _head(cob_id, 1 if remote else 0,
                              (dlc if dlc is not None else len(data)) & 0xF, extended)
    for b in payload:
        crc = ((crc << 8) & 0x7FFF) ^ _CRC_TABLE[((crc >> 7) ^ b) & 0xFF]
    n = 8 * len(payload)
    value = ((head << n) | int.from_bytes(payload, "big")) << 15 | crc
    body = length + n + 15
    return body + _stuff_bits(value, body) + _TAIL_BITS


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
    _bits_cache: dict[tuple[int, bytes, int], int] = field(default_factory=dict, repr=False)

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
        key = (cob_id, data, flags)
        bits = self._bits_cache.get(key)
        if bits is None:
            if len(self._bits_cache) >= _CACHE_LIMIT:
                self._bits_cache.clear()
            bits = self._bits_cache[key] = frame_bits(
                cob_id, data, remote=bool(flags & REMOTE), extended=bool(flags & EXTENDED))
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
