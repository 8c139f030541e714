# Example bus file for a 6-joint arm (tkcli apply / tkcli diff).
#
# Joints 1-3 (shoulder, upper arm, elbow) are TK-A80 actuators (80 Nm rated), joints 4-6
# (wrist) TK-A40 (40 Nm rated). Stiffness and damping fall from the base to the tool, and
# each joint's torque saturation stays below its rated torque.
#
# Copy it, then pin each joint to its actuator by adding `serial: <number>` (from
# `tkcli scan`): apply then skips a node that holds another actuator. `tkcli dump all -o
# arm.yaml` writes a file like this one from a running arm, serials included.
#
#   tkcli apply arm-6dof.yaml --dry-run        # the plan, nothing written
#   tkcli apply arm-6dof.yaml --yes --save     # write, verify, back up, save
#   tkcli diff arm-6dof.yaml                   # exit 0 when the arm matches
format: tkcli-bus
version: 1
comment: example 6-joint arm, impedance control, 1 Mbit/s, heartbeat 100 ms
nodes:
  1:  # base yaw
    baud: 1M
    mode: impedance
    heartbeat: 100
    impedance: {kp: 120.0, kd: 6.0, theta_ref: 0.0, tau_sat: 60.0}
  2:  # shoulder pitch
    baud: 1M
    mode: impedance
    heartbeat: 100
    impedance: {kp: 150.0, kd: 8.0, theta_ref: 0.0, tau_sat: 70.0}
  3:  # elbow
    baud: 1M
    mode: impedance
    heartbeat: 100
    impedance: {kp: 100.0, kd: 5.0, theta_ref: 0.0, tau_sat: 50.0}
  4:  # wrist roll
    baud: 1M
    mode: impedance
    heartbeat: 100
    impedance: {kp: 40.0, kd: 1.5, theta_ref: 0.0, tau_sat: 25.0}
  5:  # wrist pitch
    baud: 1M
    mode: impedance
    heartbeat: 100
    impedance: {kp: 40.0, kd: 1.5, theta_ref: 0.0, tau_sat: 25.0}
  6:  # tool flange roll
    baud: 1M
    mode: impedance
    heartbeat: 100
    impedance: {kp: 20.0, kd: 0.8, theta_ref: 0.0, tau_sat: 15.0}
