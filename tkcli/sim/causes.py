"""The physical cause of each TK fault, as `sim inject` sets it (DESIGN §8).

A fault injected by name sets its cause, and the cause latches the fault, so that clearing
it behaves as the reference's recovery column says: an over-temperature clears once the
winding has cooled below 85 °C, a supply fault once the supply is back within 36-56 V
(`sim set N supply_voltage=48`), an over-current once the current is down
(`sim set N overcurrent=false`), an encoder fault only after a power-cycle, a position
limit once the joint is back within ±π (`sim set N position=0`). A fieldbus timeout has no
lasting cause (the next command resets it), nor has a code outside the table: those, and
every fault injected with ``--latch-only``, latch the bare code.
"""

from __future__ import annotations

import math

from tkcli.device.model import DeviceModel
from tkcli.sim.state import ActuatorState

OVER_TEMPERATURE, OVER_VOLTAGE, UNDER_VOLTAGE = 0x1000, 0x2000, 0x2001
OVER_CURRENT, ENCODER, POSITION_LIMIT = 0x3000, 0x4000, 0x6000
# how far past its limit an injected cause is set
MARGIN_C, MARGIN_V, MARGIN_RAD = 5.0, 6.0, 0.1


def has_cause(code: int) -> bool:
    """Whether injecting ``code`` by name sets a physical cause."""
    return code in (OVER_TEMPERATURE, OVER_VOLTAGE, UNDER_VOLTAGE, OVER_CURRENT, ENCODER,
                    POSITION_LIMIT)


def set_cause(a: ActuatorState, model: DeviceModel, code: int) -> None:
    """Make the cause of ``code`` present (a cause already past its limit stays)."""
    lim = model.limits
    if code == OVER_TEMPERATURE:
        a.winding_temp = max(a.winding_temp, lim["over_temperature_c"] + MARGIN_C)
    elif code == OVER_VOLTAGE:
        a.supply_voltage = max(a.supply_voltage, lim["over_voltage_v"] + MARGIN_V)
    elif code == UNDER_VOLTAGE:
        a.supply_voltage = min(a.supply_voltage, lim["under_voltage_v"] - MARGIN_V)
    elif code == OVER_CURRENT:
        a.overcurrent = True
    elif code == ENCODER:
        if a.encoder_ok is True:
            a.encoder_ok = "lost"  # a power-cycle re-establishes the link
    elif code == POSITION_LIMIT:
        beyond = lim["position_limit_rad"] + MARGIN_RAD
        if abs(a.position) <= lim["position_limit_rad"]:
            a.position = math.copysign(beyond, a.position or 1.0)
        a.velocity = 0.0


def setting(model: DeviceModel, code: int) -> str | None:
    """The cause of ``code`` as `sim set` spells it (None: no lasting cause)."""
    lim = model.limits
    texts = {
        OVER_TEMPERATURE: f"winding_temp={lim['over_temperature_c'] + MARGIN_C:g}",
        OVER_VOLTAGE: f"supply_voltage={lim['over_voltage_v'] + MARGIN_V:g}",
        UNDER_VOLTAGE: f"supply_voltage={lim['under_voltage_v'] - MARGIN_V:g}",
        OVER_CURRENT: "overcurrent=true",
        ENCODER: "encoder_ok=lost",
        POSITION_LIMIT: f"position={lim['position_limit_rad'] + MARGIN_RAD:.3f}",
    }
    return texts.get(code)


def remedy(code: int, nodes: str = "NODES") -> str | None:
    """What removes the cause in the sim, so that `faults --clear` can clear it."""
    return {
        OVER_TEMPERATURE: "the winding cools below the limit in well under a minute of "
                          "simulated time (tkcli sim advance 60)",
        OVER_VOLTAGE: f"tkcli sim set {nodes} supply_voltage=48",
        UNDER_VOLTAGE: f"tkcli sim set {nodes} supply_voltage=48",
        OVER_CURRENT: f"tkcli sim set {nodes} overcurrent=false",
        ENCODER: f"tkcli sim power-cycle {nodes}",
        POSITION_LIMIT: f"tkcli sim set {nodes} position=0",
    }.get(code)
