"""A CiA 305 LSS master on the tool's own Link (canopen-notes §2.2-§2.4, §4.5).

python-canopen's ``LssMaster`` sleeps 0.2 s after each selective-switch frame and waits a
fixed 0.5 s for every answer, so a fastscan costs 10-30 s per node. Here an answer is
awaited for a time derived from the bitrate (a few frame times plus the adapter's and the
slave's reaction time), and on the in-process sim only once the sim has handled every
frame it received (``Link.quiet``), so a busy machine is never taken for a silent slave.

Only these services are offered, and the frames are built here (dry runs print them):
switch state global (the jobs send it only with *waiting*, which ends every sequence and
leaves a slave that is already waiting as it was), switch state selective, configure node
ID and bit timing, activate bit timing, store, inquire, identify remote slave, identify
non-configured remote slave, and fastscan.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from tkcli.errors import BusError, DeviceRefused, NoResponse
from tkcli.link.frames import CanFrame
from tkcli.link.link import FRAME_BITS, Capture, Link

MASTER = 0x7E5  # master -> slaves
SLAVE = 0x7E4  # slaves -> master
WAITING, CONFIGURATION = 0, 1
SWITCH_GLOBAL = 0x04
SELECT = (0x40, 0x41, 0x42, 0x43)
SELECTED = 0x44
CONFIGURE_NODE_ID, CONFIGURE_BIT_TIMING, ACTIVATE_BIT_TIMING, STORE = 0x11, 0x13, 0x15, 0x17
IDENTIFY = (0x46, 0x47, 0x48, 0x49, 0x4A, 0x4B)
IDENTIFY_NON_CONFIGURED = 0x4C
IDENTIFIED, NON_CONFIGURED = 0x4F, 0x50
FASTSCAN = 0x51
CONFIRM = 0x80  # fastscan bit check: reset the slaves' scan and confirm that any answers
INQUIRE_VENDOR, INQUIRE_PRODUCT, INQUIRE_REVISION, INQUIRE_SERIAL = 0x5A, 0x5B, 0x5C, 0x5D
INQUIRE_NODE_ID = 0x5E
UNCONFIGURED = 0xFF
# CiA 305 bit timing table (selector 0); index 5 is reserved (canopen-notes §2.2)
BIT_TIMING_INDEX = {1_000_000: 0, 800_000: 1, 500_000: 2, 250_000: 3, 125_000: 4,
                    50_000: 6, 20_000: 7, 10_000: 8}
REACTION = 0.004  # s: what an adapter and a slave add to the wire time of an exchange
STORE_ERRORS = {1: "store configuration is not supported",
                2: "storage media access error"}


def lss_timeout(bitrate: int | None) -> float:
    """How long to wait for an LSS answer: request and answer on the wire, twice over,
    plus the reaction time (4.5 ms at 1 Mbit/s, 6.2 ms at 250 kbit/s)."""
    rate = bitrate or 125_000
    return REACTION + 4 * FRAME_BITS / rate


@dataclass(frozen=True, order=True)
class LssAddress:
    """The LSS address of a slave: its 0x1018 identity."""

    vendor_id: int
    product_code: int
    revision: int
    serial: int

    @property
    def parts(self) -> tuple[int, int, int, int]:
        return self.vendor_id, self.product_code, self.revision, self.serial

    def text(self) -> str:
        return (f"vendor 0x{self.vendor_id:08X}, product 0x{self.product_code:08X}, "
                f"revision 0x{self.revision:08X}, serial {self.serial}")


class LssError(DeviceRefused):
    """An LSS slave answered a configure or store with an error code (exit 5)."""

    kind = "lss"


# -- frames ----------------------------------------------------------------------------------


def frame(cs: int, payload: bytes = b"") -> CanFrame:
    data = bytes([cs]) + payload
    return CanFrame(MASTER, data + b"\0" * (8 - len(data)))


def _u32(cs: int, value: int) -> CanFrame:
    return frame(cs, struct.pack("<I", value))


def switch_global(mode: int) -> CanFrame:
    return frame(SWITCH_GLOBAL, bytes([mode]))


def switch_selective(address: LssAddress) -> tuple[CanFrame, ...]:
    return tuple(_u32(cs, v) for cs, v in zip(SELECT, address.parts))


def configure_node_id(node_id: int) -> CanFrame:
    return frame(CONFIGURE_NODE_ID, bytes([node_id]))


def configure_bit_timing(bitrate: int) -> CanFrame:
    return frame(CONFIGURE_BIT_TIMING, bytes([0, BIT_TIMING_INDEX[bitrate]]))


def activate_bit_timing(delay_ms: int) -> CanFrame:
    return frame(ACTIVATE_BIT_TIMING, struct.pack("<H", delay_ms))


def store() -> CanFrame:
    return frame(STORE)


def inquire(cs: int) -> CanFrame:
    return frame(cs)


def fastscan(id_number: int, bit_check: int, sub: int, nxt: int) -> CanFrame:
    return frame(FASTSCAN, struct.pack("<IBBB", id_number, bit_check, sub, nxt))


def identify_remote(vendor: int, product: int, revisions: tuple[int, int],
                    serials: tuple[int, int]) -> tuple[CanFrame, ...]:
    values = (vendor, product, *revisions, *serials)
    return tuple(_u32(cs, v) for cs, v in zip(IDENTIFY, values))


def identify_non_configured() -> CanFrame:
    return frame(IDENTIFY_NON_CONFIGURED)


# -- the master ------------------------------------------------------------------------------


class LssMaster:
    """LSS services over a Link; use it as a context manager (it listens to 0x7E4)."""

    def __init__(self, link: Link, timeout: float | None = None) -> None:
        self.link = link
        self.timeout = lss_timeout(link.bitrate) if timeout is None else timeout
        # a burst of answers is over when none came for three frame times (and 0.5 ms)
        frame = FRAME_BITS / (link.bitrate or 125_000)
        self.gap = 0.0005 + 3 * frame
        self.settle = 2 * frame  # how long "nothing owed" must hold before it counts
        self._cap: Capture | None = None
        self.requests = 0  # LSS frames sent (benchmarks and tests count them)

    @contextmanager
    def session(self) -> Iterator[LssMaster]:
        with self.link.capture(lambda cob, data: cob == SLAVE) as cap:
            self._cap = cap
            try:
                yield self
            finally:
                self._cap = None

    # -- exchanges -------------------------------------------------------------------------

    def send(self, *frames: CanFrame) -> None:
        for f in frames:
            self.link.send(f)
            self.requests += 1

    def exchange(self, frames: tuple[CanFrame, ...], answer: int, *,
                 every: bool = False) -> list[bytes]:
        """Send ``frames``; the answers whose command specifier is ``answer``: the first
        one (a service only the selected slave answers), or with ``every`` all of them
        (fastscan and identify, which any number of slaves answer). Then each request
        gets its whole timeout, as in CANopenNode's master, and more: the wait goes on
        while answers still arrive (``gap``). The slaves' answers (0x7E4) win arbitration
        over the master's next request (0x7E5), so a burst of them still on the bus
        would delay that request past its own timeout; and a late answer must not be
        taken for the next request's."""
        cap = self._cap
        if cap is None:
            raise RuntimeError("LssMaster.exchange outside session()")
        seen = len(cap.snapshot())
        self.send(*frames)
        clock = self.link.clock
        start = clock.now()
        deadline = start + self.timeout
        last = start
        got: list[bytes] = []
        quiet_since: float | None = None
        while True:
            now = clock.now()
            # quiet before the look: a frame handled after the look is seen next round
            quiet = now >= deadline and now - last >= self.gap and self.link.quiet()
            fresh = cap.since(seen)
            seen += len(fresh)
            if fresh:
                last, quiet = now, False
            got += [f.data for f in fresh if f.data[:1] == bytes([answer])]
            if got and not every:
                return got
            # quiet twice, a few frame times apart: on the in-process sim an answer that is
            # on the simulated wire right now is not "owed" yet, but it lands before then
            if not quiet:
                quiet_since = None
            elif quiet_since is None:
                quiet_since = now
            elif now - quiet_since >= self.settle:
                break
            wait = max(deadline, last + self.gap) - now if quiet_since is None else \
                quiet_since + self.settle - now
            cap.since(seen, max(0.0002, min(wait, 0.002)))
        if self.link.failure is not None:
            raise BusError(f"the bus {self.link.describe()} failed during LSS: "
                           f"{self.link.failure}", hint="check the adapter and the bus")
        return got

    def answered(self, *frames: CanFrame, answer: int = IDENTIFIED) -> bool:
        """Did any slave answer (fastscan, identify: every slave that matches answers)?"""
        return bool(self.exchange(frames, answer, every=True))

    def _confirmed(self, request: CanFrame, what: str, errors: dict[int, str]) -> None:
        got = self.exchange((request,), request.data[0])
        if not got:
            raise NoResponse(f"no LSS answer to {what}", hint="the selected slave went "
                             "silent (unplugged?); `tkcli lss scan` shows what is there")
        code, spec = got[0][1], got[0][2]
        if code:
            text = errors.get(code, "manufacturer-specific error" if code == 0xFF
                              else f"error {code}")
            raise LssError(f"LSS {what}: {text} (error {code}, spec {spec})",
                           lss_error=code, lss_spec=spec)

    # -- services --------------------------------------------------------------------------

    def switch_waiting(self) -> None:
        """Every slave back to waiting (an unconfigured one with a new ID takes it now)."""
        self.send(switch_global(WAITING))

    def select(self, address: LssAddress) -> bool:
        """Switch the one slave with ``address`` to configuration state."""
        return bool(self.exchange(switch_selective(address), SELECTED))

    def configure_node_id(self, node_id: int) -> None:
        self._confirmed(configure_node_id(node_id), f"configure node ID {node_id}",
                        {1: f"node ID {node_id} is out of range"})

    def configure_bit_timing(self, bitrate: int) -> None:
        self._confirmed(configure_bit_timing(bitrate), f"configure bit timing {bitrate}",
                        {1: "the bit rate is not supported"})

    def activate_bit_timing(self, delay_ms: int) -> None:
        self.send(activate_bit_timing(delay_ms))

    def store(self) -> None:
        self._confirmed(store(), "store configuration", STORE_ERRORS)

    def inquire(self, cs: int) -> int | None:
        got = self.exchange((inquire(cs),), cs)
        if not got:
            return None
        if cs == INQUIRE_NODE_ID:
            return got[0][1]
        return int(struct.unpack_from("<I", got[0], 1)[0])

    def inquire_address(self) -> LssAddress | None:
        parts = [self.inquire(cs) for cs in (INQUIRE_VENDOR, INQUIRE_PRODUCT,
                                             INQUIRE_REVISION, INQUIRE_SERIAL)]
        if any(p is None for p in parts):
            return None
        v, p, r, s = (int(x or 0) for x in parts)
        return LssAddress(v, p, r, s)

    def identified(self, vendor: int, product: int) -> bool:
        """Identify remote slave: does any slave of ``vendor`` and ``product`` (every
        revision and serial) answer, configured or not?"""
        full = (0, 0xFFFFFFFF)
        return self.answered(*identify_remote(vendor, product, full, full))

    def any_unconfigured(self) -> bool:
        """Fastscan reset: does any unconfigured slave (of any vendor) answer?"""
        return self.answered(fastscan(0, CONFIRM, 0, 0))

    def scan(self, vendor: int) -> list[LssAddress]:
        """Every unconfigured slave of ``vendor``, by fastscan, none of them selected.

        The bit tree of each part of the address is walked depth first: a node answers
        a request when its bits from 31 down to the bit checked equal the request's, so
        each branch is followed only where some node answers. A slave of another vendor
        drops out at the first request after the reset and takes part in nothing else."""
        if not self.any_unconfigured():
            return []
        found: list[LssAddress] = []
        for product in self._walk(vendor, [], 1):
            for revision in self._walk(vendor, [product], 2):
                found += [LssAddress(vendor, product, revision, serial)
                          for serial in self._walk(vendor, [product, revision], 3)]
        return found

    def _walk(self, vendor: int, fixed: list[int], sub: int) -> list[int]:
        """The values of address part ``sub`` among the slaves that match ``fixed``."""
        if not self._position(vendor, fixed):
            return []
        values: list[int] = []

        def probe(value: int, bit: int) -> bool:
            return self.answered(fastscan(value, bit, sub, sub))

        def down(value: int, bit: int) -> None:
            # ``value``'s bits above ``bit`` are known to match some slave
            if bit < 0:
                values.append(value)
                return
            zero = probe(value, bit)
            if zero:
                down(value, bit - 1)
            one = value | (1 << bit)
            if not zero or probe(one, bit):
                down(one, bit - 1)

        down(0, 31)
        return sorted(values)

    def _position(self, vendor: int, fixed: list[int]) -> bool:
        """Reset the scan and bring the slaves matching vendor + ``fixed`` to the next part."""
        if not self.answered(fastscan(0, CONFIRM, 0, 0)):
            return False
        for sub, value in enumerate([vendor, *fixed]):
            if not self.answered(fastscan(value, 0, sub, sub + 1)):
                return False
        return True

