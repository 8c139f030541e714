"""sdo read / sdo write: raw access to any object of any node (DESIGN §3.1).

The node's identity is read first (a shared ID is refused: its answers are ambiguous and
a write would reach both devices). The type of the object comes from ``--type``, else
from an EDS the user gives for that node, else from the TK EDS when the node is a TK
actuator; the CiA 301 objects of the TK EDS (0x1000-0x1FFF) are the same on every device
and serve any node. With no type known, a read shows the bytes as hex. An object outside
every dictionary is still sent: the device's abort (0x06020000) is the answer.

A write is read back and compared (not 0x1010/0x1011, whose read value is a capability
word, nor write-only objects); a 0x1010 'save' or 0x1011 'load' to a TK actuator is
backed up first; a controlword that would enable the drive is the user's explicit act
and asks first.
"""

from __future__ import annotations

import math
import string
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from tkcli.device import codec
from tkcli.device.eds import EdsObject
from tkcli.device.model import (
    DeviceModel,
    ObjectRef,
    Param,
    Value,
    format_object,
    parse_object_text,
)
from tkcli.errors import Interrupted, TkError, UsageError, VerifyError
from tkcli.link import Link, sdo
from tkcli.link.link import decode
from tkcli.ops import identity, job
from tkcli.ops.backup import CONFIG_PARAMS, NodeConfig, read_configs, save_backup
from tkcli.ops.get import tk_only
from tkcli.ops.identity import Identity
from tkcli.ops.values import ambiguous

TYPE_NAMES = tuple(codec.USER_TYPES)  # u8 u16 u32 u64 i8 i16 i32 i64 f32 f64 str hex
STORE, RESTORE = job.STORE_INDEX, job.RESTORE_INDEX
SIGNATURES = {(STORE, "save"): job.SAVE_SIGNATURE, (RESTORE, "load"): job.LOAD_SIGNATURE}
NOT_READ_BACK = {STORE, RESTORE}  # their read value is a capability word, not the command
# a store, or a restore of the defaults (at the next reset): backed up first (DESIGN §7)
PERSISTENT = {(STORE, job.SAVE_SIGNATURE), (RESTORE, job.LOAD_SIGNATURE)}
CONTROLWORD = 0x6040
CIA301_END = 0x2000
NO_TYPE = codec.UNDECODED


# -- the object and its type -------------------------------------------------------------


@dataclass(frozen=True)
class ObjectSpec:
    """OBJECT as given: ``0x2010``, ``0x1018:4``, ``2010sub4`` or a TK parameter name."""

    text: str
    index: int
    subindex: int
    param: Param | None = None  # given by name

    @property
    def object(self) -> str:
        return format_object(self.index, self.subindex)


def parse_object(model: DeviceModel, text: str) -> ObjectSpec:
    t = text.strip()
    key = t.lower().replace("-", "_")
    if key in model.params:
        p = model.params[key]
        return ObjectSpec(t, p.index, p.subindex, p)
    try:
        index, sub = parse_object_text(t)
    except ValueError:
        import difflib

        close = difflib.get_close_matches(key, list(model.params), n=1)
        guess = f"did you mean {close[0]!r}? " if close else ""
        raise UsageError(f"unknown object {text!r}; {guess}give an index (0x2010, 0x1018:4, "
                         f"2010sub4) or a parameter name: {', '.join(sorted(model.params))}") \
            from None
    return ObjectSpec(t, index, sub)


@dataclass(frozen=True)
class ObjectType:
    """How the object's bytes are read and written, and where that came from."""

    dtype: str  # a codec type; NO_TYPE (bytes, shown as hex) when nothing says
    source: str  # option, eds, tk-eds, cia301 or none
    name: str | None = None  # the dictionary's name of the object
    access: str | None = None  # the dictionary's access (ro, rw, wo, const); None: unknown
    param: Param | None = None  # the TK parameter there (TK actuators, CiA 301 objects)

    @property
    def known(self) -> bool:
        return self.source != "none"

    @property
    def type_name(self) -> str:
        return codec.user_type(self.dtype)


def object_type(model: DeviceModel, spec: ObjectSpec, ident: Identity,
                user_type: str | None = None,
                eds: Mapping[int, EdsObject] | None = None) -> ObjectType:
    """The type of ``spec`` on this node: --type, --eds, TK EDS (TK node), CiA 301, none."""
    found: ObjectType | None = None
    if eds is not None:
        obj = eds.get(spec.index)
        entry = obj.subs.get(spec.subindex) if obj is not None else None
        if entry is not None:
            found = ObjectType(entry.dtype, "eds", entry.name, entry.access)
    if found is None:
        ref: ObjectRef | None = model.object_at(spec.index, spec.subindex)
        if ref is not None and (ident.tk or spec.index < CIA301_END):
            found = ObjectType(ref.dtype, "tk-eds" if ident.tk else "cia301",
                               ref.param.name if ref.param else ref.name, ref.access,
                               ref.param)
    if user_type is not None:
        if user_type not in codec.USER_TYPES:
            raise UsageError(f"unknown type {user_type!r}; allowed: {', '.join(TYPE_NAMES)}")
        dtype = codec.USER_TYPES[user_type]
        if found is None:
            return ObjectType(dtype, "option")
        return ObjectType(dtype, "option", found.name, found.access,
                          found.param if found.dtype == dtype else None)
    return found or ObjectType(NO_TYPE, "none")


def _identify(link: Link, node_id: int, spec: ObjectSpec, action: str) -> Identity:
    """The node's identity; a named TK parameter is refused on other devices (exit 9)."""
    ident = identity.select(link, [node_id]).identities[node_id]
    if not ident.shared and not ident.identified:
        assert ident.error is not None
        raise ident.error
    if spec.param is not None and tk_only(spec.param) and not ident.tk and not ident.shared:
        raise identity.not_tk_error(
            ident, f"the name {spec.param.name!r} means {spec.object} of a TK actuator; "
                   f"{action}. Give the index (with --type or --eds) for this device")
    return ident


def _label(spec: ObjectSpec, otype: ObjectType) -> str:
    return f"{spec.object} ({otype.name})" if otype.name else spec.object


# -- values ------------------------------------------------------------------------------


def parse_hex(text: str) -> bytes | None:
    """``0a0b0c``, ``0a:0b:0c`` or ``0a 0b 0c`` (wire order); None if not that form."""
    t = text.strip().replace(":", "").replace(" ", "")
    if not t or len(t) % 2 or any(c not in string.hexdigits for c in t):
        return None
    return bytes.fromhex(t)


def _unambiguous_hex(text: str) -> bytes | None:
    """Bytes without a type only when they cannot be a number: separated pairs
    (``0a:00``) or hex letters (``0a00``); ``10`` could be either."""
    data = parse_hex(text)
    if data is None:
        return None
    t = text.strip()
    if ":" in t or " " in t or any(c in "abcdefABCDEF" for c in t):
        return data
    return None


def parse_value(model: DeviceModel, spec: ObjectSpec, otype: ObjectType, text: str) \
        -> tuple[Value, bytes]:
    """VALUE by the object's type, checked (UsageError, exit 2): the value and its bytes."""
    t = text.strip()
    signature = SIGNATURES.get((spec.index, t.lower())) if spec.subindex >= 1 else None
    if signature is not None:
        return t.lower(), signature
    if not otype.known:
        data = _unambiguous_hex(t)
        if data is None:
            raise UsageError(
                f"no type is known for {spec.object} of this node (it is in no dictionary "
                f"tkcli has for it): give --type ({' '.join(TYPE_NAMES)}) or --eds FILE, or "
                "the bytes in wire order as hex pairs like 0a:00:00:00")
        return data, data
    dtype = otype.dtype
    if otype.param is not None and otype.source in ("tk-eds", "cia301"):
        value = model.parse_value(otype.param, t)
        return value, codec.encode(dtype, value)
    what = f"{spec.object} is {codec.user_type(dtype)}"
    if dtype == NO_TYPE:
        data = parse_hex(t)
        if data is None:
            raise UsageError(f"{t!r} is not hex bytes ({what}: e.g. 0a0b0c or 0a:0b:0c)")
        return data, data
    if codec.is_float(dtype):
        try:
            f = float(t)
        except ValueError:
            raise UsageError(f"{t!r} is not a number ({what})") from None
        if not math.isfinite(f):
            raise UsageError(f"{t!r} is not a finite number ({what})")
        if dtype == "real32" and abs(f) > 3.4028234663852886e38:
            raise UsageError(f"{t} does not fit f32 ({what})")
        return f, codec.encode(dtype, f)
    if codec.is_int(dtype):
        try:
            i = int(t, 0)
        except ValueError:
            raise UsageError(f"{t!r} is not an integer ({what})") from None
        lo, hi = codec.INT_BOUNDS[dtype]
        if not lo <= i <= hi:
            raise UsageError(f"{i} does not fit {codec.user_type(dtype)} ({lo} to {hi}) of "
                             f"{spec.object}")
        return i, codec.encode(dtype, i)
    try:
        return t, codec.encode(dtype, t)
    except UnicodeEncodeError:
        raise UsageError(f"{t!r} has characters a CANopen string cannot hold "
                         "(Latin-1 only)") from None


def check_offline(model: DeviceModel, spec: ObjectSpec, text: str, user_type: str | None,
                  eds: Mapping[int, EdsObject] | None) -> None:
    """What can be refused before the bus is opened (exit 2, nothing sent): a value that
    does not fit --type or the EDS given; a named parameter's access and range; a value
    no dictionary could give a type to."""
    obj = eds.get(spec.index) if eds is not None else None
    entry = obj.subs.get(spec.subindex) if obj is not None else None
    p = spec.param
    if user_type is not None:
        if user_type not in codec.USER_TYPES:
            raise UsageError(f"unknown type {user_type!r}; allowed: {', '.join(TYPE_NAMES)}")
        parse_value(model, spec, ObjectType(codec.USER_TYPES[user_type], "option"), text)
    elif entry is not None:
        if entry.access in ("ro", "const"):
            raise UsageError(f"{spec.object} ({entry.name}) is read-only in the EDS given; "
                             "nothing was sent")
        parse_value(model, spec, ObjectType(entry.dtype, "eds", entry.name, entry.access),
                    text)
    elif p is not None:
        if not p.writable:
            raise UsageError(f"{p.name} ({p.object}) is read-only; nothing was sent")
        parse_value(model, spec, ObjectType(p.dtype, "tk-eds", p.name, p.access, p), text)
    elif model.object_at(spec.index, spec.subindex) is None:
        # no node can give it a type: only bytes written as such can be sent
        parse_value(model, spec, ObjectType(NO_TYPE, "none"), text)


def enabling_controlword(spec: ObjectSpec, data: bytes) -> int | None:
    """The controlword, when writing it would enable the drive (CiA 402: Enable operation,
    bits 7 3 2 1 0 = 0 1 1 1 1; canopen-notes §3.1), else None."""
    if spec.index != CONTROLWORD or spec.subindex != 0 or not data:
        return None
    cw = int.from_bytes(data[:2], "little")
    return cw if cw & 0x8F == 0x0F else None


def may_enable(text: str, spec: ObjectSpec) -> bool:
    """Before the bus is opened: could VALUE for this object enable a drive?"""
    if spec.index != CONTROLWORD or spec.subindex != 0:
        return False
    t = text.strip()
    try:
        data = int(t, 0).to_bytes(2, "little", signed=False)
    except (ValueError, OverflowError):
        data = parse_hex(t) or b""
    return enabling_controlword(spec, data) is not None


def _json_value(v: Value | None) -> Value | None:
    return v.hex() if isinstance(v, bytes) else v


def shown(v: Value | None, dtype: str) -> str:
    """A raw value for people: integers with their hex, bytes as hex pairs."""
    if v is None:
        return "?"
    if isinstance(v, bytes):
        return v.hex(" ") if v else "(no bytes)"
    if isinstance(v, bool) or not isinstance(v, int):
        return str(v)
    width = 2 * (codec.size_of(dtype) or 4)
    return f"{v} (0x{v & (2 ** (4 * width) - 1):0{width}X})"


def _decode(node_id: int, spec: ObjectSpec, otype: ObjectType, data: bytes) \
        -> Value | TkError:
    ref = ObjectRef(spec.index, spec.subindex, otype.dtype, _label(spec, otype),
                    otype.access or "", otype.param)
    return decode(node_id, ref, data)


# -- sdo read ----------------------------------------------------------------------------


@dataclass(frozen=True)
class ReadPlan:
    bus: str
    simulated: bool
    identity: Identity = field(repr=False)
    spec: ObjectSpec
    otype: ObjectType
    steps: tuple[job.Step, ...] = ()

    @property
    def node_id(self) -> int:
        return self.identity.node_id


def plan_read(link: Link, node_id: int, spec: ObjectSpec, user_type: str | None = None,
              eds: Mapping[int, EdsObject] | None = None) -> ReadPlan:
    ident = _identify(link, node_id, spec, "nothing was read")
    if ident.shared:
        raise ambiguous(ident)
    otype = object_type(link.model, spec, ident, user_type, eds)
    steps = [*identity.identify_steps([node_id]),
             job.read_step(node_id, _label(spec, otype), spec.index, spec.subindex)]
    return ReadPlan(link.describe(), link.simulated, ident, spec, otype, tuple(steps))


@dataclass(frozen=True)
class ReadResult:
    plan: ReadPlan
    data: bytes | None
    value: Value | None
    error: TkError | None = None

    def failure(self) -> TkError | None:
        return self.error


def run_read(link: Link, plan: ReadPlan, ctx: job.JobContext) -> ReadResult:
    n, spec, otype = plan.node_id, plan.spec, plan.otype

    def program() -> sdo.Program[bytes | TkError | None]:
        got = yield sdo.Upload(spec.index, spec.subindex, label=_label(spec, otype))
        return got

    done = link.run({n: program()}, ctx.stop)
    got = done.results[n]
    if isinstance(got, TkError):
        return ReadResult(plan, None, None, got)
    if not isinstance(got, bytes):
        return ReadResult(plan, None, None, Interrupted("interrupted; nothing was read",
                                                        node=n))
    value = _decode(n, spec, otype, got)
    if isinstance(value, TkError):
        return ReadResult(plan, got, None, value)
    return ReadResult(plan, got, value)


# -- sdo write ---------------------------------------------------------------------------


@dataclass(frozen=True)
class WritePlan:
    bus: str
    simulated: bool
    model: DeviceModel = field(repr=False, compare=False)
    identity: Identity = field(repr=False)
    spec: ObjectSpec
    otype: ObjectType
    value: Value
    data: bytes
    read_back: bool
    backup: NodeConfig | None = None  # read while planning: a 'save' to a TK actuator
    enables: int | None = None  # the controlword, when it would enable the drive
    steps: tuple[job.Step, ...] = ()

    @property
    def node_id(self) -> int:
        return self.identity.node_id

    @property
    def question(self) -> str | None:
        if self.enables is None:
            return None
        return (f"write controlword 0x{self.enables:04X} to node {self.node_id}? It ENABLES "
                f"the drive of node {self.node_id} (CiA 402 Operation Enabled): the joint "
                "may move")


def plan_write(link: Link, node_id: int, spec: ObjectSpec, text: str,
               user_type: str | None = None,
               eds: Mapping[int, EdsObject] | None = None) -> WritePlan:
    model = link.model
    ident = _identify(link, node_id, spec, "nothing was written")
    if ident.shared:
        raise identity.shared_error(ident, "nothing was written")
    otype = object_type(model, spec, ident, user_type, eds)
    label = _label(spec, otype)
    if otype.access in ("ro", "const"):
        raise UsageError(f"{label} is read-only ({otype.access}); nothing was written")
    value, data = parse_value(model, spec, otype, text)
    read_back = spec.index not in NOT_READ_BACK and otype.access != "wo"
    steps = [*identity.identify_steps([node_id])]
    backup: NodeConfig | None = None
    if (spec.index, data) in PERSISTENT and ident.tk:
        got = read_configs(link, [node_id])[node_id]
        if isinstance(got, TkError):
            raise type(got)(f"{got.message}; the backup before the save could not be read, "
                            "nothing was written", hint=got.hint, node=got.node,
                            **got.details)
        backup = got
        steps += [job.reads_step(node_id, ", ".join(CONFIG_PARAMS), "backup"),
                  job.backup_step(node_id)]
    shown_value = f"'{value}'" if isinstance(value, str) else shown(value, otype.dtype)
    steps.append(job.raw_write_step(node_id, spec.index, spec.subindex, data,
                                    f"{label} = {shown_value}"))
    if read_back:
        steps.append(job.read_step(node_id, label, spec.index, spec.subindex,
                                   "read back, verify"))
    return WritePlan(link.describe(), link.simulated, model, ident, spec, otype, value, data,
                     read_back, backup, enabling_controlword(spec, data), tuple(steps))


@dataclass
class WriteResult:
    plan: WritePlan
    written: bool = False
    read_back: Value | None = None
    read_back_data: bytes | None = None
    verified: bool | None = None  # None: not read back (0x1010/0x1011, write-only)
    backup: Path | None = None
    error: TkError | None = None
    interrupted: bool = False

    def failure(self) -> TkError | None:
        if self.error is not None:
            return self.error
        if self.interrupted and not self.written:
            return Interrupted("sdo write interrupted; nothing was written",
                               node=self.plan.node_id)
        return None


def _program(plan: WritePlan, out: WriteResult) -> sdo.Program[None]:
    n, spec, otype = plan.node_id, plan.spec, plan.otype
    label = _label(spec, otype)
    got = yield sdo.Download(spec.index, spec.subindex, plan.data, label=label)
    if isinstance(got, TkError):
        out.error = got
        return
    out.written = True
    if not plan.read_back:
        return
    # the read-back of a write just sent goes out even after Ctrl-C
    back = yield sdo.Upload(spec.index, spec.subindex, critical=True, label=label)
    if not isinstance(back, bytes):
        err = back if isinstance(back, TkError) else TkError("no data in the read-back")
        out.error = type(err)(f"{err.message} (the write was confirmed; its read-back "
                              "failed)", hint=err.hint, node=n, **err.details)
        return
    out.read_back_data = back
    expected = _decode(n, spec, otype, plan.data)
    value = _decode(n, spec, otype, back)
    if isinstance(value, TkError):
        out.error = VerifyError(value.message, node=n, hint=value.hint)
        return
    out.read_back = value
    wrote: Value = plan.data if isinstance(expected, TkError) else expected
    out.verified = value == wrote if otype.known else back[:len(plan.data)] == plan.data
    if not out.verified:
        out.error = VerifyError(
            f"node {n} {label}: wrote {shown(wrote, otype.dtype)} but read back "
            f"{shown(value, otype.dtype)}", node=n,
            written=_json_value(plan.value), read_back=_json_value(value),
            hint="the device did not take the value")


def run_write(link: Link, plan: WritePlan, ctx: job.JobContext) -> WriteResult:
    out = WriteResult(plan)
    n = plan.node_id
    if plan.backup is not None and ctx.backup_dir is not None:
        try:
            out.backup = save_backup(plan.model, plan.backup, ctx.backup_dir,
                                     f"sdo write {plan.spec.object} "
                                     f"'{plan.data.decode('latin-1')}'")
        except OSError as exc:
            out.error = UsageError(f"cannot write the backup of node {n} to "
                                   f"{ctx.backup_dir}: {exc}; nothing was written", node=n)
            return out
        ctx.tell("backup", f"backup of node {n}: {out.backup}", n, path=str(out.backup))
    done = link.run({n: _program(plan, out)}, ctx.stop)
    res = done.results.get(n)
    if isinstance(res, Interrupted) or (done.interrupted and not out.written):
        out.interrupted = True
    elif isinstance(res, TkError) and out.error is None:
        out.error = res
    return out
