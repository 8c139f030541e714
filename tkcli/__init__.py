"""tkcli: configuration and diagnostics for Tendonkindle TK actuators over CANopen."""

__version__ = "0.1.0"
