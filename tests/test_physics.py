"""The joint of a simulated actuator (DESIGN §8): mechanics per model file, the drive's
torque in each mode of the firmware reference, Coulomb friction, quick stop, the enable
counter. Commands go over the bus (the library's link: SDO to 0x6040, 0x2020, the
targets); simulated time passes with `sim advance`, so nothing here waits for time.
"""

from __future__ import annotations

import math
import struct

import pytest
from conftest import Sim

from tkcli.device.model import ActuatorModel, load_model
from tkcli.device.physics import physics_of

MODEL = load_model(None)
A80 = MODEL.models[0x0000A080]  # nodes 1-3 of the default bench
A40 = MODEL.models[0x0000A040]  # nodes 4-6


def _enable(sim: Sim, node: int, mode: int) -> None:
    """The mode, then Shutdown, Switch On, Enable Operation (as a CiA 402 master does);
    enabling holds the joint where it is (targets: the present angle, no speed, no
    torque), so targets are written afterwards. `controller=true`: a master commands the
    drive every cycle meanwhile, so its fieldbus watchdog stays fed while time passes."""
    with sim.link() as link:
        link.write(node, MODEL.param("control_mode"), mode)
        for cw in (0x06, 0x07, 0x0F):
            link.write(node, MODEL.param("controlword"), cw)
    sim.set(node, "controller=true")  # (a controlword write makes it this master's again)


def _target(sim: Sim, node: int, index: int, data: bytes) -> None:
    with sim.link() as link:
        link.download(node, index, 0, data)


def _cw(sim: Sim, node: int, value: int) -> None:
    with sim.link() as link:
        link.write(node, MODEL.param("controlword"), value)
    sim.set(node, "controller=true")


def _advance(sim: Sim, seconds: float) -> None:
    assert sim.sim("advance", str(seconds)).exit_code == 0


def _counts(rad: float) -> bytes:
    return struct.pack("<i", A80.position_from_si(rad))


def test_model_files_describe_the_mechanics() -> None:
    for m in (A80, A40):
        jp = physics_of(m)
        assert jp is not None
        assert jp.inertia > 0 and jp.viscous > 0 and jp.coulomb > 0
        assert jp.peak_torque > jp.rated_torque == m.rated_torque_nm
        assert not jp.linear and jp.nonlinear_reasons() == [f"Coulomb friction {jp.coulomb:g} Nm"]
    load = dict(A80.data, load={"inertia_kg_m2": 0.1, "gravity_nm": 3.0})
    jp = physics_of(ActuatorModel("arm", 1, 80.0, load))
    assert jp is not None and jp.inertia == pytest.approx(0.15) and jp.gravity == 3.0
    assert physics_of(ActuatorModel("bare", 2, 10.0, {})) is None  # tune says: model unknown


def test_integration_matches_the_analytic_step_response() -> None:
    """The sim's integrator alone (RK4, at most 1 ms, over spans of any length as SDO
    requests cut them) against the exact second-order response of the same joint."""
    from tkcli.ops.step_response import measure, predict
    from tkcli.sim import drive, physics
    from tkcli.sim.state import new_actuator

    linear = physics_of(ActuatorModel("A80", 0xA080, 80.0, dict(A80.data,
                                                              coulomb_friction_nm=0.0)))
    assert linear is not None and linear.linear
    a = new_actuator(MODEL, 0, 3, 2)
    a.ram.update(kp=60.0, kd=0.8, control_mode=32.0, theta_ref=0.0)
    drive.enable_drive(a)
    a.ram["theta_ref"] = 0.2
    t, ts, th, tq = 0.0, [], [], []
    spans = [0.0003, 0.0011, 0.00017, 0.0025]  # uneven, as requests arrive
    while t < 1.0:
        dt = spans[len(ts) % len(spans)]
        physics.integrate(a, linear, t, dt, math.pi)
        t += dt
        ts.append(t)
        th.append(a.position)
        tq.append(a.torque)
    p = predict(linear, 60.0, 0.8, 0.2, 80.0)
    m = measure(ts, th, tq, 0.0, 0.2, 80.0)
    assert not p.approximate
    assert m.overshoot == pytest.approx(p.overshoot, rel=0.005)
    assert m.settling_time_s == pytest.approx(p.settling_time_s, rel=0.005)
    assert m.rise_time_s == pytest.approx(p.rise_time_s, rel=0.01)
    assert m.omega_n == pytest.approx(p.omega_n, rel=0.01)
    assert m.zeta == pytest.approx(p.zeta, rel=0.01)


def test_position_mode_follows_a_trapezoidal_profile() -> None:
    """Position (8), the drive's own profile: from rest at the profile acceleration
    (30 rad/s²) up to the profile velocity (3 rad/s), then decelerating to stop at the
    target; the joint tracks it."""
    from tkcli.sim import drive, physics
    from tkcli.sim.state import new_actuator

    jp = physics_of(A80)
    assert jp is not None
    a = new_actuator(MODEL, 0, 3, 2)
    a.ram["control_mode"] = 8.0
    drive.enable_drive(a)
    a.target_position = 1.0
    speeds, t = [], 0.0
    for _ in range(1500):
        physics.integrate(a, jp, t, 0.001, math.pi)
        t += 0.001
        speeds.append(a.setpoint_velocity)
        if abs(t - 0.05) < 1e-9:
            assert a.hold_position == pytest.approx(0.5 * 30 * 0.05 ** 2, rel=0.05)
    assert max(speeds) == pytest.approx(jp.profile_velocity, rel=1e-6)
    assert speeds[49] == pytest.approx(30 * 0.05, rel=0.05)  # accelerating
    assert speeds[-1] == 0.0
    assert a.position == pytest.approx(1.0, abs=1e-3) and abs(a.velocity) < 1e-3


def test_position_mode_reaches_the_target_over_the_bus(sim: Sim) -> None:
    _enable(sim, 3, 8)
    _target(sim, 3, 0x607A, _counts(0.5))
    with sim.link() as link:
        back = link.upload(3, 0x607A, 0)
    assert struct.unpack("<i", back)[0] == A80.position_from_si(0.5)
    _advance(sim, 2)
    a = sim.node(3)
    assert a["position_rad"] == pytest.approx(0.5, abs=1e-3)
    assert abs(a["velocity_rad_s"]) < 1e-3
    assert a["drive_state"] == "operation_enabled"


def _velocity_target(sim: Sim, node: int, rad_s: float) -> None:
    _enable(sim, node, 9)
    _target(sim, node, 0x60FF, struct.pack("<i", A80.velocity_from_si(rad_s)))


def test_velocity_mode_settles_where_its_loop_meets_the_friction(sim: Sim) -> None:
    """Velocity (9): kv·(ω_target − ω) = b·ω + Fc at steady state."""
    jp = physics_of(A80)
    assert jp is not None
    _velocity_target(sim, 3, 0.5)
    _advance(sim, 1)
    expect = (jp.velocity_kv * 0.5 - jp.coulomb) / (jp.velocity_kv + jp.viscous)
    assert sim.node(3)["velocity_rad_s"] == pytest.approx(expect, rel=2e-3)


def test_torque_mode_drives_the_joint_to_its_terminal_velocity(sim: Sim) -> None:
    """Torque (10): J·ω̇ = τ − b·ω − Fc, so ω settles at (τ − Fc)/b (after several J/b)."""
    jp = physics_of(A40)
    assert jp is not None
    per_mille = A40.torque_from_si(0.15)
    _enable(sim, 4, 10)
    _target(sim, 4, 0x6071, struct.pack("<h", per_mille))
    _advance(sim, 1.5)
    a = sim.node(4)
    tau = A40.torque_to_si(per_mille)
    assert a["velocity_rad_s"] == pytest.approx((tau - jp.coulomb) / jp.viscous, rel=0.01)
    assert a["torque_nm"] == pytest.approx(tau)


def test_coulomb_friction_holds_a_joint_against_a_small_torque(sim: Sim) -> None:
    _enable(sim, 3, 10)
    _target(sim, 3, 0x6071, struct.pack("<h", A80.torque_from_si(0.1)))
    _advance(sim, 1)
    a = sim.node(3)
    assert a["position_rad"] == 0.0 and a["velocity_rad_s"] == 0.0


def test_every_mode_is_limited_to_the_peak_torque() -> None:
    from tkcli.sim import drive, physics
    from tkcli.sim.state import new_actuator

    jp = physics_of(A80)
    assert jp is not None
    a = new_actuator(MODEL, 0, 3, 2)
    drive.enable_drive(a)
    for mode, setup in ((10, {"applied_torque": 500.0}), (9, {"target_velocity": 1e4}),
                        (8, {"hold_position": 3.0})):
        a.ram["control_mode"] = float(mode)
        for k, v in setup.items():
            setattr(a, k, v)
        assert physics.drive_torque(a, jp, 0.0, 0.0, 0.0) == jp.peak_torque
    a.ram.update(control_mode=32.0, kp=500.0, theta_ref=3.0, tau_sat=80.0)
    assert physics.drive_torque(a, jp, 0.0, 0.0, 0.0) == 80.0  # τ_sat first


def test_quick_stop_brakes_the_joint_then_disable(sim: Sim) -> None:
    """Quick stop (0x0002) from Operation Enabled: Quick Stop Active brakes the joint to
    rest; Disable Voltage then ends in Switch On Disabled."""
    _velocity_target(sim, 3, 0.5)
    _advance(sim, 0.5)
    assert sim.node(3)["velocity_rad_s"] > 0.4
    _cw(sim, 3, 0x0002)
    assert sim.node(3)["drive_state"] == "quick_stop_active"
    _advance(sim, 0.5)
    assert abs(sim.node(3)["velocity_rad_s"]) < 1e-3
    _cw(sim, 3, 0x0000)
    assert sim.node(3)["drive_state"] == "switch_on_disabled"


def test_enable_counter_counts_transitions_into_operation_enabled(sim: Sim) -> None:
    """One count per transition into Operation Enabled (a repeated 0x000F is not one);
    `sim status` shows it."""
    _enable(sim, 2, 8)
    _cw(sim, 2, 0x0F)
    assert sim.node(2)["enable_count"] == 1
    _cw(sim, 2, 0x00)
    _enable(sim, 2, 8)
    assert sim.node(2)["enable_count"] == 2
    assert [a["enable_count"] for a in sim.nodes()] == [0, 2, 0, 0, 0, 0]
    r = sim.sim("status")
    assert "enabled 2x" in r.stdout


def test_enabling_holds_the_present_angle_in_position_mode(sim: Sim) -> None:
    """A drive enabled in position mode holds where the joint is: it never jumps to an
    old target."""
    sim.set(3, "position=0.8")
    _target(sim, 3, 0x607A, _counts(0.0))
    _enable(sim, 3, 8)
    _advance(sim, 0.5)
    assert sim.node(3)["position_rad"] == pytest.approx(0.8, abs=1e-3)
