"""Commissioning stage 1, find (DESIGN §12): who is on the bus, at both rates.

Every ID is probed at the robot's bitrate and at the factory bitrate and every node is
identified (§3.1). Joints already at their ID are matched by pinned serial, else by model;
foreign devices must be declared; wrong models, firmware outside the allowed range and a
duplicate on any ID but the factory ID are problems, each named by joint, that stop the run
before anything is written. Several nodes on the factory ID are the expected factory batch
(stage 2 resolves it). At the factory rate an LSS fastscan reset with the TK vendor fixed
tells whether unconfigured TK actuators wait there.

The node at the factory ID is the joint whose target that ID is only when its serial says
so (a pin or an earlier record of this robot) or when every other joint is already placed;
otherwise it is factory-fresh. The joint of the factory ID waits at the robot's parking ID
while the others are assigned (it would block the factory ID), and a node found there with
that joint's model is that joint.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from tkcli.device.model import format_bitrate, format_firmware
from tkcli.errors import (
    Interrupted,
    Mismatch,
    NotTkActuator,
    PartialFailure,
    SharedId,
    TkError,
)
from tkcli.link import Link, frames
from tkcli.link import lss as wire
from tkcli.link.lss import LssMaster
from tkcli.ops import identity, job, resets
from tkcli.ops.identity import ALL_IDS, Identity
from tkcli.ops.robot import Device, Joint, Robot

AT_ID, PARKED, MISPLACED = "at_id", "parked", "misplaced"


@dataclass(frozen=True)
class Found:
    """A node seen at one rate."""

    node_id: int
    rate: int
    ident: Identity
    firmware: int | None = None

    @property
    def serial(self) -> int | None:
        return self.ident.serial

    def where(self) -> str:
        return f"node {self.node_id} at {format_bitrate(self.rate)}bit/s"


@dataclass
class JointState:
    joint: Joint
    found: Found | None = None
    status: str | None = None  # at_id, parked, misplaced; None: not found

    @property
    def placed(self) -> bool:
        """At its ID, or waiting at the parking ID (the factory-ID joint)."""
        return self.status in (AT_ID, PARKED)

    @property
    def serial(self) -> int | None:
        return self.found.serial if self.found is not None else None


@dataclass
class Survey:
    """What stage 1 found; the later stages work from it."""

    robot: Robot
    bus: str
    joints: dict[str, JointState]
    fresh: list[Found] = field(default_factory=list)  # one entry per factory-ID answer set
    lss_unconfigured: bool = False  # unconfigured TK actuators answered LSS fastscan
    devices: dict[str, Found] = field(default_factory=dict)  # declared ones found
    problems: list[TkError] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def target_rate(self) -> int:
        return self.robot.buses[self.bus].bitrate

    @property
    def factory_rate(self) -> int:
        return self.robot.factory.bitrate

    @property
    def missing(self) -> list[JointState]:
        return [s for s in self.joints.values() if s.status is None]

    @property
    def fresh_count(self) -> int:
        return sum(max(1, f.ident.answers, len(set(f.ident.serials))) for f in self.fresh)

    def state(self, name: str) -> JointState:
        return self.joints[name]


@dataclass(frozen=True)
class FindPlan:
    bus: str
    simulated: bool
    robot: Robot
    robot_bus: str
    known: Mapping[int, str]  # serial -> joint name, from an earlier record of this robot
    steps: tuple[job.Step, ...]


def plan(link: Link, robot: Robot, bus: str, known: Mapping[int, str] | None = None) \
        -> FindPlan:
    target, factory = robot.buses[bus].bitrate, robot.factory.bitrate
    steps: list[job.Step] = []
    for rate in dict.fromkeys([target, factory]):
        r = format_bitrate(rate)
        steps += [
            job.Step(None, job.REOPEN, f"the bus at {r}bit/s"),
            job.Step(None, job.READ, f"SDO probe of node IDs 1-127 at {r}bit/s, every answer "
                                     "kept; identity (0x1018) of every node; firmware "
                                     "(0x2000) of the TK actuators",
                     tuple(frames.sdo_upload(n, 0x1000, 0) for n in ALL_IDS)),
        ]
    steps.append(job.Step(None, job.READ, "LSS fastscan reset and the TK vendor (are "
                                          "unconfigured TK actuators there?)",
                          (wire.fastscan(0, wire.CONFIRM, 0, 0),
                           wire.fastscan(link.model.vendor_id, 0, 0, 1))))
    return FindPlan(link.describe(), link.simulated, robot, bus, dict(known or {}),
                    tuple(steps))


@dataclass
class FindResult:
    plan: FindPlan
    survey: Survey
    interrupted: bool = False

    def failure(self) -> TkError | None:
        if self.interrupted:
            return Interrupted("stage 1 (find) interrupted; nothing was written")
        return combine(self.survey.problems)


def combine(errors: Sequence[TkError]) -> TkError | None:
    """One error for several (DESIGN §6): the same kind stays that kind, mixed ones are 7."""
    if not errors:
        return None
    if len(errors) == 1:
        return errors[0]
    text = "; ".join(e.message for e in errors)
    codes = {e.exit_code for e in errors}
    if len(codes) == 1:
        first = errors[0]
        return type(first)(text, hint=first.hint, node=first.node)
    return PartialFailure(text, node=errors[0].node,
                          hint="each problem is listed with its joint; fix them and run "
                               "the same command again")


def at_rate(link: Link, rate: int) -> None:
    if link.bitrate != rate:
        link.reopen(rate)


def run(link: Link, plan: FindPlan, ctx: job.JobContext) -> FindResult:
    robot, bus = plan.robot, plan.robot_bus
    survey = Survey(robot, bus, {j.name: JointState(j) for j in robot.joints_on(bus)})
    res = FindResult(plan, survey)
    seen: dict[int, dict[int, Found]] = {}
    with resets.stop_on_sigint(ctx) as stop:
        for rate in dict.fromkeys([survey.target_rate, survey.factory_rate]):
            if stop.is_set():
                break
            ctx.tell("progress", f"stage 1: probing node IDs 1-127 at {format_bitrate(rate)}"
                                 "bit/s", None, phase=f"find-{format_bitrate(rate)}")
            at_rate(link, rate)
            try:
                seen[rate] = _discover(link, rate)
            except Interrupted:
                stop.set()
                break
        if not stop.is_set():
            at_rate(link, survey.factory_rate)
            survey.lss_unconfigured = _lss_unconfigured(link)
        res.interrupted = stop.is_set()
    if not res.interrupted:
        _classify(survey, seen, plan.known)
        _firmware(survey)
    return res


def _discover(link: Link, rate: int) -> dict[int, Found]:
    _, idents = identity.discover(link, ALL_IDS)
    tk = [n for n, i in idents.items() if i.kind == "tk"]
    fw = link.read_many(tk, [link.model.param("firmware_version")]) if tk else {}
    out = {}
    for n, ident in sorted(idents.items()):
        value = fw.get(n, [None])[0]
        out[n] = Found(n, rate, ident, value if isinstance(value, int) else None)
    return out


def _lss_unconfigured(link: Link) -> bool:
    master = LssMaster(link)
    with master.session():
        if not master.any_unconfigured():
            return False
        return master.answered(wire.fastscan(link.model.vendor_id, 0, 0, 1))


def _classify(survey: Survey, seen: dict[int, dict[int, Found]],
              known: Mapping[int, str]) -> None:
    robot = survey.robot
    bus = survey.bus
    fid = robot.factory.node_id
    frate = survey.factory_rate
    by_id = {j.node_id: j for j in robot.joints_on(bus)}
    devices = {d.node_id: d for d in robot.devices_on(bus)}
    pins = {j.serial: j for j in robot.joints_on(bus) if j.serial is not None}
    parking = robot.parking_id(bus)
    factory_node: Found | None = None
    later: list[Found] = []
    for rate, nodes in seen.items():
        for n, f in nodes.items():
            ident = f.ident
            if n in devices:
                _device(survey, devices[n], f)
                continue
            if n == fid and rate == frate:
                if ident.shared:
                    survey.fresh.append(f)
                elif ident.kind == "tk":
                    factory_node = f  # decided once the others are placed
                else:
                    _other(survey, f, by_id.get(n))
                continue
            if ident.shared:
                j = by_id.get(n)
                serials = ", ".join(map(str, sorted(set(ident.serials))))
                who = f"joint {j.name}: " if j is not None else ""
                survey.problems.append(SharedId(
                    f"{who}node ID {n} at {format_bitrate(rate)}bit/s is answered by "
                    f"{max(ident.answers, 2)} devices (serials {serials or '?'}); only the "
                    f"factory ID {_fid(robot)} may hold a factory batch", node=n,
                    hint="disconnect one of them (or give it another ID with the other "
                         "disconnected), then run the same command again"))
            elif ident.kind != "tk":
                _other(survey, f, by_id.get(n))
            else:
                later.append(f)
    for f in later:
        _tk_node(survey, f, by_id, pins, known, parking, frate)
    if factory_node is not None:
        _factory_node(survey, factory_node, pins, known)


def _fid(robot: Robot) -> str:
    fid = robot.factory.node_id
    return str(fid) if fid is not None else "(none: unconfigured)"


def _device(survey: Survey, device: Device, f: Found) -> None:
    if f.ident.shared:
        survey.problems.append(SharedId(
            f"device {device.name}: node ID {f.node_id} is answered by "
            f"{max(f.ident.answers, 2)} devices", node=f.node_id,
            hint="two devices share the declared device's ID; disconnect one"))
        return
    survey.devices[device.name] = f


def _other(survey: Survey, f: Found, joint: Joint | None) -> None:
    """A foreign or unidentified node that the robot file does not declare."""
    ident = f.ident
    if ident.kind == "unidentified":
        who = f"joint {joint.name}: " if joint is not None else ""
        err = ident.error
        survey.problems.append(PartialFailure(
            f"{who}{f.where()} answered but could not be identified"
            + (f" ({err.message})" if err is not None else ""), node=f.node_id,
            hint="check that node, then run the same command again"))
        return
    who = f"joint {joint.name}: " if joint is not None else ""
    survey.problems.append(NotTkActuator(
        f"{who}{f.where()} is not a TK actuator ({ident.describe()}) and the robot file "
        f"does not declare it; nothing was written to it", node=f.node_id,
        hint=f"declare it under devices: (e.g. `devices: {{name: {{node_id: {f.node_id}}}}}`) "
             "so commissioning goes around it, or disconnect it"))


def _tk_node(survey: Survey, f: Found, by_id: Mapping[int, Joint],
             pins: Mapping[int, Joint], known: Mapping[int, str], parking: int | None,
             frate: int) -> None:
    """A TK actuator that is not on the factory ID."""
    n, serial = f.node_id, f.serial
    joint = by_id.get(n)
    named = pins.get(serial) if serial is not None else None
    if named is None and serial is not None and serial in known:
        named = survey.robot.joint(known[serial]) \
            if known[serial] in survey.joints else None
    if joint is not None and (named is None or named is joint):
        _place(survey, joint, f, AT_ID)
        return
    factory_joint = _factory_joint(survey)
    if n == parking and f.rate == frate and factory_joint is not None and joint is None \
            and (named is None or named is factory_joint):
        _place(survey, factory_joint, f, PARKED)
        return
    if named is not None:
        _place(survey, named, f, MISPLACED)
        return
    where = f.where()
    if joint is not None:
        # a pin of another joint names this serial: the wrong actuator is at this ID
        survey.problems.append(Mismatch(
            f"joint {joint.name}: {where} is serial {serial}, which the robot file pins to "
            f"another joint", node=n, hint="swap the actuators or fix the serial pins"))
        return
    survey.problems.append(Mismatch(
        f"{where} is a TK actuator ({f.ident.model_name or 'unknown model'}, serial "
        f"{serial}) that is not a joint of robot {survey.robot.name}; nothing was written "
        "to it", node=n, hint="disconnect it, or declare it under devices: so "
                              "commissioning goes around it"))


def _factory_joint(survey: Survey) -> Joint | None:
    fid = survey.robot.factory.node_id
    return next((s.joint for s in survey.joints.values() if s.joint.node_id == fid), None)


def _factory_node(survey: Survey, f: Found, pins: Mapping[int, Joint],
                  known: Mapping[int, str]) -> None:
    """The one TK actuator on the factory ID: its joint, or factory-fresh."""
    serial = f.serial
    joint = _factory_joint(survey)
    named = pins.get(serial) if serial is not None else None
    if named is None and serial is not None and serial in known \
            and known[serial] in survey.joints:
        named = survey.robot.joint(known[serial])
    others_placed = all(s.placed for s in survey.joints.values()
                        if joint is None or s.joint is not joint)
    if joint is not None and (named is joint or (named is None and others_placed)):
        state = survey.joints[joint.name]
        if state.status is None:
            _place(survey, joint, f, AT_ID)
            return
    survey.fresh.append(f)


def _place(survey: Survey, joint: Joint, f: Found, status: str) -> None:
    state = survey.joints[joint.name]
    if state.found is not None:
        survey.problems.append(Mismatch(
            f"joint {joint.name} is found twice: {state.found.where()} and {f.where()}; "
            "after the bitrate change they would share one ID", node=f.node_id,
            hint="disconnect the one that is not this joint"))
        return
    problem = check_joint(survey, joint, f)
    if problem is not None:
        survey.problems.append(problem)
        return
    state.found, state.status = f, status


def check_joint(survey: Survey, joint: Joint, f: Found) -> TkError | None:
    """Model, pinned serial and firmware of the actuator that is (or would be) ``joint``."""
    ident = f.ident
    if joint.serial is not None and ident.serial != joint.serial:
        return Mismatch(f"joint {joint.name}: {f.where()} is serial {ident.serial}, the "
                        f"robot file pins serial {joint.serial}", node=f.node_id,
                        hint="connect the pinned actuator, or change the pin")
    if ident.product_code != joint.product_code:
        return Mismatch(f"joint {joint.name}: {f.where()} is a "
                        f"{ident.model_name or f'product 0x{ident.product_code or 0:08X}'} "
                        f"(serial {ident.serial}), the robot file says {joint.model}",
                        node=f.node_id, hint="connect the right actuator, or fix the model "
                                             "in the robot file")
    fw_range = joint.settings.firmware
    if fw_range is not None and f.firmware is not None and not fw_range.allows(f.firmware):
        return Mismatch(f"joint {joint.name}: firmware {format_firmware(f.firmware)} of "
                        f"serial {ident.serial} ({f.where()}) is outside the allowed "
                        f"range {fw_range.text}", node=f.node_id,
                        hint="update the actuator's firmware, or widen 'firmware' in the "
                             "robot file")
    return None


def _firmware(survey: Survey) -> None:
    """Mixed firmware is worth a warning even inside the allowed range."""
    versions: dict[int, list[str]] = {}
    for s in survey.joints.values():
        if s.found is not None and s.found.firmware is not None:
            versions.setdefault(s.found.firmware, []).append(s.joint.name)
    for f in survey.fresh:
        if f.firmware is not None and not f.ident.shared:
            versions.setdefault(f.firmware, []).append(f"serial {f.serial} (fresh)")
    if len(versions) > 1:
        parts = "; ".join(f"{format_firmware(v)}: {', '.join(names)}"
                          for v, names in sorted(versions.items(), reverse=True))
        survey.warnings.append(f"mixed firmware on the bus: {parts}")
