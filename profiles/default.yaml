format: tkcli-gains
version: 1
name: default
description: >-
  The firmware's factory gains (Kp 20 Nm/rad, Kd 1.5 Nm·s/rad).
  tau_sat and theta_ref are left as they are.
impedance:
  kp: 20.0
  kd: 1.5
