"""Named parameters from the user: ``PARAM=VALUE`` validated against the device model."""

from __future__ import annotations

import math

from tkcli.device.model import DeviceModel, Param, Value
from tkcli.errors import UsageError

# node ID and bitrate need their own transactions; the controlword is a command
NOT_SETTABLE = {
    "node_id": "use `tkcli set-node-id NODE NEW_ID` (a verified transaction)",
    "baud": "use `tkcli set-baud NODES RATE` (a coordinated, verified change)",
    "controlword": "the controlword is a command: use `tkcli faults --clear`, or `tkcli sdo "
                   "write` if you really mean it",
}


def settable_names(model: DeviceModel) -> list[str]:
    return sorted(p.name for p in model.writable_params() if p.name not in NOT_SETTABLE)


def settable(model: DeviceModel, name: str) -> Param:
    """The parameter ``name`` if ``set`` may write it; UsageError (exit 2) otherwise."""
    param = model.param(name)
    if param.name in NOT_SETTABLE:
        raise UsageError(f"{param.name} cannot be set with `set`: {NOT_SETTABLE[param.name]}")
    if not param.writable:
        raise UsageError(f"{param.name} ({param.object}) is read-only; writable: "
                         f"{', '.join(settable_names(model))}")
    return param


def parse_assignment(model: DeviceModel, item: str) -> tuple[Param, Value]:
    """``kp=35`` -> (kp, 35.0); the value checked against §3 (UsageError, exit 2)."""
    name, sep, raw = item.partition("=")
    if not sep or not name.strip() or not raw.strip():
        raise UsageError(f"{item!r} is not PARAM=VALUE (e.g. kp=35)")
    param = settable(model, name)
    # τ_sat: the EDS maximum is the largest model's; the node's own model is checked once
    # it is identified, and an unknown model's own range check speaks for it
    hi = math.inf if param.name == "tau_sat" else None
    return param, model.parse_value(param, raw.strip(), maximum=hi)


def check_unique(pairs: list[tuple[Param, Value]]) -> None:
    seen: set[str] = set()
    for p, _ in pairs:
        if p.name in seen:
            raise UsageError(f"{p.name} is given twice")
        seen.add(p.name)
