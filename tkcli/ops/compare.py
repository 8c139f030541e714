"""A node's present configuration against what a bus file or gain profile asks of it (§9).

``diff`` and ``apply`` share these pieces, so ``diff`` says "equal" exactly where ``apply``
would write nothing: the present values are read in one pipelined batch, and every value
is compared with :func:`tkcli.ops.write.same` (REAL32 within float32 precision).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from tkcli.device.cia402 import decode_state
from tkcli.device.model import DeviceModel, Param, Value, format_bitrate
from tkcli.errors import TkError
from tkcli.link import Link
from tkcli.ops import job
from tkcli.ops.backup import CONFIG_PARAMS, NodeConfig, config_from
from tkcli.ops.identity import Identity
from tkcli.ops.profiles import NodeSpec
from tkcli.ops.write import same, shown

# heartbeat, then the gains, the mode last: a joint that enters impedance mode already has
# its new gains
WRITE_ORDER = ("heartbeat", "kp", "kd", "theta_ref", "tau_sat", "control_mode")


def file_key(name: str) -> str:
    """The key of a parameter in a bus file (``control_mode`` is ``mode`` there)."""
    return "mode" if name == "control_mode" else name


def as_in_file(model: DeviceModel, param: Param, value: Value | None) -> str:
    """A value as a bus file writes it: baud as ``1M``, modes by name, REAL32 tidy."""
    if param.name == "baud" and isinstance(value, int):
        rate = model.baud_table.get(value)
        return format_bitrate(rate) if rate is not None else f"{value} (invalid)"
    return shown(model, param, value)


@dataclass(frozen=True)
class Present:
    """What one node holds now (read while planning)."""

    config: NodeConfig
    drive_state: str | None  # CiA 402 state slug; None where the statusword was unreadable

    def value(self, name: str) -> Value:
        return self.config.value(name)


def present_names(statusword: bool) -> list[str]:
    return [*CONFIG_PARAMS, *(["statusword"] if statusword else [])]


def read_step(node: int, statusword: bool, why: str) -> job.Step:
    return job.reads_step(node, ", ".join(present_names(statusword)), why)


def read_present(link: Link, targets: Sequence[Identity], *, statusword: bool = False) \
        -> dict[int, Present | TkError]:
    """The configuration (and optionally the drive state) of every target, all at once."""
    model = link.model
    names = present_names(statusword)
    values = link.read_many([t.node_id for t in targets], [model.param(n) for n in names])
    out: dict[int, Present | TkError] = {}
    for t in targets:
        got = dict(zip(names, values[t.node_id]))
        config = config_from(t.node_id, got)
        if isinstance(config, TkError):
            out[t.node_id] = config
            continue
        sw = got.get("statusword")
        out[t.node_id] = Present(config, decode_state(sw) if isinstance(sw, int) else None)
    return out


@dataclass(frozen=True)
class Delta:
    """One parameter whose present value differs from the file's."""

    param: Param
    current: Value
    target: Value


def compare(model: DeviceModel, spec: NodeSpec, present: Present) \
        -> tuple[list[Delta], list[str]]:
    """(the differences in write order, the names already equal) of one node."""
    deltas: list[Delta] = []
    equal: list[str] = []
    for name, target in spec.targets().items():
        param = model.param(name)
        current = present.value(name)
        if same(param, current, target):
            equal.append(name)
        else:
            deltas.append(Delta(param, current, target))
    deltas.sort(key=lambda d: WRITE_ORDER.index(d.param.name)
                if d.param.name in WRITE_ORDER else -1)
    return deltas, equal


def pin_mismatch(spec: NodeSpec, ident: Identity) -> str | None:
    """Why a node pinned to a serial holds another actuator, or None."""
    if spec.serial is None or spec.serial == ident.serial:
        return None
    return (f"serial {ident.serial} does not match the file's pin {spec.serial}: another "
            f"actuator is at node {ident.node_id}")
