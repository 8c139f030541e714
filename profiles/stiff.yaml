format: tkcli-gains
version: 1
name: stiff
description: >-
  Stiff position holding for precise, low-disturbance tasks: high stiffness with
  damping raised to match. tau_sat and theta_ref are left as they are.
impedance:
  kp: 150.0
  kd: 6.0
