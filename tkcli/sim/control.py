"""What ``tkcli sim`` does to a bench: init, set, inject, power-cycle, advance the clock."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from tkcli.device.model import DeviceModel
from tkcli.errors import UsageError
from tkcli.sim import drive
from tkcli.sim.actuator import power_cycle_state
from tkcli.sim.state import (
    FACTORY_NODE_ID,
    ActuatorState,
    BenchState,
    new_actuator,
    new_bench,
)


def init_bench(model: DeviceModel, nodes: list[int], bitrate: int, factory: int | None,
               generic: list[int], duplicate: list[int], clock: str = "session") \
        -> BenchState:
    ids = [FACTORY_NODE_ID] * factory if factory else list(nodes)
    bench = new_bench(model, ids, bitrate, generic)
    baud = next(i for i, r in model.baud_table.items() if r == bitrate)
    for nid in duplicate:
        bench.actuators.append(new_actuator(model, len(bench.actuators), nid, baud))
    bench.clock = clock
    bench.sim_time = time.time() if clock == "wall" else 0.0
    return bench


def select(bench: BenchState, nodes: list[int] | None) -> list[ActuatorState]:
    """Actuators by active node ID (None = all); an ID nobody has is an error."""
    if nodes is None:
        return list(bench.actuators)
    chosen = [a for a in bench.actuators if a.node_id in nodes]
    missing = sorted(set(nodes) - {a.node_id for a in chosen})
    if missing:
        have = sorted({a.node_id for a in bench.actuators})
        raise UsageError(f"no simulated actuator at node ID {', '.join(map(str, missing))}; "
                         f"the bench has {', '.join(map(str, have))}")
    return chosen


def _bool(key: str, text: str) -> bool:
    t = text.strip().lower()
    if t in ("1", "true", "yes", "on"):
        return True
    if t in ("0", "false", "no", "off"):
        return False
    raise UsageError(f"{key}={text!r}: use true or false")


def _float(key: str, text: str, lo: float, hi: float) -> float:
    try:
        v = float(text)
    except ValueError:
        raise UsageError(f"{key}={text!r} is not a number; allowed: {lo:g} to {hi:g}") from None
    if not lo <= v <= hi:
        raise UsageError(f"{key}={text} is out of range; allowed: {lo:g} to {hi:g}")
    return v


@dataclass(frozen=True)
class Knob:
    kind: str
    lo: float = 0.0
    hi: float = 0.0
    help: str = ""


KNOBS: dict[str, Knob] = {
    "winding_temp": Knob("float", -40, 200, "motor winding temperature, °C"),
    "housing_temp": Knob("float", -40, 200, "housing temperature, °C"),
    "ambient_temp": Knob("float", -40, 80, "ambient temperature the joint cools to, °C"),
    "supply_voltage": Knob("float", 0, 100, "supply voltage, V"),
    "position": Knob("float", -10, 10, "joint position, rad"),
    "load_torque": Knob("float", -200, 200, "external torque on the output, Nm "
                        "(an enabled joint holds it and its winding heats)"),
    "latency_ms": Knob("float", 0, 1000, "delay before each SDO answer, ms"),
    "mute": Knob("mute", help="true: sends nothing; on-reset: goes silent at the next reset"),
    "garble": Knob("bool", help="answers with an invalid SDO command byte"),
    "enabled": Knob("bool", help="drive in Operation Enabled (as if a controller enabled it)"),
    "encoder_ok": Knob("bool", help="false: encoder communication lost"),
    "overcurrent": Knob("bool", help="true: phase current above the rated peak"),
    "powered": Knob("bool", help="false: switched off (silent)"),
    "has_history_object": Knob("bool", help="false: firmware without 0x1003"),
    "refuse_next_save": Knob("save", help="true: the next 0x1010 'save' fails (abort "
                                          "0x06060000); silent: it stores, its answer is lost"),
    "ignore_next_write": Knob("bool", help="the next write is confirmed but not taken"),
    "drop_next_nmt": Knob("bool", help="the next NMT command to the node is lost"),
    "malformed": Knob("malformed", help="true: every SDO answer is a 2-byte frame; next: "
                                        "only the next one"),
    "reboot_mid_transfer": Knob("bool", help="the next segmented SDO transfer: the node "
                                             "reboots after its first frame"),
}


def set_values(model: DeviceModel, targets: list[ActuatorState], assignments: list[str],
               now: float) -> list[str]:
    """Apply ``key=value`` to each target; returns the applied pairs (validated first)."""
    parsed: list[tuple[str, Any]] = []
    for item in assignments:
        key, sep, text = item.partition("=")
        key = key.strip().lower().replace("-", "_")
        if not sep:
            raise UsageError(f"{item!r} is not key=value")
        if key in KNOBS:
            k = KNOBS[key]
            if k.kind == "float":
                parsed.append((key, _float(key, text, k.lo, k.hi)))
            elif k.kind == "mute":
                parsed.append((key, "on-reset" if text.strip().lower() == "on-reset"
                               else _bool(key, text)))
            elif k.kind == "save":
                parsed.append((key, "silent" if text.strip().lower() == "silent"
                               else _bool(key, text)))
            elif k.kind == "malformed":
                parsed.append((key, "next" if text.strip().lower() == "next"
                               else _bool(key, text)))
            else:
                parsed.append((key, _bool(key, text)))
        elif key in ("node_id", "baud", "kp", "kd", "theta_ref", "tau_sat", "control_mode",
                     "heartbeat"):
            parsed.append((key, float(model.parse_value(model.param(key), text))))  # type: ignore[arg-type]
        else:
            known = sorted([*KNOBS, "node_id", "baud", "kp", "kd", "theta_ref", "tau_sat",
                            "control_mode", "heartbeat"])
            raise UsageError(f"unknown sim key {key!r}; known: {', '.join(known)}")
    for a in targets:
        for key, value in parsed:
            if key == "enabled":
                if value and a.drive_state != "fault":
                    drive.enable_drive(a)
                    a.last_command = now
                elif not value:
                    drive.disable_drive(a)
            elif key in KNOBS:
                setattr(a, key, value)
            else:
                a.ram[key] = value
                a.eeprom[key] = value
                if key == "node_id":
                    a.node_id = int(value)
                if key == "baud":
                    a.baud = int(value)
    return [f"{k}={v}" for k, v in parsed]


def inject(model: DeviceModel, targets: list[ActuatorState], code: int) -> None:
    for a in targets:
        drive.latch(a, model, code)


def power_cycle(model: DeviceModel, bench: BenchState, targets: list[ActuatorState]) -> None:
    for a in targets:
        power_cycle_state(a, model)
        a.last_command = bench.sim_time


def now(bench: BenchState) -> float:
    """Simulated time now, outside a running bench."""
    return time.time() + bench.clock_offset if bench.clock == "wall" else bench.sim_time


def catch_up(model: DeviceModel, bench: BenchState, until: float | None = None) -> None:
    """Let simulated time pass up to ``until`` (default: now): cooling, timeouts, faults."""
    t1 = now(bench) if until is None else until
    # a session clock starts at 0.0, which is a real time (not "unset" as on a wall clock)
    t0 = bench.sim_time if bench.sim_time or bench.clock == "session" else t1
    for a in bench.actuators:
        drive.advance(a, model, t0, t1)
    bench.sim_time = t1


def advance(model: DeviceModel, bench: BenchState, seconds: float) -> None:
    catch_up(model, bench)
    if bench.clock == "wall":
        bench.clock_offset += seconds
    catch_up(model, bench, bench.sim_time + seconds)
