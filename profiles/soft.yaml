format: tkcli-gains
version: 1
name: soft
description: >-
  Compliant joint for first power-up, hand guiding and contact-rich work:
  low stiffness, light damping. tau_sat and theta_ref are left as they are.
impedance:
  kp: 5.0
  kd: 0.5
