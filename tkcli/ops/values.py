"""Named parameters as a user reads them: SI units, enums by name, codes in hex (DESIGN §6).

A :class:`Reading` keeps both faces of one value: ``value`` (what ``get`` prints and what
scripts want: numbers in SI units, ``impedance``, ``500k``, ``0x0240``, ``2.4.1``) and
``raw`` (the value on the wire, decoded by its type only: ``get --raw``).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from tkcli.device import codec
from tkcli.device.model import (
    ActuatorModel,
    DeviceModel,
    Fault,
    ObjectRef,
    Param,
    Value,
    format_bitrate,
    format_firmware,
)
from tkcli.errors import Interrupted, Mismatch, PartialFailure, SharedId, TkError
from tkcli.link import Link, sdo, sdo_errors
from tkcli.link.link import decode
from tkcli.ops.identity import Identity

# the unit of a value that needs the actuator model for SI, when the model is unknown
UNSCALED_UNITS = {"position": "counts", "velocity": "counts/s",
                  "torque": "per mille of rated torque"}


def si_scale(param: Param, am: ActuatorModel | None) -> Callable[[int], float] | None:
    """The SI scaling of ``param`` on one actuator model, bound once (trace decodes a
    million PDO values with it); None when it has none or the model is unknown."""
    if am is None:
        return None
    if param.scale == "position":
        pos = am.position_to_si
        return lambda raw: round(pos(raw), 6)
    if param.scale == "velocity":
        vel = am.velocity_to_si
        return lambda raw: round(vel(raw), 6)
    if param.scale == "torque":
        tor = am.torque_to_si
        return lambda raw: round(tor(raw), 4)
    return None


def to_si(param: Param, raw: Value, am: ActuatorModel | None) -> Value:
    """A CiA 402 actual value in SI units (rad, rad/s, Nm); unchanged without a model."""
    if param.scale is None or not isinstance(raw, int):
        return raw
    scale = si_scale(param, am)
    return raw if scale is None else scale(raw)


@dataclass(frozen=True)
class Reading:
    """One parameter of one node, as read (or the error that kept it from being read)."""

    param: Param
    raw: Value | None
    value: Value | None
    unit: str | None
    error: TkError | None = None
    fault: Fault | None = None  # fault-code parameters: the decoded fault (None for 0)

    @property
    def ok(self) -> bool:
        return self.error is None

    def bare(self, raw: bool = False) -> str:
        """The value alone, for ``$(tkcli get 3 kp)``."""
        v = self.raw if raw else self.value
        if v is None:
            return ""
        if isinstance(v, bytes):
            return v.hex()
        return str(v)

    def shown(self, raw: bool = False) -> str:
        """``20.0 Nm/rad``; ``? (node 3 did not answer ...)`` for a failed read."""
        if self.error is not None:
            return f"? ({self.error.message})"
        unit = self.unit
        if raw and self.param.scale is not None:
            unit = UNSCALED_UNITS.get(self.param.scale)
        return f"{self.bare(raw)} {unit}".strip() if unit else self.bare(raw)


def _hex(param: Param, v: int) -> str:
    return f"0x{v:0{2 * (codec.size_of(param.dtype) or 4)}X}"


def reading(model: DeviceModel, param: Param, got: Value | TkError,
            am: ActuatorModel | None) -> Reading:
    """The reading of ``param`` from its decoded wire value (or its error)."""
    if isinstance(got, TkError):
        return Reading(param, None, None, None, got)
    unit: str | None = param.unit or None
    value: Value = got
    fault: Fault | None = None
    if isinstance(got, int):
        if param.enum == "modes":
            value, unit = model.mode_names.get(got, "unknown"), None
        elif param.name == "baud":
            rate = model.baud_table.get(got)
            value, unit = (format_bitrate(rate) if rate else "unknown"), None
        elif param.enum == "faults":
            value, unit = _hex(param, got), None
            fault = model.fault_of_code(got) if got else None
        elif param.name == "firmware_version":
            value, unit = format_firmware(got), None
        elif param.hex:
            value, unit = _hex(param, got), None
        elif param.scale is not None:
            value = to_si(param, got, am)
            if am is None:
                unit = UNSCALED_UNITS.get(param.scale, unit)
    elif isinstance(got, float):
        value = codec.real32(got)
    return Reading(param, got, value, unit, None, fault)


def readings(model: DeviceModel, params: Sequence[Param], got: Sequence[Value | TkError],
             am: ActuatorModel | None) -> list[Reading]:
    return [reading(model, p, v, am) for p, v in zip(params, got)]


def read_per_node(link: Link, wanted: Mapping[int, Sequence[Param | ObjectRef]],
                  stop: threading.Event | None = None) -> dict[int, list[Value | TkError]]:
    """Each node's own list of objects, all nodes at once; failures are kept per value.

    A node that answered one request twice (a second device on its ID answering what the
    identity read did not catch, another SDO client) gets no values: every one of them is
    "ambiguous: two answers" (exit 5), never the first answer shown as the value.
    Ctrl-C raises :class:`Interrupted` (a read changes nothing)."""
    programs = {n: sdo.read_program([sdo.Upload(r.index, r.subindex) for r in refs])
                for n, refs in wanted.items() if refs}
    run = link.run(programs, stop, linger=True) if programs else sdo.Run({})
    if run.interrupted:
        raise Interrupted("interrupted while reading; nothing was changed")
    out: dict[int, list[Value | TkError]] = {}
    for n, refs in wanted.items():
        raw = run.results.get(n, [])
        if run.stale.get(n):
            names = ", ".join(r.name for r in refs)
            out[n] = [sdo_errors.invalid(
                n, f"read of {names}", f"ambiguous: {run.stale[n] + 1} answers to one "
                                       "request; no value is taken")] * len(refs)
            continue
        if isinstance(raw, TkError):
            out[n] = [raw] * len(refs)
            continue
        out[n] = [r if isinstance(r, TkError) else decode(n, ref, r)
                  for r, ref in zip(raw, refs)]
    return out


def ambiguous(ident: Identity) -> SharedId:
    """Two devices answer on one ID: what either says cannot be told apart."""
    serials = sorted(set(ident.serials))
    named = f" (serials {', '.join(map(str, serials))})" if len(serials) > 1 else ""
    count = max(ident.answers, len(serials))
    return SharedId(
        f"node ID {ident.node_id} is answered by {count} devices{named}: what it answers "
        "is ambiguous", node=ident.node_id, serials=serials,
        hint="connect the actuators one at a time and give each its own ID "
             "(tkcli set-node-id)")


def read_failure(command: str, problems: Sequence[tuple[int, TkError]], total: int) \
        -> TkError | None:
    """The exit code of a read over several nodes (DESIGN §6): one node's own error; the
    same error when every node failed alike; a mismatch (9) when that was the only
    trouble; else partial (7), each node listed."""
    if not problems:
        return None
    if total == 1:
        return problems[0][1]
    failed = [n for n, _ in problems]
    errors = [e for _, e in problems]
    text = (f"{command}: {len(problems)} of {total} node(s) not read: "
            + "; ".join(f"node {n}: {e.message}" for n, e in problems))
    codes = {e.exit_code for e in errors}
    everyone = len(problems) == total
    if len(codes) == 1 and (everyone or codes == {Mismatch.exit_code}):
        # the most specific class every error is an instance of (NotTkActuator + SharedId:
        # Mismatch)
        for cls in type(errors[0]).__mro__:
            if issubclass(cls, TkError) and all(isinstance(e, cls) for e in errors):
                return cls(text, node=failed[0], failed=failed, hint=errors[0].hint)
    return PartialFailure(text, node=failed[0], failed=failed,
                          hint="the other nodes are shown; `tkcli scan` lists what answers")
