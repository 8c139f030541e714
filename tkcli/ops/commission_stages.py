"""Commissioning stages 3-6 (DESIGN §12), each a plan and a run over an existing job:

3. bitrate: the coordinated ``set-baud`` of the joints to the robot's rate; a declared
   device left at the old rate would be cut off, so that needs ``--cut-off-devices``.
4. configure: gains, mode and heartbeat of every joint (defaults, profile, the joint's own
   values) as one ``apply`` plan, saved; each node pinned to the serial stage 1 found.
5. verify: NMT reset of every joint (RAM reloads from EEPROM, as at a power-cycle), the
   boot-ups, then everything read back and compared with stage 4's file and the bitrate.
6. health: faults and history per joint, temperatures, supply voltage.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from tkcli.device.model import format_bitrate
from tkcli.errors import Mismatch, TkError, VerifyError
from tkcli.link import Link
from tkcli.ops import apply as apply_job
from tkcli.ops import baud as baud_job
from tkcli.ops import diff as diff_job
from tkcli.ops import faults as faults_job
from tkcli.ops import job, resets
from tkcli.ops import nmt as nmt_job
from tkcli.ops.backup import NodeConfig
from tkcli.ops.commission_find import AT_ID, Survey, at_rate
from tkcli.ops.compare import Present, read_present
from tkcli.ops.profiles import BusFile, NodeSpec


def joint_ids(survey: Survey) -> list[int]:
    return sorted(s.joint.node_id for s in survey.joints.values())


def robot_file(survey: Survey, baud_index: int | None = None) -> BusFile:
    """What stage 4 applies and stage 5 compares (with the bitrate's ``baud_index``): a
    bus file of the joints, each pinned to the serial found at its ID."""
    nodes: dict[int, NodeSpec] = {}
    for s in survey.joints.values():
        spec = dataclasses.replace(s.joint.spec(), serial=s.serial, baud=baud_index)
        spec.lines.update(s.joint.settings.lines)
        nodes[s.joint.node_id] = spec
    return BusFile(survey.robot.source, dict(sorted(nodes.items())),
                   f"robot {survey.robot.name}")


def baud_index(link: Link, rate: int) -> int:
    return next(i for i, r in link.model.baud_table.items() if r == rate)


# -- 3. bitrate --------------------------------------------------------------------------------


@dataclass(frozen=True)
class BitratePlan:
    target: int
    baud: baud_job.BaudPlan | None  # None: every joint is at the robot's rate already
    cut_off: tuple[str, ...] = ()  # declared devices that stay at the old rate

    @property
    def steps(self) -> tuple[job.Step, ...]:
        if self.baud is None:
            return (job.Step(None, job.NOTE, f"every joint is at {format_bitrate(self.target)}"
                                             "bit/s: nothing to change"),)
        return self.baud.steps


def plan_bitrate(link: Link, survey: Survey, *, cut_off_devices: bool = False,
                 allow_enabled: bool = False,
                 boot_timeout: float = resets.BOOT_TIMEOUT) -> BitratePlan:
    target = survey.target_rate
    moving = [s for s in survey.joints.values()
              if s.found is not None and s.found.rate != target]
    if not moving:
        at_rate(link, target)
        return BitratePlan(target, None)
    rate = moving[0].found.rate if moving[0].found is not None else target
    cut = tuple(sorted(name for name, f in survey.devices.items() if f.rate == rate))
    if cut and not cut_off_devices:
        listed = ", ".join(f"{n} (node {survey.devices[n].node_id})" for n in cut)
        raise Mismatch(
            f"the change to {format_bitrate(target)}bit/s would cut off the declared "
            f"device(s) {listed}, which stay at {format_bitrate(rate)}bit/s; nothing was "
            "written", node=survey.devices[cut[0]].node_id,
            hint="change those devices to the new rate with their own tool in the same "
                 "maintenance window and pass --cut-off-devices")
    at_rate(link, rate)
    index = baud_index(link, target)
    ids = sorted(s.joint.node_id for s in moving)
    bp = baud_job.plan(link, ids, index, boot_timeout=boot_timeout, allow_enabled=allow_enabled)
    return BitratePlan(target, bp, cut)


@dataclass
class BitrateResult:
    plan: BitratePlan
    baud: baud_job.BaudResult | None = None

    def failure(self) -> TkError | None:
        if self.baud is None:
            return None
        cmds = self.baud.plan.os_commands
        if cmds and self.baud.reset_sent and not self.baud.interrupted:
            rate = format_bitrate(self.plan.target)
            return VerifyError(
                f"the joints were reset to {rate}bit/s, but this interface's bitrate is the "
                "operating system's, so tkcli cannot follow them: not verified",
                hint="run " + "; ".join(cmds) + ", then `tkcli commission ROBOT --resume "
                     "RECORD` (stage 1 finds the joints at the new rate)")
        return self.baud.failure()

    def summary(self) -> str:
        rate = format_bitrate(self.plan.target)
        if self.baud is None:
            return f"every joint at {rate}bit/s already"
        ok = sum(1 for n in self.baud.nodes if n.verified)
        cut = f"; cut off: {', '.join(self.plan.cut_off)}" if self.plan.cut_off else ""
        return f"{ok} of {len(self.baud.nodes)} joint(s) moved to {rate}bit/s{cut}"


def run_bitrate(link: Link, plan: BitratePlan, survey: Survey, ctx: job.JobContext) \
        -> BitrateResult:
    if plan.baud is None:
        return BitrateResult(plan)
    r = baud_job.run(link, plan.baud, ctx)
    verified = {n.node_id for n in r.nodes if n.verified}
    for s in survey.joints.values():
        if s.found is not None and s.joint.node_id in verified:
            s.found = dataclasses.replace(s.found, rate=plan.target)
    return BitrateResult(plan, r)


# -- 4. configure ------------------------------------------------------------------------------


@dataclass(frozen=True)
class ConfigurePlan:
    apply: apply_job.ApplyPlan

    @property
    def steps(self) -> tuple[job.Step, ...]:
        return self.apply.steps


def plan_configure(link: Link, survey: Survey) -> ConfigurePlan:
    at_rate(link, survey.target_rate)
    return ConfigurePlan(apply_job.plan(link, robot_file(survey), None, True))


@dataclass
class ConfigureResult:
    plan: ConfigurePlan
    apply: apply_job.ApplyResult

    def failure(self) -> TkError | None:
        return self.apply.failure()

    def summary(self) -> str:
        outs = self.apply.outcomes
        written = sum(len(o.written) for o in outs)
        saved = sum(1 for o in outs if o.saved)
        return f"{written} value(s) written and verified, {saved} of {len(outs)} joint(s) " \
               "saved"


def run_configure(link: Link, plan: ConfigurePlan, ctx: job.JobContext) -> ConfigureResult:
    return ConfigureResult(plan, apply_job.run(link, plan.apply, ctx))


# -- 5. verify persistence ---------------------------------------------------------------------


@dataclass(frozen=True)
class VerifyPlan:
    reset: nmt_job.NmtPlan
    file: BusFile = field(repr=False)

    @property
    def steps(self) -> tuple[job.Step, ...]:
        return (*self.reset.steps,
                job.Step(None, job.READ, "every joint read back (identity, baud, mode, "
                                         "heartbeat, gains) and compared with the robot "
                                         "file, as `tkcli diff` does"))


def plan_verify(link: Link, survey: Survey, *, boot_timeout: float = resets.BOOT_TIMEOUT,
                allow_enabled: bool = False) -> VerifyPlan:
    at_rate(link, survey.target_rate)
    p = nmt_job.plan(link, "reset", joint_ids(survey), boot_timeout=boot_timeout,
                 allow_enabled=allow_enabled)
    return VerifyPlan(p, robot_file(survey, baud_index(link, survey.target_rate)))


@dataclass
class VerifyResult:
    plan: VerifyPlan
    reset: nmt_job.NmtResult
    diff: diff_job.DiffResult | None = None
    read_back: dict[int, NodeConfig] = field(default_factory=dict)
    error: TkError | None = None

    def failure(self) -> TkError | None:
        err = self.reset.failure()
        if err is not None:
            return err
        if self.error is not None:
            return self.error
        return self.diff.failure() if self.diff is not None else None

    def summary(self) -> str:
        booted = sum(1 for o in self.reset.outcomes if o.boot_up_heard)
        n = len(self.reset.outcomes)
        if self.diff is None:
            return f"{booted} of {n} joint(s) booted after the reset; not compared"
        d = len(self.diff.differences)
        return f"{booted} of {n} joint(s) reset and booted; read back: " + (
            "every value as configured" if d == 0 else f"{d} difference(s)")


def run_verify(link: Link, plan: VerifyPlan, ctx: job.JobContext) -> VerifyResult:
    r = nmt_job.run(link, plan.reset, ctx)
    res = VerifyResult(plan, r)
    if r.interrupted:
        return res
    ctx.tell("progress", "stage 5: reading every joint back", None, phase="verify-read")
    if ctx.stop is not None and ctx.stop.is_set():
        return res
    try:
        dp = diff_job.plan(link, plan.file, None)
        res.diff = diff_job.run(link, dp, ctx)
        present = read_present(link, list(dp.targets))
    except TkError as exc:
        res.error = exc
        return res
    res.read_back = {n: p.config for n, p in present.items() if isinstance(p, Present)}
    return res


# -- 6. health ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class HealthPlan:
    faults: faults_job.FaultsPlan

    @property
    def steps(self) -> tuple[job.Step, ...]:
        return self.faults.steps


def plan_health(link: Link, survey: Survey) -> HealthPlan:
    at_rate(link, survey.target_rate)
    ids = [s.joint.node_id for s in survey.joints.values() if s.status == AT_ID]
    return HealthPlan(faults_job.plan(link, ids or joint_ids(survey)))


@dataclass
class HealthResult:
    plan: HealthPlan
    faults: faults_job.FaultsResult

    def failure(self) -> TkError | None:
        return self.faults.failure()

    def summary(self) -> str:
        nodes = self.faults.nodes
        faulted = [nf.node_id for nf in nodes if nf.faulted]
        history = sum(len(nf.history or ()) for nf in nodes)
        temps = [nf.live.winding_temp for nf in nodes if nf.live.winding_temp is not None]
        hottest = f"; winding up to {max(temps):.1f} °C" if temps else ""
        state = f"fault active on node(s) {', '.join(map(str, faulted))}" if faulted else \
            "no active fault"
        return f"{state}; {history} fault(s) in the history{hottest}"

    def by_node(self) -> dict[int, faults_job.NodeFaults]:
        return {nf.node_id: nf for nf in self.faults.nodes}


def run_health(link: Link, plan: HealthPlan, ctx: job.JobContext) -> HealthResult:
    return HealthResult(plan, faults_job.run(link, plan.faults, ctx))

