"""Who a node is (DESIGN §3.1): the identity guard every job goes through first.

A node is a TK actuator only when its 0x1018:1 vendor ID is the TK vendor's; its product
code (0x1018:2) picks the actuator model. The identity is read before any object of
0x2000-0x2040, since other vendors' devices put other things there. Two devices answering
one ID are told apart by their serial numbers (every answer to one 0x1018:4 request is
collected), and nothing is written to such an ID.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from tkcli.device.model import ActuatorModel, ObjectRef
from tkcli.errors import (
    NoResponse,
    NotTkActuator,
    PartialFailure,
    SharedId,
    TkError,
)
from tkcli.link import Link, sdo_errors
from tkcli.link.frames import SDO_TX, format_object
from tkcli.ops.job import Step, reads_step

VENDOR = ObjectRef(0x1018, 1, "u32", "vendor_id", "ro", None)
PRODUCT = ObjectRef(0x1018, 2, "u32", "product_code", "ro", None)
REVISION = ObjectRef(0x1018, 3, "u32", "revision", "ro", None)
DEVICE_TYPE = ObjectRef(0x1000, 0, "u32", "device_type", "ro", None)
SERIAL_INDEX, SERIAL_SUB = 0x1018, 4
SERIAL = ObjectRef(SERIAL_INDEX, SERIAL_SUB, "u32", "serial", "ro", None)
ALL_IDS = tuple(range(1, 128))


def _hex(v: int | None) -> str | None:
    return None if v is None else f"0x{v:08X}"


@dataclass(frozen=True)
class Identity:
    """What 0x1018 (and 0x1000) say about the device(s) at one node ID."""

    node_id: int
    vendor_id: int | None = None
    product_code: int | None = None
    revision: int | None = None
    serial: int | None = None
    device_type: int | None = None
    serials: tuple[int, ...] = ()  # every serial that answered (2+: a shared ID)
    answers: int = 0  # devices that answered the serial request
    tk: bool = False
    model: ActuatorModel | None = field(default=None, compare=False)
    error: TkError | None = field(default=None, compare=False)

    @property
    def shared(self) -> bool:
        return self.answers > 1 or len(set(self.serials)) > 1

    @property
    def identified(self) -> bool:
        return self.error is None and self.vendor_id is not None

    @property
    def kind(self) -> str:
        """tk, foreign (a device of another vendor), shared, or unidentified."""
        if self.shared:
            return "shared"
        if not self.identified:
            return "unidentified"
        return "tk" if self.tk else "foreign"

    @property
    def model_name(self) -> str | None:
        return self.model.name if self.model is not None else None

    @property
    def rated_torque_nm(self) -> float | None:
        return self.model.rated_torque_nm if self.model is not None else None

    def describe(self) -> str:
        """``vendor 0x00000001, product 0x00001234`` for messages about foreign nodes."""
        return f"vendor {_hex(self.vendor_id) or '?'}, product {_hex(self.product_code) or '?'}"

    def as_dict(self) -> dict[str, object]:
        return {
            "node_id": self.node_id, "tk": self.tk, "model": self.model_name,
            "vendor_id": self.vendor_id, "vendor_id_hex": _hex(self.vendor_id),
            "product_code": self.product_code, "product_code_hex": _hex(self.product_code),
            "revision": self.revision, "revision_hex": _hex(self.revision),
            "serial": self.serial, "serials": list(self.serials), "shared": self.shared,
            "device_type": self.device_type, "device_type_hex": _hex(self.device_type),
        }


def identify(link: Link, nodes: Sequence[int],
             probed: Mapping[int, int] | None = None) -> dict[int, Identity]:
    """The identity of every node in ``nodes``, all at once; failures are kept per node.

    Every answer to one 0x1018:4 request is collected (two = a shared ID), for every node:
    even one answer to a probe says nothing, since two devices sending the same probe
    answer at once put one frame on a real bus (only their different serials collide and
    arrive as two). ``probed`` (node -> probe answers) marks nodes known to be present:
    their identity is read even when the serial request got no answer."""
    model = link.model
    if not nodes:
        return {}
    # every node of ``nodes`` got the request: a second device on an ID answers within
    # the duplicate window of the first answer (a probe's wider window is for unknown IDs)
    answers = link.collect(nodes, SERIAL_INDEX, SERIAL_SUB, until_all=True,
                           window=link.duplicate_window())
    refs = [VENDOR, PRODUCT, REVISION, DEVICE_TYPE]
    present = [n for n in nodes if n in answers or probed is not None]
    values = link.read_many(present, refs)
    out: dict[int, Identity] = {}
    for n in nodes:
        got = values.get(n)
        frames = answers.get(n)
        if not frames:
            action = sdo_errors.what("read", SERIAL_INDEX, SERIAL_SUB)
            out[n] = Identity(n, error=sdo_errors.no_response(n, action, link.timeout,
                                                              link.describe()))
            continue
        valid = [f for f in frames if len(f) == 8 and (f[0] & 0xE0 == 0x40 or f[0] == 0x80)]
        if not valid:
            action = sdo_errors.what("read", SERIAL_INDEX, SERIAL_SUB)
            out[n] = Identity(n, answers=len(frames), error=sdo_errors.invalid(
                n, action, f"a {len(frames[0])}-byte frame" if len(frames[0]) != 8
                else f"command 0x{frames[0][0]:02X}"))
            continue
        serials = tuple(int.from_bytes(f[4:8], "little") for f in valid
                        if f[0] & 0xE0 == 0x40 and f[0] & 0x02)
        assert got is not None
        vendor, product, revision, dtype = got[:4]
        err = vendor if isinstance(vendor, TkError) else None
        v = vendor if isinstance(vendor, int) else None
        p = product if isinstance(product, int) else None
        is_tk = v == model.vendor_id
        out[n] = Identity(
            n, vendor_id=v, product_code=p,
            revision=revision if isinstance(revision, int) else None,
            serial=serials[0] if serials else None,
            device_type=dtype if isinstance(dtype, int) else None,
            serials=serials, answers=len(valid), tk=is_tk,
            model=model.model_for(p) if is_tk else None, error=err)
    return out


def identify_steps(nodes: Sequence[int] | None) -> list[Step]:
    """The planning reads of the guard, as a dry run lists them."""
    what = (f"identity: {format_object(SERIAL_INDEX, SERIAL_SUB)} (every answer), "
            "0x1018:1-3, 0x1000")
    if nodes is None:
        return [Step(None, "read", "SDO probe 0x1000 of node IDs 1-127 (paced) to find "
                                   "every node ('all')")]
    return [reads_step(n, what, "a TK actuator, one device?") for n in nodes]


@dataclass
class Selection:
    """The nodes a command named, sorted by what their identity said."""

    requested: list[int] | None  # None: all
    identities: dict[int, Identity]

    @property
    def all(self) -> bool:
        return self.requested is None

    def _where(self, pred: object) -> list[Identity]:
        return [i for i in self.identities.values() if pred(i)]  # type: ignore[operator]

    @property
    def targets(self) -> list[Identity]:
        """TK actuators, one device each: what a command may act on."""
        return self._where(lambda i: i.identified and i.tk and not i.shared)

    @property
    def foreign(self) -> list[Identity]:
        return self._where(lambda i: i.identified and not i.tk and not i.shared)

    @property
    def shared(self) -> list[Identity]:
        return self._where(lambda i: i.shared)

    @property
    def unidentified(self) -> list[Identity]:
        return self._where(lambda i: not i.identified and not i.shared)

    def require_targets(self, action: str) -> list[Identity]:
        """The targets, or the refusal of DESIGN §3.1 before anything is written.

        Named nodes must all be TK actuators, one device each, and answer; ``all`` skips
        foreign devices (the caller lists them), refuses shared IDs, and leaves the
        unidentified ones for the caller to report (exit 7)."""
        shared = self.shared
        if shared:
            raise shared_error(shared[0], action)
        if not self.all:
            foreign = self.foreign
            if foreign:
                raise not_tk_error(foreign[0], action)
            silent = self.unidentified
            if silent:
                raise silent_error(silent, len(self.identities), action)
        targets = self.targets
        if not targets and self.all:
            raise NoResponse("no TK actuator answered",
                             hint="check power, wiring, termination and the bitrate (-b); "
                                  "`tkcli scan` lists what answers")
        return targets


PROBE_KEY = bytes([0x00, 0x10, 0x00])  # 0x1000 sub 0 as an SDO answer names it


def discover(link: Link, ids: Sequence[int]) -> tuple[dict[int, int], dict[int, Identity]]:
    """Every node of ``ids`` that answers the probe (answers per node: 2+ = a shared ID),
    and its identity.

    A probe answer after the probe's window (a slow device, a busy machine) still finds
    its node while the others are identified; with no answer at all, late answers get one
    SDO timeout before "nothing there"."""
    wanted = set(ids)

    def probe_answer(cob: int, data: bytes) -> bool:
        return (cob - SDO_TX) in wanted and len(data) == 8 and data[1:4] == PROBE_KEY

    answers: dict[int, int] = {}
    idents: dict[int, Identity] = {}
    with link.capture(probe_answer) as heard:
        fresh = {n: len(got) for n, got in link.probe(ids).items()}
        if not fresh:
            heard.wait_for(lambda f: True, link.timeout)
        while True:
            if not fresh:
                # found nodes are asked for 0x1000 again while identified: not counted
                for f in heard.snapshot():
                    n = f.cob_id - SDO_TX
                    if n not in answers:
                        fresh[n] = fresh.get(n, 0) + 1
            if not fresh:
                return answers, idents
            answers.update(fresh)
            idents.update(identify(link, sorted(fresh), fresh))
            fresh = {}


def select(link: Link, nodes: Sequence[int] | None) -> Selection:
    """Identify the named nodes, or with None every node that answers a probe."""
    if nodes is None:
        _, found = discover(link, ALL_IDS)
        if not found:
            raise NoResponse(f"no node answered on {link.describe()}",
                             hint="check power, wiring, termination and the bitrate (-b); "
                                  "`tkcli -b auto scan` tries every bitrate")
        return Selection(None, dict(sorted(found.items())))
    return Selection(list(nodes), identify(link, list(nodes)))


def not_tk_error(ident: Identity, action: str) -> NotTkActuator:
    return NotTkActuator(
        f"node {ident.node_id} is not a TK actuator: {ident.describe()}; {action}",
        node=ident.node_id, vendor_id=ident.vendor_id, product_code=ident.product_code,
        hint="tkcli writes TK parameters only to TK actuators; `tkcli sdo read|write` "
             "reaches any device")


def shared_error(ident: Identity, action: str) -> SharedId:
    serials = sorted(set(ident.serials))
    named = f" (serials {', '.join(map(str, serials))})" if len(serials) > 1 else ""
    count = max(ident.answers, len(serials))
    return SharedId(
        f"node ID {ident.node_id} is answered by {count} devices{named}: a write would "
        f"change all of them; {action}", node=ident.node_id, serials=serials,
        hint="connect the actuators one at a time and give each its own ID "
             "(tkcli set-node-id), or commission the factory batch (tkcli commission)")


def silent_error(silent: Sequence[Identity], total: int, action: str) -> TkError:
    first = silent[0]
    err = first.error
    if total == 1 and err is not None:
        return type(err)(f"{err.message}; {action}", hint=err.hint, node=err.node,
                         **err.details)
    return PartialFailure(
        "could not identify " + "; ".join(
            f"node {i.node_id}: {i.error.message if i.error else 'no identity'}"
            for i in silent) + f"; {action}", node=first.node_id,
        failed=[i.node_id for i in silent],
        hint="every named node must answer before anything is written; `tkcli scan` lists "
             "the nodes that answer")

