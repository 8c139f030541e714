"""How long a CAN frame occupies the bus: its bits, stuffing included (CAN 2.0A).

The simulated wire (DESIGN §8) holds each frame for this time, and the tool sizes its
waits and reports its floor (§11) with it. The stuff bits are counted exactly from the
frame's own bit pattern (CRC included), not from a worst case.
"""

from __future__ import annotations

from functools import lru_cache

CRC15_POLY = 0x4599
# after the CRC: CRC delimiter, ACK slot, ACK delimiter, 7 EOF bits, 3 intermission bits
TRAILER_BITS = 13
ERROR_FLAG_BITS = 6 + 8 + 3  # error flag, error delimiter, intermission
WORST_FRAME_BITS = 135  # 8 data bytes with the most stuff bits possible (incl. intermission)


def _crc15(value: int, length: int) -> int:
    crc = 0
    for i in range(length - 1, -1, -1):
        bit = (value >> i) & 1
        top = (crc >> 14) & 1
        crc = (crc << 1) & 0x7FFF
        if bit ^ top:
            crc ^= CRC15_POLY
    return crc


def stream(cob_id: int, data: bytes) -> str:
    """The unstuffed bits from SOF to the end of the CRC, as '0'/'1' text."""
    n = len(data)
    # SOF (0), 11-bit identifier, RTR, IDE, r0 (all dominant 0), 4-bit DLC
    head = ((cob_id & 0x7FF) << 7) | (n & 0xF)
    body = (head << (8 * n)) | int.from_bytes(data, "big")
    length = 19 + 8 * n
    crc = _crc15(body, length)
    return format((body << 15) | crc, f"0{length + 15}b")


# Bit stuffing 8 bits at a time (the trace's --stats counts a million frames): a state is
# (the last bit, how many equal bits end the stream so far, 1-5; 0: none yet); a stuff bit
# is the complement and starts the next run. _STUFF[state][byte] = (stuff bits, state).
def _stuff_step(last: int, run: int, bit: int) -> tuple[int, int, int]:
    run = run + 1 if bit == last else 1
    if run == 5:
        return 1, 1 - bit, 1
    return 0, bit, run


def _stuff_table() -> list[list[tuple[int, int]]]:
    table = []
    for state in range(12):  # last * 6 + run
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


def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 7
        for _ in range(8):
            crc = ((crc << 1) ^ CRC15_POLY) if crc & 0x4000 else crc << 1
            crc &= 0x7FFF
        table.append(crc)
    return table


_CRC_TABLE = _crc_table()


def _stuff_bits(value: int, length: int) -> int:
    """Stuff bits a transmitter inserts into the ``length`` bits of ``value`` (MSB first)."""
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


@lru_cache(maxsize=4096)
def _head(cob_id: int, rtr: int, dlc: int, extended: bool) -> tuple[int, int, int]:
    """(bits, length, CRC register) of SOF, the arbitration and the control field."""
    if extended:
        base, ext = (cob_id >> 18) & 0x7FF, cob_id & 0x3FFFF
        # SOF, base ID, SRR (1), IDE (1), extended ID, RTR, r1, r0, DLC
        head = ((((((base << 1 | 1) << 1 | 1) << 18 | ext) << 1 | rtr) << 2) << 4) | dlc
        length = 1 + 11 + 1 + 1 + 18 + 1 + 2 + 4
    else:
        # SOF, 11-bit identifier, RTR, IDE, r0 (dominant 0 for a data frame), 4-bit DLC
        head = (((cob_id & 0x7FF) << 1 | rtr) << 2) << 4 | dlc
        length = 19
    return head, length, _crc15(head, length)


@lru_cache(maxsize=16384)
def frame_bits(cob_id: int, data: bytes, remote: bool = False,
               extended: bool = False) -> int:
    """Bits on the wire of a classic frame (a standard data frame unless ``remote`` or
    ``extended``), stuff bits counted exactly, intermission included."""
    payload = b"" if remote else data
    head, length, crc = _head(cob_id, 1 if remote else 0, len(data) & 0xF, extended)
    for b in payload:  # the CRC goes on byte by byte from the header's
        crc = ((crc << 8) & 0x7FFF) ^ _CRC_TABLE[((crc >> 7) ^ b) & 0xFF]
    n = 8 * len(payload)
    value = ((head << n) | int.from_bytes(payload, "big")) << 15 | crc
    body = length + n + 15
    return body + _stuff_bits(value, body) + TRAILER_BITS


def first_difference(a: tuple[int, bytes], b: tuple[int, bytes]) -> int:
    """The bit position (from SOF) where two frames of one identifier first differ."""
    sa, sb = stream(*a), stream(*b)
    for i, (x, y) in enumerate(zip(sa, sb)):
        if x != y:
            return i
    return min(len(sa), len(sb))


def frame_time(cob_id: int, data: bytes, bitrate: int) -> float:
    """Seconds the frame occupies a bus at ``bitrate``."""
    return frame_bits(cob_id, bytes(data)) / bitrate
