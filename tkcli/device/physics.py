"""The mechanics of one actuator model, from its model file (DESIGN §8, §14).

The sim integrates them; ``tune`` predicts the step response from the same numbers, so a
model file that describes real hardware makes both the prediction and the sim honest.

Model-file keys (SI units; the ones without a default are needed for ``tune``)::

    "inertia_kg_m2": 0.05,                    # output inertia (rotor reflected + flange)
    "viscous_friction_nm_s_per_rad": 0.2,     # b: friction torque per rad/s
    "coulomb_friction_nm": 0.15,              # Fc: friction that opposes any motion
    "rated_torque_nm": 80.0,                  # the τ_sat ceiling (0x2013)
    "peak_torque_nm": 160.0,                  # what the motor can give, in every mode
    "load": {"inertia_kg_m2": 0.0, "gravity_nm": 0.0},   # optional; gravity: m·g·l of a
                                              # pendulum hanging at θ = 0, torque −m·g·l·sin θ
    "position_kp_nm_per_rad": 400.0,          # the drive's own loops in position mode (8),
    "position_kd_nm_s_per_rad": 12.0,         # velocity mode (9) and quick stop
    "profile_velocity_rad_s": 3.0,            # trapezoidal profile of position mode
    "profile_acceleration_rad_s2": 30.0,
    "velocity_kv_nm_s_per_rad": 5.0,
    "torque_loop_hz": 400.0,                  # torque mode: the FOC loop's update rate
    "quick_stop_damping_nm_s_per_rad": 10.0,  # braking torque per rad/s in Quick Stop Active
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from tkcli.device.model import ActuatorModel

# a model file without the drive's own loop gains gets these (per unit of output inertia,
# so a small joint gets small gains): bandwidths of about 90 rad/s position, 100 rad/s velocity
_POSITION_KP_PER_J = 8000.0
_POSITION_KD_PER_J = 240.0
_VELOCITY_KV_PER_J = 100.0
_QUICK_STOP_PER_J = 200.0


@dataclass(frozen=True)
class JointPhysics:
    """One joint's mechanics and its drive's internal loops."""

    inertia: float  # kg·m², output inertia plus the load's
    viscous: float  # Nm·s/rad
    coulomb: float  # Nm
    rated_torque: float  # Nm
    peak_torque: float  # Nm
    load_inertia: float = 0.0  # kg·m² (included in ``inertia``)
    gravity: float = 0.0  # Nm: m·g·l of the load
    position_kp: float = 400.0
    position_kd: float = 12.0
    profile_velocity: float = 3.0
    profile_acceleration: float = 30.0
    velocity_kv: float = 5.0
    torque_loop_hz: float = 400.0
    quick_stop_damping: float = 10.0

    @property
    def linear(self) -> bool:
        """No Coulomb friction and no gravity load: a step response is second order."""
        return self.coulomb == 0.0 and self.gravity == 0.0

    def nonlinear_reasons(self) -> list[str]:
        out = []
        if self.coulomb:
            out.append(f"Coulomb friction {self.coulomb:g} Nm")
        if self.gravity:
            out.append(f"gravity load {self.gravity:g} Nm")
        return out

    def natural_frequency(self, kp: float) -> float:
        """ωn = √(Kp/J), rad/s."""
        return math.sqrt(kp / self.inertia) if kp > 0 else 0.0

    def damping_ratio(self, kp: float, kd: float) -> float:
        """ζ = (Kd + b) / (2·√(Kp·J))."""
        if kp <= 0:
            return math.inf
        return (kd + self.viscous) / (2.0 * math.sqrt(kp * self.inertia))


def _number(data: dict[str, Any], key: str, default: float | None = None) -> float | None:
    v = data.get(key, default)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
        raise ValueError(f"{key}: {v!r} is not a finite number >= 0")
    return float(v)


def physics_of(model: ActuatorModel | None) -> JointPhysics | None:
    """The mechanics of ``model``, or None when its file does not describe them (no
    inertia): then ``tune`` cannot predict, and says so. ValueError on a bad value."""
    if model is None:
        return None
    data = model.data
    inertia = _number(data, "inertia_kg_m2")
    if not inertia:
        return None
    load = data.get("load") or {}
    if not isinstance(load, dict):
        raise ValueError(f"load: {load!r} is not an object")
    load_inertia = _number(load, "inertia_kg_m2", 0.0) or 0.0
    j = inertia + load_inertia
    # the 0.1 model files called the viscous friction "damping"
    viscous = _number(data, "viscous_friction_nm_s_per_rad",
                      _number(data, "damping_nm_s_per_rad", 0.0)) or 0.0
    rated = model.rated_torque_nm
    peak = _number(data, "peak_torque_nm", 2.0 * rated) or 2.0 * rated

    def gain(key: str, per_j: float) -> float:
        v = _number(data, key)
        return v if v is not None else per_j * j

    return JointPhysics(
        inertia=j, viscous=viscous,
        coulomb=_number(data, "coulomb_friction_nm", 0.0) or 0.0,
        rated_torque=rated, peak_torque=max(peak, rated),
        load_inertia=load_inertia, gravity=_number(load, "gravity_nm", 0.0) or 0.0,
        position_kp=gain("position_kp_nm_per_rad", _POSITION_KP_PER_J),
        position_kd=gain("position_kd_nm_s_per_rad", _POSITION_KD_PER_J),
        profile_velocity=_number(data, "profile_velocity_rad_s", 3.0) or 3.0,
        profile_acceleration=_number(data, "profile_acceleration_rad_s2", 30.0) or 30.0,
        velocity_kv=gain("velocity_kv_nm_s_per_rad", _VELOCITY_KV_PER_J),
        torque_loop_hz=_number(data, "torque_loop_hz", 400.0) or 400.0,
        quick_stop_damping=gain("quick_stop_damping_nm_s_per_rad", _QUICK_STOP_PER_J),
    )
