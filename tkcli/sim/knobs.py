"""The hidden state ``tkcli sim set`` can change: one table for the parser, the help, and
``sim status``.

Kept free of heavy imports: ``tkcli sim set -h`` builds its help from it.
"""

from __future__ import annotations

from dataclasses import dataclass

TRUE_WORDS = ("1", "true", "yes", "on")
FALSE_WORDS = ("0", "false", "no", "off")

# groups, in the order `sim set -h` lists them
PHYSICS = "physical state"
CAUSES = "fault causes and the drive"
BUS = "how the node behaves on the bus"
ONE_SHOT = "one-shot switches (each acts once, then clears itself)"
GROUPS = (PHYSICS, CAUSES, BUS, ONE_SHOT)


@dataclass(frozen=True)
class Knob:
    """One ``key=value`` of ``sim set``.

    ``kind`` is ``float`` (within ``lo``..``hi``), ``bool`` or ``choice`` (one of
    ``words``, the first the default); a bool knob may take extra ``words`` besides
    true/false (``mute=on-reset``). ``column`` knobs are columns of the
    ``sim status`` table; the others show in its knobs column when not at their default.
    """

    kind: str
    group: str
    help: str
    lo: float = 0.0
    hi: float = 0.0
    words: tuple[str, ...] = ()
    column: bool = False

    @property
    def syntax(self) -> str:
        if self.kind == "float":
            return f"{self.lo:g}..{self.hi:g}"
        if self.kind == "choice":
            return "|".join(self.words)
        return "|".join(("true", "false", *self.words))


KNOBS: dict[str, Knob] = {
    "winding_temp": Knob("float", PHYSICS, "motor winding temperature, °C (over 85: "
                         "over-temperature)", -40, 200, column=True),
    "housing_temp": Knob("float", PHYSICS, "housing temperature, °C", -40, 200, column=True),
    "ambient_temp": Knob("float", PHYSICS, "ambient temperature the joint cools to, °C",
                         -40, 80),
    "supply_voltage": Knob("float", PHYSICS, "supply voltage, V (allowed 36-56)", 0, 100,
                           column=True),
    "position": Knob("float", PHYSICS, "joint position, rad (beyond ±π: position limit)",
                     -10, 10, column=True),
    "load_torque": Knob("float", PHYSICS, "external torque on the output, Nm (an enabled "
                        "joint holds it and its winding heats)", -200, 200),
    "overcurrent": Knob("bool", CAUSES, "true: phase current above the rated peak "
                        "(over-current)"),
    "encoder_ok": Knob("bool", CAUSES, "false: the encoder is broken or unplugged (encoder "
                       "fault, also after a power-cycle); lost: its link is lost until the "
                       "next power-cycle (what `sim inject encoder` sets)", words=("lost",)),
    "enabled": Knob("bool", CAUSES, "true: the drive in Operation Enabled, as if a "
                    "controller had enabled it (not in FAULT) and kept commanding it "
                    "(controller=true, unless given); false: disabled"),
    "controller": Knob("bool", CAUSES, "true: an external master commands the enabled drive "
                       "every cycle, so its fieldbus watchdog stays fed; false: nobody does "
                       "(an enabled drive latches 0x5000 500 ms after its last command: a "
                       "controlword write or an RPDO)"),
    "powered": Knob("bool", BUS, "false: switched off (silent); true: on again, without "
                    "the reboot of sim power-cycle"),
    "latency_ms": Knob("float", BUS, "delay before each SDO answer, ms", 0, 1000),
    "mute": Knob("bool", BUS, "true: sends nothing; on-reset: goes silent at its next "
                 "reset", words=("on-reset",)),
    "garble": Knob("bool", BUS, "true: every SDO answer has an invalid command byte"),
    "malformed": Knob("bool", BUS, "true: every SDO answer is a 2-byte frame; next: only "
                      "the next one", words=("next",)),
    "has_history_object": Knob("bool", BUS, "false: firmware without 0x1003 (abort "
                               "0x06020000)"),
    "emcy_form": Knob("choice", BUS, "standard: EMCY, 0x603F and 0x1003 carry the CiA "
                      "301/402 code of the cause, the TK fault code beside it; tk: firmware "
                      "that puts the TK code itself there; bare: the CiA code alone",
                      words=("standard", "tk", "bare")),
    "load_resets_id": Knob("bool", BUS, "true: firmware whose 0x1011 'load' also restores "
                           "node ID (1) and bitrate (1M) at the next reset"),
    "refuse_next_save": Knob("bool", ONE_SHOT, "true: the next 0x1010 'save' is refused "
                             "(abort 0x06060000, nothing stored); silent: it is stored "
                             "but its answer is lost", words=("silent",)),
    "ignore_next_write": Knob("bool", ONE_SHOT, "true: the next SDO download (other than "
                              "save and restore) is confirmed but not taken"),
    "drop_next_nmt": Knob("bool", ONE_SHOT, "true: the next NMT command that reaches the "
                          "node (its own or a broadcast) is lost"),
    "reboot_mid_transfer": Knob("bool", ONE_SHOT, "true: in the next segmented SDO "
                                "transfer the node reboots (boot-up, RAM from EEPROM) "
                                "instead of answering the first segment"),
}

# saved parameters: `sim set` writes RAM and EEPROM at once and they are active at once
# (unlike an SDO write, which waits for a save and a reset)
SAVED = ("node_id", "baud", "kp", "kd", "theta_ref", "tau_sat", "control_mode", "heartbeat")


def help_text(width: int = 88) -> str:
    """The key list of ``sim set -h`` (click verbatim blocks, one per group)."""
    import textwrap

    column = max(len(f"{k}={v.syntax}") for k, v in KNOBS.items())
    blocks = []
    for group in GROUPS:
        lines = ["\b", f"{group[:1].upper()}{group[1:]}:"]
        for key, knob in KNOBS.items():
            if knob.group == group:
                lines += textwrap.wrap(knob.help, width, break_on_hyphens=False,
                                       initial_indent=f"  {f'{key}={knob.syntax}':<{column}}  ",
                                       subsequent_indent=" " * (column + 4))
        blocks.append("\n".join(lines))
    blocks.append("\b\nSaved parameters (RAM and EEPROM at once, active at once):\n  "
                  + ", ".join(SAVED))
    return "\n\n".join(blocks)
