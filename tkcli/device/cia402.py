"""CiA 402 drive states: statusword patterns and the fault-reset controlwords."""

from __future__ import annotations

# state -> (mask, value) of the statusword (canopen-notes §3.2)
STATES: dict[str, tuple[int, int]] = {
    "not_ready": (0x4F, 0x00),
    "switch_on_disabled": (0x4F, 0x40),
    "ready_to_switch_on": (0x6F, 0x21),
    "switched_on": (0x6F, 0x23),
    "operation_enabled": (0x6F, 0x27),
    "quick_stop_active": (0x6F, 0x07),
    "fault_reaction_active": (0x4F, 0x0F),
    "fault": (0x4F, 0x08),
}
NAMES = {
    "not_ready": "Not Ready To Switch On",
    "switch_on_disabled": "Switch On Disabled",
    "ready_to_switch_on": "Ready To Switch On",
    "switched_on": "Switched On",
    "operation_enabled": "Operation Enabled",
    "quick_stop_active": "Quick Stop Active",
    "fault_reaction_active": "Fault Reaction Active",
    "fault": "Fault",
    "unknown": "Unknown",
}
FAULT_BIT = 0x0008
CW_CLEAR = 0x0000
# the commands of the transitions towards and away from Operation Enabled (canopen-notes
# §3.1); only `tune` sends the ones that enable
CW_SHUTDOWN = 0x0006  # -> Ready To Switch On
CW_SWITCH_ON = 0x0007  # -> Switched On (also: disable operation)
CW_ENABLE_OPERATION = 0x000F  # -> Operation Enabled
CW_QUICK_STOP = 0x0002  # Operation Enabled -> Quick Stop Active (the drive's controlled stop)
CW_DISABLE_VOLTAGE = 0x0000  # -> Switch On Disabled
# bits 7+4+3+1+0 per the TK firmware reference: the rising edge of bit 7 resets the fault
CW_FAULT_RESET = 0x009B


def decode_state(statusword: int) -> str:
    # fault patterns first: they share bits with the others
    for key in ("fault_reaction_active", "fault", "switch_on_disabled", "not_ready",
                "ready_to_switch_on", "switched_on", "operation_enabled", "quick_stop_active"):
        mask, value = STATES[key]
        if statusword & mask == value:
            return key
    return "unknown"


def encode_state(state: str) -> int:
    return STATES[state][1]


def is_faulted(statusword: int | None, last_fault: int | None) -> bool:
    """The CiA 402 statusword decides (its fault bit, FAULT and FAULT REACTION ACTIVE);
    without a readable statusword a non-zero 0x2040 does."""
    if statusword is not None:
        return bool(statusword & FAULT_BIT)
    return bool(last_fault)
