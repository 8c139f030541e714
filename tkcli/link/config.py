"""How to reach the bus: python-can's vocabulary plus ``sim``."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from tkcli.device.model import format_bitrate

DEFAULT_TIMEOUT = 0.3


@dataclass(frozen=True)
class BusConfig:
    """A resolved bus choice. ``interface`` None means: ask python-can's own configuration."""

    interface: str | None
    channel: str | None = None
    bitrate: int | None = None
    timeout: float = DEFAULT_TIMEOUT
    simulated: bool = False
    # seconds to wait for scan answers; None = derive from the bitrate
    scan_window: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def describe(self) -> str:
        rate = f" @ {format_bitrate(self.bitrate)}bit/s" if self.bitrate else ""
        if self.simulated:
            # a named bus of the bench is on channel BASE/NAME (tkcli.sim.buses)
            bus = f" bus {self.channel.rsplit('/', 1)[1]}" \
                if self.channel and "/" in self.channel else ""
            return f"sim{bus} (simulated actuators{rate})"
        chan = f" {self.channel}" if self.channel else ""
        return f"{self.interface}{chan}{rate}"

    def with_bitrate(self, bitrate: int) -> BusConfig:
        return BusConfig(self.interface, self.channel, bitrate, self.timeout, self.simulated,
                         self.scan_window, dict(self.extra))
