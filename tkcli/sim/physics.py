"""The joint of a simulated actuator: one rotating inertia under the drive's torque.

J·θ̈ = τ_drive − b·θ̇ − Fc·sign(θ̇) − m·g·l·sin θ + τ_load, integrated with classic
Runge-Kutta (RK4) on the sim clock in steps of at most 1 ms (shorter when the gains are
stiff, so the integration stays accurate). Coulomb friction sticks: a joint at rest stays
at rest while the other torques do not overcome Fc; within a step the friction torque is
held, and a velocity that would change sign stops at zero instead.

The drive's torque in each mode (the firmware reference):
- impedance (0x20 via 0x2020): τ = Kp·(θ_ref − θ) − Kd·θ̇, saturated at ±τ_sat;
- position (8, CSP): a trapezoidal profile (profile velocity and acceleration of the model)
  from the present setpoint to the target position 0x607A, tracked by the drive's own
  position loop;
- velocity (9, CSV): the drive's velocity loop on the target velocity 0x60FF (rad/s);
- torque (10, CST): the target torque 0x6071 (per mille of rated), updated by the FOC loop
  at 400 Hz;
- Quick Stop Active: a braking torque against the velocity until the master disables.
Every mode is limited to the model's peak torque. A disabled drive holds nothing, and its
joint is taken to be at rest (held by its brake).

The targets are the CiA 402 objects 0x607A, 0x60FF, 0x6071 (the actuator's object
dictionary keeps them in SI, ``ActuatorState.target_*``), written over SDO or by RPDO.
"""

from __future__ import annotations

import math

from tkcli.device.physics import JointPhysics
from tkcli.sim.state import ActuatorState

MAX_STEP = 0.001  # s: integration at 1 kHz or finer
IMPEDANCE, POSITION, VELOCITY, TORQUE = 32, 8, 9, 10
_REST = 1e-9  # rad/s: below this a joint counts as at rest (Coulomb friction sticks)


def driven(a: ActuatorState) -> bool:
    """The drive applies torque: Operation Enabled, or braking in Quick Stop Active."""
    return a.drive_state in ("operation_enabled", "quick_stop_active")


def on_enable(a: ActuatorState) -> None:
    """Operation Enabled begins where the joint is: position mode holds the present angle
    (the setpoint and the target), so enabling never moves the joint by itself."""
    a.hold_position = a.position
    a.target_position = a.position
    a.setpoint_velocity = 0.0
    a.target_velocity = 0.0
    a.target_torque = 0.0


def _clamp(x: float, lim: float) -> float:
    return max(-lim, min(lim, x))


def _profile(a: ActuatorState, jp: JointPhysics, dt: float) -> None:
    """Move the position-mode setpoint one step along its trapezoidal profile."""
    x, v = a.hold_position, a.setpoint_velocity
    vmax, amax = jp.profile_velocity, jp.profile_acceleration
    dist = a.target_position - x
    if abs(dist) < 1e-12 and abs(v) < 1e-12:
        a.hold_position, a.setpoint_velocity = a.target_position, 0.0
        return
    direction = 1.0 if dist > 0 else -1.0
    stopping = v * v / (2.0 * amax)
    # accelerate (or cruise) toward the target, or decelerate to arrive at rest
    v_want = direction * vmax if v * direction <= 0 or abs(dist) > stopping else 0.0
    dv = _clamp(v_want - v, amax * dt)
    v += dv
    x += v * dt
    if (a.target_position - x) * direction <= 0 and abs(v) <= amax * dt * 2:
        x, v = a.target_position, 0.0
    a.hold_position, a.setpoint_velocity = x, v


def drive_torque(a: ActuatorState, jp: JointPhysics, theta: float, omega: float,
                 t: float) -> float:
    """The torque the drive applies at angle ``theta``, velocity ``omega``, sim time ``t``."""
    if a.drive_state == "quick_stop_active":
        tau = -jp.quick_stop_damping * omega
    else:
        mode = int(a.ram.get("control_mode", POSITION))
        if mode == IMPEDANCE:
            kp, kd = a.ram.get("kp", 0.0), a.ram.get("kd", 0.0)
            tau = kp * (a.ram.get("theta_ref", 0.0) - theta) - kd * omega
            tau = _clamp(tau, a.ram.get("tau_sat", 0.0))
        elif mode == POSITION:
            tau = jp.position_kp * (a.hold_position - theta) + \
                jp.position_kd * (a.setpoint_velocity - omega)
        elif mode == VELOCITY:
            tau = jp.velocity_kv * (a.target_velocity - omega)
        elif mode == TORQUE:
            tau = a.applied_torque
        else:
            tau = 0.0
    return _clamp(tau, jp.peak_torque)


def integrate(a: ActuatorState, jp: JointPhysics, t0: float, span: float,
              position_limit: float) -> float:
    """Run the joint for ``span`` seconds from sim time ``t0``; returns the mean of τ²
    over the time run (for the winding's heating). Stops early once the joint is past
    ``position_limit`` (the drive latches the position-limit fault)."""
    if span <= 0:
        return a.torque * a.torque
    h = _step(a, jp)
    steps = max(1, math.ceil(span / h - 1e-9))
    dt = span / steps
    sq = 0.0
    ran = 0.0
    torque_period = 1.0 / jp.torque_loop_hz if jp.torque_loop_hz > 0 else 0.0
    for i in range(steps):
        t = t0 + i * dt
        if torque_period and math.floor(t / torque_period) != a.torque_tick:
            # the FOC loop takes the new target torque once per period
            a.torque_tick = math.floor(t / torque_period)
            a.applied_torque = _clamp(a.target_torque, jp.peak_torque)
        elif not torque_period:
            a.applied_torque = _clamp(a.target_torque, jp.peak_torque)
        if int(a.ram.get("control_mode", POSITION)) == POSITION and a.enabled:
            _profile(a, jp, dt)
        tau = _rk4(a, jp, t, dt)
        sq += tau * tau * dt
        ran += dt
        if abs(a.position) > position_limit:
            break
    return sq / ran if ran else 0.0


def _step(a: ActuatorState, jp: JointPhysics) -> float:
    """At most 1 ms, and short enough for RK4 to be accurate with these gains."""
    kp = max(a.ram.get("kp", 0.0), jp.position_kp)
    kd = max(a.ram.get("kd", 0.0), jp.position_kd, jp.velocity_kv, jp.quick_stop_damping)
    rate = (kd + jp.viscous) / jp.inertia + math.sqrt(kp / jp.inertia)
    return min(MAX_STEP, 0.5 / rate) if rate > 0 else MAX_STEP


def _external(a: ActuatorState, jp: JointPhysics, theta: float) -> float:
    return a.load_torque - jp.gravity * math.sin(theta)


def _rk4(a: ActuatorState, jp: JointPhysics, t: float, dt: float) -> float:
    """One step; returns the drive torque at its start (what the joint reports)."""
    theta, omega = a.position, a.velocity
    tau0 = drive_torque(a, jp, theta, omega, t)
    if abs(omega) < _REST:
        # at rest: does the rest of the torque overcome static friction?
        push = tau0 + _external(a, jp, theta)
        if abs(push) <= jp.coulomb:
            a.velocity = 0.0
            a.torque = tau0
            return tau0
        sign = 1.0 if push > 0 else -1.0
    else:
        sign = 1.0 if omega > 0 else -1.0
    friction = jp.coulomb * sign

    def acc(th: float, om: float, tt: float) -> float:
        tau = drive_torque(a, jp, th, om, tt)
        return (tau + _external(a, jp, th) - jp.viscous * om - friction) / jp.inertia

    k1v = acc(theta, omega, t)
    k1x = omega
    k2v = acc(theta + 0.5 * dt * k1x, omega + 0.5 * dt * k1v, t + 0.5 * dt)
    k2x = omega + 0.5 * dt * k1v
    k3v = acc(theta + 0.5 * dt * k2x, omega + 0.5 * dt * k2v, t + 0.5 * dt)
    k3x = omega + 0.5 * dt * k2v
    k4v = acc(theta + dt * k3x, omega + dt * k3v, t + dt)
    k4x = omega + dt * k3v
    new_omega = omega + dt * (k1v + 2 * k2v + 2 * k3v + k4v) / 6.0
    new_theta = theta + dt * (k1x + 2 * k2x + 2 * k3x + k4x) / 6.0
    if jp.coulomb and new_omega * sign < 0:
        new_omega = 0.0  # friction stops the joint; it does not push it back
    a.position, a.velocity = new_theta, new_omega
    a.torque = tau0
    return tau0
