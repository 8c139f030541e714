"""set-impedance: Kp, Kd, θ_ref, τ_sat of one or many nodes, validated, verified, shown."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from tkcli.device.cia402 import decode_state
from tkcli.device.model import DeviceModel, Value
from tkcli.errors import TkError, UsageError
from tkcli.link import Link
from tkcli.ops import configure

GAINS = ("kp", "kd", "theta_ref", "tau_sat")


def parse_gains(model: DeviceModel, given: Mapping[str, str | None],
                profile: Mapping[str, float] | None = None) -> dict[str, float]:
    """The values to write, profile first and options over it; UsageError on any bad one."""
    merged: dict[str, str | float] = {}
    merged.update(profile or {})
    merged.update({k: v for k, v in given.items() if v is not None})
    if not merged:
        raise UsageError("nothing to set: give --kp, --kd, --theta-ref, --tau-sat or "
                         "--profile")
    out: dict[str, float] = {}
    for k in GAINS:
        if k not in merged:
            continue
        p = model.param(k)
        # τ_sat's upper bound is the identified model's rated torque, checked per node
        hi = math.inf if k == "tau_sat" else None
        raw = merged[k]
        value = model.parse_value(p, raw.strip() if isinstance(raw, str) else raw, maximum=hi)
        out[k] = float(value)
    return out


@dataclass
class Target:
    node_id: int
    model_name: str | None
    rated_torque_nm: float | None
    before: dict[str, Value] = field(default_factory=dict)
    enabled: bool = False  # drive in Operation Enabled: new gains act at once


def read_targets(link: Link, nodes: list[int]) -> dict[int, Target | TkError]:
    """Identity (for the rated torque) and the present gains of every node, all at once."""
    model = link.model
    refs = [model.param(n) for n in ("vendor_id", "product_code", *GAINS)]
    raw = link.read_many(nodes, [*refs, model.param("statusword")])
    out: dict[int, Target | TkError] = {}
    for n in nodes:
        values, sw = raw[n][:-1], raw[n][-1]
        err = next((v for v in values if isinstance(v, TkError)), None)
        if err is not None:
            out[n] = err
            continue
        vendor, product = values[0], values[1]
        am = model.model_for(product if isinstance(product, int) else None) \
            if vendor == model.vendor_id else None
        out[n] = Target(n, am.name if am else None, am.rated_torque_nm if am else None,
                        {k: v for k, v in zip(GAINS, values[2:]) if not isinstance(v, TkError)},
                        isinstance(sw, int) and decode_state(sw) == "operation_enabled")
    return out


def check_targets(targets: list[Target], values: Mapping[str, float]) -> None:
    """τ_sat against each node's rated torque, before the first write (UsageError, exit 2).

    With an unknown model there is no bound here: the device's own range check answers.
    """
    tau = values.get("tau_sat")
    if tau is None:
        return
    for t in targets:
        configure.check_tau_sat(tau, t.rated_torque_nm, t.node_id, t.model_name)


def apply(link: Link, targets: list[Target], values: Mapping[str, float], save: bool) \
        -> list[configure.NodeResult]:
    model = link.model
    jobs = []
    for t in targets:
        r = configure.NodeResult(t.node_id, save=save)
        for k, v in values.items():
            r.changes.append(configure.Change(model.param(k), v, t.before.get(k)))
        jobs.append(r)
    return configure.parallel(jobs, lambda r: configure.write_node(link, r))
