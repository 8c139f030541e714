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


@lru_cache(maxsize=16384)
def frame_bits(cob_id: int, data: bytes) -> int:
    """Bits on the wire of a standard data frame, intermission included."""
    bits = stream(cob_id, data)
    stuffed = 0
    last, run = "", 0
    for b in bits:
        if b == last:
            run += 1
        else:
            last, run = b, 1
        if run == 5:
            stuffed += 1
            # the stuff bit is the complement and starts the next run
            last, run = ("1" if b == "0" else "0"), 1
    return len(bits) + stuffed + TRAILER_BITS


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
