"""The drive side of the virtual actuator: CiA 402 state machine, faults, heat.

Pure functions on :class:`ActuatorState`; the bench calls them and sends the frames. The
joint's mechanics and the drive's torque per mode are in :mod:`tkcli.sim.physics`.
"""

from __future__ import annotations

import math

from tkcli.device.cia402 import encode_state
from tkcli.device.model import ActuatorModel, DeviceModel
from tkcli.device.physics import JointPhysics, physics_of
from tkcli.sim import causes, physics
from tkcli.sim.state import ActuatorState

# the SDO writes that count as a command (feed the watchdog, reset a timeout fault): the
# controlword only; a received RPDO counts too (tkcli.sim.pdo). SDO parameter writes, SYNC
# and heartbeats do not (DESIGN §8)
COMMAND_OBJECTS = {0x6040}
FIELDBUS_TIMEOUT = 0x5000
MAX_SIMULATED_GAP = 5.0  # beyond this, a disabled joint is at rest and only cools


def statusword(a: ActuatorState) -> int:
    sw = encode_state(a.drive_state) | 0x0200  # bit 9: remote
    if a.drive_state in ("ready_to_switch_on", "switched_on", "operation_enabled",
                         "quick_stop_active"):
        sw |= 0x0010  # voltage enabled
    return sw


def on_controlword(a: ActuatorState, model: DeviceModel, cw: int) -> None:
    """Apply a controlword write: the transitions of CiA 402 (fault reset on a rising edge)."""
    prev, a.controlword = a.controlword, cw
    s = a.drive_state
    _transition(a, model, cw, prev, s)
    if s != "operation_enabled" and a.enabled:
        a.controller = False  # the master that enabled it commands it from now on


def _transition(a: ActuatorState, model: DeviceModel, cw: int, prev: int, s: str) -> None:
    if s == "fault":
        if cw & 0x80 and not prev & 0x80:
            if cause_present(a, model, a.fault):
                return  # re-latches at once: the cause is still there
            clear_fault(a)
        return
    if cw & 0x80:
        return  # fault reset outside FAULT does nothing
    disable_voltage = not cw & 0x02
    quick_stop = (cw & 0x06) == 0x02
    shutdown = (cw & 0x87) == 0x06
    switch_on = (cw & 0x8F) == 0x07
    enable = (cw & 0x8F) == 0x0F
    if disable_voltage:
        a.drive_state = "switch_on_disabled"
    elif s == "switch_on_disabled":
        if shutdown:
            a.drive_state = "ready_to_switch_on"
    elif s == "ready_to_switch_on":
        if quick_stop:
            a.drive_state = "switch_on_disabled"
        elif switch_on:
            a.drive_state = "switched_on"
        elif enable:
            enable_drive(a)
    elif s == "switched_on":
        if quick_stop:
            a.drive_state = "switch_on_disabled"
        elif shutdown:
            a.drive_state = "ready_to_switch_on"
        elif enable:
            enable_drive(a)
    elif s == "operation_enabled":
        if quick_stop:
            a.drive_state = "quick_stop_active"
        elif shutdown:
            a.drive_state = "ready_to_switch_on"
        elif switch_on:
            a.drive_state = "switched_on"
    elif s == "quick_stop_active" and enable:
        enable_drive(a)


def enable_drive(a: ActuatorState) -> None:
    if a.drive_state != "operation_enabled":
        a.enable_count += 1  # transitions into Operation Enabled (DESIGN §7: who enabled?)
        if a.drive_state != "quick_stop_active":
            physics.on_enable(a)
    a.drive_state = "operation_enabled"


def disable_drive(a: ActuatorState) -> None:
    if a.drive_state != "fault":
        a.drive_state = "switch_on_disabled"


def latch(a: ActuatorState, model: DeviceModel, code: int) -> bool:
    """Latch ``code`` into FAULT; True if it is new (the bench then sends the EMCY)."""
    if a.drive_state == "fault" and a.fault == code:
        return False
    a.drive_state = "fault"
    a.fault = code
    a.error_register = model.fault(code).error_register or 0x01
    a.history.insert(0, code)
    del a.history[8:]
    a.torque = 0.0
    return True


def clear_fault(a: ActuatorState) -> None:
    a.drive_state = "switch_on_disabled"
    a.fault = 0
    a.error_register = 0


def cause_present(a: ActuatorState, model: DeviceModel, code: int) -> bool:
    return code in active_causes(a, model)


def active_causes(a: ActuatorState, model: DeviceModel) -> list[int]:
    """The fault codes whose modelled cause is present now."""
    lim = model.limits
    causes: list[int] = []
    if a.winding_temp > lim["over_temperature_c"]:
        causes.append(0x1000)
    if a.supply_voltage > lim["over_voltage_v"]:
        causes.append(0x2000)
    if a.supply_voltage < lim["under_voltage_v"]:
        causes.append(0x2001)
    if a.overcurrent:
        causes.append(0x3000)
    if a.encoder_ok is not True:
        causes.append(0x4000)
    if abs(a.position) > lim["position_limit_rad"]:
        causes.append(0x6000)
    return causes


def on_command(a: ActuatorState, now: float) -> None:
    """A valid command arrived: feed the watchdog; it also resets a fieldbus-timeout fault."""
    a.last_command = now
    if a.drive_state == "fault" and a.fault == FIELDBUS_TIMEOUT:
        clear_fault(a)


def advance(a: ActuatorState, model: DeviceModel, t0: float, t1: float) -> list[int]:
    """Run the joint from sim time t0 to t1; returns newly latched fault codes."""
    new: list[int] = []
    for entry in list(a.pending_faults):
        due, code = entry[0], int(entry[1])
        if due <= t1:
            a.pending_faults.remove(entry)
            if len(entry) > 2 and entry[2]:
                causes.set_cause(a, model, code)  # the cause, which latches the fault
            if latch(a, model, code):
                new.append(code)
    gap = t1 - t0
    if gap <= 0 or not a.powered or a.kind != "tk":
        return new
    m = model.model_for(a.product_code)
    data = m.data if m else {}
    tau_th = float(data.get("thermal_time_constant_s", 240.0))
    if not physics.driven(a):
        a.velocity = 0.0
        a.torque = 0.0
        _cool(a, gap, tau_th)
    else:
        jp = _physics(m)
        r_th = float(data.get("thermal_resistance_c_per_w", 0.6))
        loss = float(data.get("copper_loss_w_per_nm2", 0.02))
        span = min(gap, MAX_SIMULATED_GAP)
        tau_sq = physics.integrate(a, jp, t0, span, model.limits["position_limit_rad"])
        target = a.ambient_temp + loss * tau_sq * r_th
        a.winding_temp = target + (a.winding_temp - target) * math.exp(-span / tau_th)
        if gap > span:
            # beyond the simulated span the joint is settled: the winding heats (or
            # cools) toward the steady state of the holding torque, so a long
            # `sim advance` of a loaded joint ends in over-temperature
            target = a.ambient_temp + loss * a.torque * a.torque * r_th
            k = math.exp(-(gap - span) / tau_th)
            a.winding_temp = target + (a.winding_temp - target) * k
        a.housing_temp += (a.winding_temp - a.housing_temp) * min(1.0, gap / (4 * tau_th))
        # the fieldbus watchdog runs while the drive is enabled, in any NMT state
        if a.controller:
            a.last_command = t1
        elif t1 - a.last_command > model.limits["fieldbus_timeout_s"] \
                and latch(a, model, FIELDBUS_TIMEOUT):
            new.append(FIELDBUS_TIMEOUT)
    return new + latch_causes(a, model)


def latch_causes(a: ActuatorState, model: DeviceModel) -> list[int]:
    """Latch the fault of a cause that is present (the first, unless already in FAULT)."""
    if not a.powered or a.kind != "tk":
        return []
    new: list[int] = []
    for code in active_causes(a, model):
        if a.drive_state != "fault" and latch(a, model, code):
            new.append(code)
    return new


def _cool(a: ActuatorState, gap: float, tau_th: float) -> None:
    k = math.exp(-gap / tau_th)
    a.winding_temp = a.ambient_temp + (a.winding_temp - a.ambient_temp) * k
    kh = math.exp(-gap / (2 * tau_th))
    a.housing_temp = a.ambient_temp + (a.housing_temp - a.ambient_temp) * kh


_FALLBACK = {"inertia_kg_m2": 0.05, "viscous_friction_nm_s_per_rad": 0.2}


_CACHE: dict[int, tuple[ActuatorModel | None, JointPhysics]] = {}


def _physics(m: ActuatorModel | None) -> JointPhysics:
    """The model's mechanics; an actuator without a usable model file gets a generic
    joint (the sim must run whatever the files say)."""
    hit = _CACHE.get(id(m))
    if hit is not None and hit[0] is m:
        return hit[1]
    try:
        jp = physics_of(m)
    except ValueError:
        jp = None
    if jp is None:
        rated = m.rated_torque_nm if m is not None else 80.0
        jp = physics_of(ActuatorModel("generic", 0, rated, _FALLBACK))
    assert jp is not None
    _CACHE[id(m)] = (m, jp)
    return jp
