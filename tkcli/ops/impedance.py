"""set-impedance: Kp, Kd, θ_ref, τ_sat of one or many nodes, validated, verified, shown."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from tkcli.device.model import DeviceModel
from tkcli.errors import UsageError
from tkcli.link import Link
from tkcli.ops import identity, write
from tkcli.ops.profiles import GainProfile

GAINS = ("kp", "kd", "theta_ref", "tau_sat")
run = write.run


def gains(model: DeviceModel, given: Mapping[str, str | float | None],
          profile: GainProfile | None = None) -> dict[str, float]:
    """The values to write, profile first and options over it; UsageError on any bad one.

    τ_sat's upper bound is each node's rated torque, checked once the node is identified."""
    merged: dict[str, str | float] = dict(profile.values) if profile is not None else {}
    merged.update({k: v for k, v in given.items() if v is not None})
    if not merged:
        raise UsageError("nothing to set: give --kp, --kd, --theta-ref, --tau-sat or "
                         "--profile")
    out: dict[str, float] = {}
    for k in GAINS:
        if k not in merged:
            continue
        raw = merged[k]
        hi = math.inf if k == "tau_sat" else None
        value = model.parse_value(model.param(k), raw.strip() if isinstance(raw, str) else raw,
                                  maximum=hi)
        out[k] = float(value)
    return out


def plan(link: Link, nodes: Sequence[int] | None, values: Mapping[str, float], save: bool,
         profile: str | None = None) -> write.WritePlan:
    model = link.model
    pairs = [(model.param(k), v) for k, v in values.items()]
    selection = identity.select(link, nodes)
    return write.plan_writes(link, selection, "set-impedance", lambda ident: pairs, save,
                             extra={"profile": profile})
