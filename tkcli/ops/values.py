"""Reading named parameters, converted to SI units where the model says how."""

from __future__ import annotations

from dataclasses import dataclass

from tkcli.device.model import ActuatorModel, DeviceModel, Param, Value
from tkcli.errors import TkError
from tkcli.link import Link


@dataclass
class Reading:
    param: Param
    value: Value | None
    display: str
    error: TkError | None = None

    def as_dict(self) -> dict[str, object]:
        d: dict[str, object] = {
            "value": self.value,
            "display": self.display,
            "unit": self.param.unit or None,
            "object": self.param.object,
            "access": self.param.access,
        }
        if isinstance(self.value, int) and not isinstance(self.value, bool) \
                and self.param.dtype.startswith("u"):
            d["hex"] = f"0x{self.value:0{2 * _bytes(self.param.dtype)}X}"
        if self.error is not None:
            d["error"] = self.error.as_dict()
        return d


def _bytes(dtype: str) -> int:
    return {"u8": 1, "u16": 2, "u32": 4}.get(dtype, 4)


def to_si(param: Param, raw: Value, am: ActuatorModel | None) -> Value:
    if param.scale is None or not isinstance(raw, int):
        return raw
    if am is None:
        return raw
    if param.scale == "position":
        return round(am.position_to_si(raw), 6)
    if param.scale == "velocity":
        return round(am.velocity_to_si(raw), 6)
    if param.scale == "torque":
        return round(am.torque_to_si(raw), 4)
    return raw


def _model_in(model: DeviceModel, params: list[Param], values: list[Value | TkError]) \
        -> ActuatorModel | None:
    got = {p.name: v for p, v in zip(params, values)}
    if got.get("vendor_id") != model.vendor_id:
        return None
    code = got.get("product_code")
    return model.model_for(code) if isinstance(code, int) else None


def read_params(link: Link, nodes: list[int], params: list[Param],
                models: dict[int, ActuatorModel | None] | None = None) \
        -> dict[int, list[Reading]]:
    """Every param of every node, all nodes at once; failures are kept per reading.

    Without ``models``, a node's actuator model (for SI scaling) comes from the vendor ID
    and product code among the same readings, so no extra round trip is needed.
    """
    model: DeviceModel = link.model
    raw = link.read_many(nodes, params)
    out: dict[int, list[Reading]] = {}
    for n, values in raw.items():
        am = models.get(n) if models is not None else _model_in(model, params, values)
        readings = []
        for p, v in zip(params, values):
            if isinstance(v, TkError):
                readings.append(Reading(p, None, f"({v.kind.replace('_', ' ')})", v))
            else:
                si = to_si(p, v, am)
                readings.append(Reading(p, si, model.display(p, si)))
        out[n] = readings
    return out
