"""A whole-bus job's bus time beside its floor (DESIGN §11).

The floor is what the bus physically allows for the job's own exchange: the wire time of
every frame the job sent and every SDO answer it received (stuff bits counted, at the
bus bitrate), plus the protocol waits it cannot avoid (the listen windows for late and
second answers). The bus time is the span from the job's first frame to its last.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from tkcli.link import Link


@dataclass(frozen=True)
class BusTime:
    bitrate: int | None
    frames: int
    bits: int
    waits_s: float
    elapsed_s: float

    @property
    def wire_s(self) -> float | None:
        return self.bits / self.bitrate if self.bitrate else None

    @property
    def floor_s(self) -> float | None:
        wire = self.wire_s
        return None if wire is None else wire + self.waits_s

    @property
    def ratio(self) -> float | None:
        floor = self.floor_s
        return None if not floor else self.elapsed_s / floor

    def as_dict(self) -> dict[str, Any]:
        def r(v: float | None, digits: int = 6) -> float | None:
            return None if v is None else round(v, digits)

        return {"bitrate": self.bitrate, "frames": self.frames, "bits": self.bits,
                "wire_s": r(self.wire_s), "waits_s": r(self.waits_s),
                "floor_s": r(self.floor_s), "bus_time_s": r(self.elapsed_s),
                "ratio": r(self.ratio, 3)}

    def text(self) -> str:
        floor = self.floor_s
        if floor is None:
            return f"bus time {self.elapsed_s * 1000:.0f} ms ({self.frames} frames)"
        return (f"bus time {self.elapsed_s * 1000:.0f} ms, floor {floor * 1000:.0f} ms "
                f"({self.ratio or 0:.2f}x; {self.frames} frames)")


def of(link: Link) -> BusTime:
    """The bus time of everything the link did since it was opened (or its meter reset)."""
    m = link.meter
    return BusTime(link.bitrate, m.frames, m.bits, m.waits_s, m.elapsed_s)
