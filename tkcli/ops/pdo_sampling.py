"""Sampling through SYNC + TPDO (DESIGN §8, §11): which TPDOs carry what, found over SDO.

A CiA 402 drive sends its synchronous TPDOs at each SYNC (transmission type 1-240: every
n-th SYNC). tkcli reads the TPDO communication (0x1800-0x1803: COB-ID, transmission type)
and mapping objects (0x1A00-0x1A03) and the SYNC COB-ID (0x1005) of a node; where TPDOs
sent at every SYNC carry position (0x6064), velocity (0x606C), torque (0x6077) and the
statusword (0x6041), one SYNC frame samples all four. It changes no PDO configuration
(nothing to put back); a node without these objects, or with another mapping, is sampled
over SDO instead, and the plan says which and why.
"""

from __future__ import annotations

from collections.abc import Generator, Mapping, Sequence
from dataclasses import dataclass

from tkcli.device import codec
from tkcli.device.model import DeviceModel
from tkcli.errors import TkError
from tkcli.link import Link, sdo
from tkcli.link.frames import SYNC

TPDO_COMM, TPDO_MAP, PDOS = 0x1800, 0x1A00, 4
SYNC_OBJECT = 0x1005
NOT_VALID = 0x8000_0000
OBJECTS = {"statusword": (0x6041, 0), "position": (0x6064, 0), "velocity": (0x606C, 0),
           "torque": (0x6077, 0)}


@dataclass(frozen=True)
class Tpdo:
    number: int  # 1-4
    cob_id: int
    trans_type: int
    entries: tuple[tuple[int, int, int], ...]  # (index, sub-index, bits)

    @property
    def every_sync(self) -> bool:
        return self.trans_type == 1

    def decode(self, model: DeviceModel, data: bytes) -> dict[tuple[int, int], int]:
        """The mapped values of one frame, typed by the device model's objects."""
        out: dict[tuple[int, int], int] = {}
        pos = 0
        for index, sub, bits in self.entries:
            size = bits // 8
            chunk = data[pos:pos + size]
            pos += size
            ref = model.object_at(index, sub)
            if ref is None or len(chunk) < size:
                continue
            value = codec.decode(ref.dtype, chunk)
            if isinstance(value, int):
                out[(index, sub)] = value
        return out


@dataclass(frozen=True)
class SyncSampling:
    """How one node is sampled by SYNC: the SYNC COB-ID and the TPDOs that answer it."""

    node_id: int
    sync_cob: int
    tpdos: tuple[Tpdo, ...]

    @property
    def cob_ids(self) -> frozenset[int]:
        return frozenset(t.cob_id for t in self.tpdos)

    def text(self) -> str:
        parts = [f"TPDO{t.number} 0x{t.cob_id:03X} (" + ", ".join(
            f"0x{i:04X}" for i, _, _ in t.entries) + ")" for t in self.tpdos]
        return f"SYNC 0x{self.sync_cob:03X} -> " + "; ".join(parts)


def _program(n: int) -> Generator[sdo.SdoRequest, sdo.SdoOutcome,
                                  tuple[int, list[Tpdo]] | str]:
    """Read the SYNC COB-ID and every TPDO's parameters; a reason string when the node has
    no usable TPDOs."""
    def u32(got: sdo.SdoOutcome) -> int | None:
        if not isinstance(got, bytes) or not got:
            return None
        return int.from_bytes(got[:4], "little")

    sync_cob = u32((yield sdo.Upload(SYNC_OBJECT, 0)))
    if sync_cob is None:
        return "no SYNC object (0x1005)"
    tpdos = []
    for k in range(PDOS):
        cob = u32((yield sdo.Upload(TPDO_COMM + k, 1)))
        if cob is None:
            if k == 0:
                return "no TPDO objects (0x1800)"
            break
        kind = u32((yield sdo.Upload(TPDO_COMM + k, 2)))
        count = u32((yield sdo.Upload(TPDO_MAP + k, 0)))
        if cob & NOT_VALID or kind is None or not count:
            continue
        entries = []
        for sub in range(1, min(count, 8) + 1):
            e = u32((yield sdo.Upload(TPDO_MAP + k, sub)))
            if e is None:
                break
            entries.append((e >> 16, (e >> 8) & 0xFF, e & 0xFF))
        tpdos.append(Tpdo(k + 1, cob & 0x7FF, kind & 0xFF, tuple(entries)))
    return sync_cob & 0x7FF, tpdos


def detect(link: Link, nodes: Sequence[int],
           wanted: Sequence[str] = ("statusword", "position", "velocity", "torque")) \
        -> dict[int, SyncSampling | str]:
    """Per node: how SYNC samples it, or why it cannot (then: SDO)."""
    run = link.run({n: _program(n) for n in nodes})
    out: dict[int, SyncSampling | str] = {}
    for n in nodes:
        got = run.results[n]
        if isinstance(got, TkError):
            out[n] = f"its PDO objects could not be read ({got.message})"
            continue
        if isinstance(got, str):
            out[n] = got
            continue
        sync_cob, tpdos = got
        if sync_cob != SYNC:
            out[n] = f"its SYNC COB-ID is 0x{sync_cob:03X}, not 0x{SYNC:03X}"
            continue
        chosen: list[Tpdo] = []
        missing = []
        for name in wanted:
            index, sub = OBJECTS[name]
            t = next((t for t in tpdos if t.every_sync and any(
                (i, s) == (index, sub) for i, s, _ in t.entries)), None)
            if t is None:
                missing.append(f"{name} (0x{index:04X})")
            elif t not in chosen:
                chosen.append(t)
        if missing:
            out[n] = "no TPDO sent at every SYNC carries " + ", ".join(missing)
            continue
        out[n] = SyncSampling(n, sync_cob, tuple(chosen))
    return out


def values(model: DeviceModel, sampling: SyncSampling,
           frames: Mapping[int, bytes]) -> dict[str, int]:
    """The sampled objects by name, from one SYNC's TPDO frames (COB-ID -> data)."""
    got: dict[tuple[int, int], int] = {}
    for t in sampling.tpdos:
        data = frames.get(t.cob_id)
        if data is not None:
            got.update(t.decode(model, data))
    return {name: got[key] for name, key in OBJECTS.items() if key in got}
