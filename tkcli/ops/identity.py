"""Who a node is: identity, name, model; shared by scan, info and the write transactions."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from tkcli.device.model import DeviceModel, Param, format_firmware
from tkcli.errors import TkError
from tkcli.link import Link


@dataclass
class Identity:
    node_id: int
    vendor_id: int | None = None
    product_code: int | None = None
    revision: int | None = None
    serial: int | None = None
    device_type: int | None = None
    device_name: str | None = None
    firmware: int | None = None
    model: str | None = None
    rated_torque_nm: float | None = None

    @property
    def firmware_text(self) -> str | None:
        return None if self.firmware is None else format_firmware(self.firmware)

    def is_tk(self, model: DeviceModel) -> bool:
        return self.vendor_id == model.vendor_id

    def as_dict(self) -> dict[str, object]:
        return {
            "vendor_id": self.vendor_id,
            "vendor_id_hex": _hex(self.vendor_id, 8),
            "product_code": self.product_code,
            "product_code_hex": _hex(self.product_code, 8),
            "revision": self.revision,
            "revision_hex": _hex(self.revision, 8),
            "serial": self.serial,
            "device_type": self.device_type,
            "device_type_hex": _hex(self.device_type, 8),
            "device_name": self.device_name,
            "firmware": self.firmware,
            "firmware_hex": _hex(self.firmware, 8),
            "firmware_version": self.firmware_text,
            "model": self.model,
            "rated_torque_nm": self.rated_torque_nm,
        }


IDENTITY_PARAMS = ("vendor_id", "product_code", "revision", "serial", "device_type",
                   "device_name")


def _hex(v: int | None, width: int) -> str | None:
    return None if v is None else f"0x{v:0{width}X}"


def identity_params(model: DeviceModel) -> list[Param]:
    return [model.param(n) for n in IDENTITY_PARAMS]


def fill_identity(model: DeviceModel, ident: Identity, values: Mapping[str, object]) -> None:
    for name in (*IDENTITY_PARAMS, "firmware_version"):
        v = values.get(name)
        if isinstance(v, TkError) or v is None:
            continue
        attr = "firmware" if name == "firmware_version" else name
        setattr(ident, attr, v)
    m = model.model_for(ident.product_code) if ident.is_tk(model) else None
    if m is not None:
        ident.model, ident.rated_torque_nm = m.name, m.rated_torque_nm


def read_identity(link: Link, node_id: int) -> Identity:
    """Identity of one node; raises on the first failure (the node must answer)."""
    model = link.model
    refs = identity_params(model)
    values = link.read_many([node_id], refs)[node_id]
    for v in values:
        if isinstance(v, TkError):
            raise v
    ident = Identity(node_id)
    fill_identity(model, ident, {r.name: v for r, v in zip(refs, values)})
    return ident
