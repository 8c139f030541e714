"""tune: the one job that moves a joint: a bounded impedance step response (DESIGN §14).

``plan`` checks everything before the first write: the request (step within the cap, the
target within ±π), the identity (a TK actuator of a known model: its inertia and friction
give the prediction), the drive (no fault, not enabled by someone else), the gains, and
the predicted peak inside the position limit. It reads what it must put back (θ_ref,
gains, mode; the NMT state from the node's heartbeat) and predicts each gain set's
response.

``run`` then, per gain set (``--compare`` runs several in turn): writes the trial gains,
θ_ref = the present angle and impedance mode, enables through the CiA 402 transitions
(Shutdown, Switch On, Enable Operation, each confirmed by the statusword), holds for a
moment, steps θ_ref by the step, samples θ, θ̇ and τ every cycle for the duration, steps
back, samples again, and disables (Disable Operation, Shutdown, Disable Voltage). Every
cycle sends θ_ref and the controlword (the command stream a CiA 402 drive's watchdog
expects). A fault, an EMCY, a missed sample deadline (a request of the cycle unanswered
for three sample periods), a bus error or Ctrl-C ends the motion with a quick stop, then
disable. At the end, whatever happened: θ_ref, the gains (unless ``keep``), the mode and
the NMT state are put back as they were, each write read back. If the bus is lost, the
drive's own fieldbus timeout (500 ms without a command) is the backstop.

The motion itself is in :mod:`tkcli.ops.tune_cycle`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from tkcli.device import cia402
from tkcli.device.model import DeviceModel, Param, Value
from tkcli.device.physics import JointPhysics, physics_of
from tkcli.errors import (
    BusError,
    FaultActive,
    Interrupted,
    Mismatch,
    NoResponse,
    TkError,
    UsageError,
)
from tkcli.link import Link
from tkcli.link import frames as can_frames
from tkcli.link.frames import HEARTBEAT, NMT_STATES
from tkcli.ops import identity, job, pdo_sampling, tune_journal
from tkcli.ops.identity import Identity
from tkcli.ops.pdo_sampling import SyncSampling
from tkcli.ops.step_response import Metrics, Prediction, predict
from tkcli.ops.tune_journal import Restore
from tkcli.ops.write import check_tau_sat, shown

DEFAULT_STEP_CAP = 0.25  # rad
DEFAULT_DURATION = 1.0  # s per direction
DEFAULT_RATE = 500.0  # Hz
HOLD = 0.05  # s sampled at θ_ref = the start angle before the step
STATUS_EVERY = 5  # cycles between controlword writes and statusword reads (EMCY says a
# fault at once; 10 ms of controlwords keep a 500 ms watchdog fed with a wide margin)
COMMAND_GAP = 0.05  # s: the longest time between controlwords at any --rate (a tenth of
# the 500 ms fieldbus timeout; at 10 Hz every fifth cycle would be the whole timeout)
ENABLE_TIMEOUT = 0.5  # s each CiA 402 transition may take
STOP_TIMEOUT = 0.5  # s a quick stop may take to bring the joint to rest
REST_VELOCITY = 0.01  # rad/s: at rest after a quick stop
DEADLINE_PERIODS = 3  # no answer for this many sample periods ends the motion
HEARTBEAT_MARGIN = 0.25  # s beyond one heartbeat period
IMPEDANCE = "impedance"
GAINS = ("kp", "kd", "tau_sat")
PLANNING_PARAMS = ("position", "theta_ref", "kp", "kd", "tau_sat", "control_mode",
                   "statusword", "last_fault", "heartbeat")

# how a gain set's motion ended
COMPLETED, FAULT, EMCY, DEADLINE, BUS_ERROR, INTERRUPTED, FAILED, NOT_RUN = (
    "completed", "fault", "emcy", "deadline", "bus_error", "interrupted", "failed",
    "not_run")


@dataclass(frozen=True)
class GainSpec:
    """A gain set as the user named it: some of kp, kd, tau_sat (the rest: as they are)."""

    name: str
    values: Mapping[str, float]


@dataclass(frozen=True)
class GainSet:
    name: str
    kp: float
    kd: float
    tau_sat: float


@dataclass(frozen=True)
class Before:
    """What planning read: the state the job puts back."""

    position: float
    theta_ref: float
    kp: float
    kd: float
    tau_sat: float
    control_mode: int
    statusword: int
    last_fault: int
    heartbeat_ms: int
    nmt_state: str | None  # from a heartbeat; None: not known (heartbeat off)

    def value(self, name: str) -> float:
        return float(getattr(self, name))


def check_request(step: float, max_step: float, duration: float, rate: float) -> None:
    """The bounds of DESIGN §14 that need no bus (UsageError, exit 2, nothing sent)."""
    if not math.isfinite(max_step) or not 0 < max_step <= math.pi:
        raise UsageError(f"--max-step {max_step:g} is out of range; allowed: above 0 up to "
                         "pi (3.14159) rad")
    if not math.isfinite(step) or step == 0:
        raise UsageError("--step must be a non-zero angle in rad, e.g. --step 0.1")
    if abs(step) > max_step:
        raise UsageError(f"--step {step:g} rad is beyond the cap of {max_step:g} rad; "
                         "allowed: a step of at most --max-step (default "
                         f"{DEFAULT_STEP_CAP:g} rad)", hint="raise --max-step if the "
                         "joint can take it")
    if not math.isfinite(duration) or not 0.05 <= duration <= 10:
        raise UsageError(f"--duration {duration:g} s is out of range; allowed: 0.05 to 10 s")
    if not math.isfinite(rate) or not 10 <= rate <= 1000:
        raise UsageError(f"--rate {rate:g} Hz is out of range; allowed: 10 to 1000 Hz")


@dataclass(frozen=True)
class TunePlan:
    bus: str
    simulated: bool
    model: DeviceModel = field(repr=False, compare=False)
    ident: Identity
    physics: JointPhysics
    before: Before
    step: float  # rad
    max_step: float
    duration: float  # s per direction
    rate: float  # Hz
    sets: tuple[GainSet, ...]
    predictions: tuple[Prediction, ...]
    keep: bool
    reads: tuple[job.Step, ...]
    journal_dir: Path | None = None  # where the journal of this tune is kept (None: not)
    sync: SyncSampling | None = None  # sampled by SYNC + TPDO; None: over SDO
    sdo_why: str = ""  # why not by SYNC

    @property
    def node_id(self) -> int:
        return self.ident.node_id

    @property
    def period(self) -> float:
        return 1.0 / self.rate

    @property
    def deadline(self) -> float:
        return DEADLINE_PERIODS * self.period

    @property
    def status_every(self) -> int:
        """Cycles between controlword writes (and statusword reads over SDO): every
        fifth, or more often where five periods exceed :data:`COMMAND_GAP`."""
        return max(1, min(STATUS_EVERY, int(self.rate * COMMAND_GAP + 1e-9)))

    @property
    def target(self) -> float:
        return self.before.position + self.step

    @property
    def trial(self) -> bool:
        """Gains other than the present ones are written (and put back unless keep)."""
        return any(self.gain_writes(i) for i in range(len(self.sets)))

    def gain_writes(self, i: int) -> list[tuple[str, float]]:
        """The gains set ``i`` writes: what differs from the gains in force before it."""
        prev = self.sets[i - 1] if i else None
        out = []
        for name in GAINS:
            want = float(getattr(self.sets[i], name))
            have = float(getattr(prev, name)) if prev else self.before.value(name)
            if not _same(want, have):
                out.append((name, want))
        return out

    def restores(self, keep_last: bool) -> list[tuple[str, float]]:
        """What is put back at the end: θ_ref, the gains (unless kept), the mode."""
        out: list[tuple[str, float]] = [("theta_ref", self.before.theta_ref)]
        last = self.sets[-1]
        if not keep_last:
            out += [(name, self.before.value(name)) for name in GAINS
                    if not _same(float(getattr(last, name)), self.before.value(name))]
        if self.before.control_mode != self.model.modes[IMPEDANCE]:
            out.append(("control_mode", float(self.before.control_mode)))
        return out

    @property
    def nmt_back(self) -> str | None:
        """The NMT command that puts the state back (None: it stays operational)."""
        return None if self.before.nmt_state == "operational" else "preop"

    @property
    def steps(self) -> tuple[job.Step, ...]:
        return tuple(self.reads) + tuple(_run_steps(self))


def _same(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-6)


def gain_specs(model: DeviceModel, options: Mapping[str, float | None],
               profile: str | None = None, compare: Sequence[str] = ()) -> list[GainSpec]:
    """The gain sets asked for: ``compare``'s profiles, or one trial set (a profile with
    the options over it), or none (the present gains). UsageError on a bad combination."""
    from tkcli.ops.profiles import load_gain_profile

    given = {k: float(v) for k, v in options.items() if v is not None and k in GAINS}
    if compare:
        if given or profile:
            raise UsageError("--compare runs its own gain sets: it does not combine with "
                             "--kp, --kd, --tau-sat or --profile")
        out = []
        for name in compare:
            prof = load_gain_profile(name, model)
            out.append(GainSpec(prof.name, {k: v for k, v in prof.values.items()
                                           if k in GAINS}))
        return out
    if profile is None and not given:
        return []
    values: dict[str, float] = {}
    name = "trial"
    if profile is not None:
        prof = load_gain_profile(profile, model)
        values.update({k: v for k, v in prof.values.items() if k in GAINS})
        name = prof.name if not given else f"{prof.name}+options"
    values.update(given)
    return [GainSpec(name, values)]


def gain_sets(model: DeviceModel, specs: Sequence[GainSpec], before: Before,
              ident: Identity) -> tuple[GainSet, ...]:
    """Each named set over the present gains; τ_sat checked against the rated torque."""
    out = []
    for spec in specs or [GainSpec("present", {})]:
        values = {k: before.value(k) for k in GAINS}
        values.update({k: float(v) for k, v in spec.values.items() if k in GAINS})
        for k, v in values.items():
            model.parse_value(model.param(k), v, maximum=math.inf if k == "tau_sat" else None)
        check_tau_sat(values["tau_sat"], ident)
        if values["kp"] <= 0:
            raise UsageError(f"gain set {spec.name!r}: kp = 0 has no step response; allowed: "
                             "kp above 0 (up to 500 Nm/rad)", node=ident.node_id,
                             hint="give --kp, or a profile with kp")
        out.append(GainSet(spec.name, values["kp"], values["kd"], values["tau_sat"]))
    return tuple(out)


def plan(link: Link, node: int, step: float, *, specs: Sequence[GainSpec] = (),
         max_step: float = DEFAULT_STEP_CAP, duration: float = DEFAULT_DURATION,
         rate: float = DEFAULT_RATE, keep: bool = False,
         journal_dir: Path | None = None) -> TunePlan:
    """Every check before the first write (nothing written), and what will be put back;
    with ``journal_dir`` an unfinished earlier tune of the actuator is refused (exit 9)
    and this one keeps its journal there while it runs (:mod:`tkcli.ops.tune_journal`)."""
    check_request(step, max_step, duration, rate)
    if keep and len(specs) != 1:
        raise UsageError("--keep keeps one trial gain set: give --kp, --kd or --profile "
                         "(not --compare)")
    model = link.model
    selection = identity.select(link, [node])
    ident = selection.require_targets("nothing was written; tune moves only TK actuators")[0]
    unfinished = tune_journal.read(journal_dir, ident.serial)
    if unfinished is not None:
        raise tune_journal.unfinished_error(unfinished, node)
    try:
        jp = physics_of(ident.model)
    except ValueError as exc:
        raise UsageError(f"node {node}: the model file of {ident.model_name} is not usable "
                         f"for tune: {exc}", node=node) from None
    if jp is None:
        what = ident.model_name or f"product 0x{ident.product_code or 0:08X}"
        raise UsageError(f"node {node}: tune needs the actuator's model ({what}): its "
                         "inertia and friction predict the response and bound the step; "
                         "nothing was written", node=node,
                         hint="add a model file with inertia_kg_m2 to "
                              "$XDG_CONFIG_HOME/tkcli/models/ (see README, Actuator models)")
    before = _read_before(link, node, ident)
    sw = before.statusword
    if sw & cia402.FAULT_BIT:
        from tkcli.ops.faults import fault_text

        raise FaultActive(f"node {node} has an active fault "
                          f"({fault_text(model, before.last_fault)}); nothing was written",
                          node=node, hint=f"clear it first: tkcli faults {node} --clear")
    state = cia402.decode_state(sw)
    if state in ("operation_enabled", "quick_stop_active"):
        raise Mismatch(f"the drive of node {node} is already enabled "
                       f"({cia402.NAMES[state]}): another controller may be driving it; "
                       "tune enables and disables the drive itself; nothing was written",
                       node=node, hint="disable the drive first and bring the joint to rest")
    sets = gain_sets(model, specs, before, ident)
    limit = model.limits["position_limit_rad"]
    target = before.position + step
    if abs(target) > limit:
        raise UsageError(f"node {node}: the target {target:+.4f} rad (from {before.position:+.4f}"
                         f" rad) is beyond ±π, the position limit; nothing was written",
                         node=node, hint="step the other way, or move the joint first")
    predictions = tuple(predict(jp, s.kp, s.kd, step, s.tau_sat) for s in sets)
    for s, p in zip(sets, predictions):
        peak = before.position + step * (1.0 + (p.overshoot if not p.approximate
                                                or p.underdamped else 0.0))
        if abs(peak) > limit:
            raise UsageError(f"node {node}, gain set {s.name!r}: the predicted overshoot "
                             f"({p.overshoot:.0%}) would carry the joint to {peak:+.3f} rad, "
                             "beyond ±π (the position limit); nothing was written",
                             node=node, hint="a smaller step, or step away from the limit")
    if before.heartbeat_ms:
        # last, once everything else passed: it waits up to one heartbeat period
        before = replace(before, nmt_state=_nmt_state(link, node, before.heartbeat_ms))
    found = pdo_sampling.detect(link, [node])[node]
    sync = found if isinstance(found, SyncSampling) else None
    reads = [*identity.identify_steps([node]),
             job.reads_step(node, ", ".join(PLANNING_PARAMS), "what is put back; no fault, "
                                                              "not enabled")]
    if before.heartbeat_ms:
        reads.append(job.Step(node, job.LISTEN, f"listen for node {node}'s heartbeat (its NMT "
                                                f"state), at most {_listen(before):g} s"))
    reads.append(job.reads_step(node, "0x1005, 0x1800-0x1803:1-2, 0x1A00-0x1A03",
                                "which TPDOs a SYNC brings: " + (
                                    sync.text() if sync else f"none, SDO ({found})")))
    return TunePlan(link.describe(), link.simulated, model, ident, jp, before, step,
                    max_step, duration, rate, sets, predictions, keep, tuple(reads),
                    journal_dir, sync, found if isinstance(found, str) else "")


def _listen(before: Before) -> float:
    return round(before.heartbeat_ms / 1000.0 + HEARTBEAT_MARGIN, 3)


def _read_before(link: Link, node: int, ident: Identity) -> Before:
    from tkcli.ops.values import to_si

    model = link.model
    params = [model.param(n) for n in PLANNING_PARAMS]
    got = link.read_many([node], params)[node]
    values: dict[str, Value] = {}
    for p, v in zip(params, got):
        if isinstance(v, TkError):
            raise type(v)(f"{v.message}; nothing was written", hint=v.hint, node=node,
                          **v.details)
        values[p.name] = to_si(p, v, ident.model)
    hb = int(values["heartbeat"])
    return Before(float(values["position"]), float(values["theta_ref"]),
                  float(values["kp"]), float(values["kd"]), float(values["tau_sat"]),
                  int(values["control_mode"]), int(values["statusword"]),
                  int(values["last_fault"]), hb, None)


def _nmt_state(link: Link, node: int, heartbeat_ms: int) -> str | None:
    """The state byte of the node's next heartbeat (CANopen has no SDO object for it)."""
    with link.capture(lambda cob, data: cob == HEARTBEAT + node and len(data) >= 1) as cap:
        frame = cap.wait_for(lambda f: True, heartbeat_ms / 1000.0 + HEARTBEAT_MARGIN)
    if frame is None:
        return None
    state = NMT_STATES.get(frame.data[0] & 0x7F)
    return "pre-operational" if state == "boot-up" else state


# -- the steps of a run ----------------------------------------------------------------------


def _cw_step(n: int, model: DeviceModel, value: int, text: str) -> job.Step:
    return job.write_step(n, model.param("controlword"), value, f"0x{value:04X} ({text})")


def _write_and_verify(n: int, model: DeviceModel, name: str, value: float) -> list[job.Step]:
    p = model.param(name)
    v: Value = int(value) if p.enum == "modes" else float(value)
    return [job.write_step(n, p, v, shown(model, p, v)),
            job.read_step(n, f"{p.name} ({p.object})", p.index, p.subindex,
                          "read back, verify")]


def enable_steps(n: int, model: DeviceModel) -> list[job.Step]:
    out = []
    for cw, text, state in ((cia402.CW_SHUTDOWN, "Shutdown", "Ready To Switch On"),
                            (cia402.CW_SWITCH_ON, "Switch On", "Switched On"),
                            (cia402.CW_ENABLE_OPERATION, "Enable Operation",
                             "Operation Enabled")):
        out.append(_cw_step(n, model, cw, text))
        out.append(job.Step(n, job.POLL, f"SDO read  node {n} statusword (0x6041) until "
                                         f"{state}, at most {ENABLE_TIMEOUT:g} s"))
    return out


def disable_steps(n: int, model: DeviceModel) -> list[job.Step]:
    return [_cw_step(n, model, cia402.CW_SWITCH_ON, "Disable Operation"),
            _cw_step(n, model, cia402.CW_SHUTDOWN, "Shutdown"),
            _cw_step(n, model, cia402.CW_DISABLE_VOLTAGE, "Disable Voltage"),
            job.read_step(n, "statusword (0x6041)", 0x6041, 0,
                          "Switch On Disabled: the drive is off")]


def _cycle_text(plan: TunePlan, ref: str, seconds: float, what: str) -> str:
    n = plan.node_id
    if plan.sync is not None:
        return (f"every {plan.period * 1000:g} ms for {seconds:g} s ({what}): SDO write node "
                f"{n} theta_ref (0x2012) = {ref} ({_every(plan)} also "
                "controlword (0x6040) = 0x000F, the command the watchdog counts); SYNC "
                f"{can_frames.sync(plan.sync.sync_cob).text}; the TPDOs "
                + ", ".join(f"0x{c:03X}" for c in sorted(plan.sync.cob_ids))
                + " bring statusword, position, velocity, torque; a TPDO missing after "
                f"{plan.deadline * 1000:g} ms ends the motion")
    return (f"every {plan.period * 1000:g} ms for {seconds:g} s ({what}): SDO write node {n} "
            f"theta_ref (0x2012) = {ref}; read position (0x6064), velocity (0x606C), torque "
            f"(0x6077); {_every(plan)} also controlword (0x6040) = 0x000F (the "
            "command the watchdog counts) and read statusword (0x6041); a request "
            f"unanswered for {plan.deadline * 1000:g} ms ends the motion")


def _every(plan: TunePlan) -> str:
    k = plan.status_every
    return "every cycle" if k == 1 else "every 2nd cycle" if k == 2 else \
        "every 3rd cycle" if k == 3 else f"every {k}th cycle"


def _run_steps(plan: TunePlan) -> list[job.Step]:
    n, model = plan.node_id, plan.model
    out: list[job.Step] = []
    if plan.journal_dir is not None:
        where = tune_journal.path_of(plan.journal_dir, plan.ident.serial or 0)
        out.append(job.Step(n, job.BACKUP, f"write the journal {where} (what is put back, "
                                           "for `tune --recover`)"))
    if plan.before.nmt_state != "operational":
        out.append(job.nmt_step(n, "start", "NMT operational"))
    impedance = model.modes[IMPEDANCE]
    for i, s in enumerate(plan.sets):
        start = plan.before.position
        later = " (the angle read just before)" if i else ""
        out.append(job.Step(n, job.NOTE, f"gain set {s.name!r}: kp {s.kp:g} Nm/rad, kd "
                                         f"{s.kd:g} Nm·s/rad, tau_sat {s.tau_sat:g} Nm"))
        for name, value in plan.gain_writes(i):
            out += _write_and_verify(n, model, name, value)
        if i:
            out.append(job.read_step(n, "position (0x6064)", 0x6064, 0,
                                     "the present angle, where the joint stands now"))
        out += [_theta_step(n, model, start, f"the present angle{later}")]
        if i == 0 and plan.before.control_mode != impedance:
            out += _write_and_verify(n, model, "control_mode", impedance)
        out += enable_steps(n, model)
        t = "the present angle" if i else f"{start:+.6g} rad"
        out.append(job.Step(n, job.POLL, _cycle_text(plan, t, HOLD, "hold")))
        out.append(_theta_step(n, model, start + plan.step,
                               f"start {plan.step:+g} rad: the step"))
        out.append(job.Step(n, job.POLL, _cycle_text(plan, "the target", plan.duration,
                                                     "the step response")))
        out.append(_theta_step(n, model, start, "the start angle: the step back"))
        out.append(job.Step(n, job.POLL, _cycle_text(plan, "the start angle", plan.duration,
                                                     "the way back")))
        out += disable_steps(n, model)
    out.append(job.Step(n, job.NOTE, "on a fault, an EMCY, a missed sample deadline, a bus "
                                     "error or Ctrl-C: controlword 0x0002 (Quick Stop), "
                                     f"read velocity until at rest (at most "
                                     f"{STOP_TIMEOUT:g} s), 0x0000 (Disable Voltage); "
                                     "then what follows"))
    for name, value in plan.restores(plan.keep):
        out += _write_and_verify(n, model, name, value)
    if plan.nmt_back:
        out.append(job.nmt_step(n, plan.nmt_back, "put the NMT state back: "
                                + (plan.before.nmt_state or "not known (heartbeat off): "
                                   "PRE-OPERATIONAL, the state after boot")))
    if plan.journal_dir is not None:
        out.append(job.Step(n, job.NOTE, "remove the journal once everything is put back"))
    return out


def _theta_step(n: int, model: DeviceModel, value: float, text: str) -> job.Step:
    p = model.param("theta_ref")
    return job.write_step(n, p, float(value), f"{shown(model, p, float(value))} ({text})")


def run(link: Link, plan: TunePlan, ctx: job.JobContext) -> TuneResult:
    """Every gain set of ``plan`` in turn, then everything put back (see the docstring)."""
    from tkcli.ops import tune_cycle

    return tune_cycle.run(link, plan, ctx)


# -- the result ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Sample:
    t: float  # s since the step (negative: holding before it)
    phase: str  # hold, step, back
    theta_ref: float  # rad, as sent in this cycle
    position: float  # rad
    velocity: float  # rad/s
    torque: float  # Nm


@dataclass(frozen=True)
class Sampling:
    """How the samples came: their count, rate, and the spread of their intervals."""

    samples: int
    rate_hz: float
    interval_p50_s: float
    interval_p99_s: float
    interval_max_s: float
    late_cycles: int  # cycles that started more than a period late (their slot skipped)


@dataclass
class TuneRun:
    """One gain set's motion: what it measured and how it ended."""

    gains: GainSet
    prediction: Prediction
    step: float  # rad
    start: float | None = None  # rad
    samples: list[Sample] = field(default_factory=list)
    metrics: Metrics | None = None
    sampling: Sampling | None = None
    ended: str = NOT_RUN
    error: TkError | None = None
    fault_code: int = 0  # the TK fault that ended it (EMCY or 0x2040)
    enabled: bool = False  # Operation Enabled was reached
    stopped: bool = False  # a quick stop was sent
    disabled: bool | None = None  # confirmed disabled afterwards (None: not enabled)
    drive_state: str | None = None  # after the disable
    holding_torque: float = 0.0  # Nm, before the step
    late_cycles: int = 0

    @property
    def target(self) -> float | None:
        return None if self.start is None else self.start + self.step


@dataclass
class TuneResult:
    plan: TunePlan
    runs: list[TuneRun]
    restores: list[Restore] = field(default_factory=list)
    nmt_sent: str | None = None  # the NMT command sent at the end
    nmt_started: bool = False
    interrupted: bool = False
    error: TkError | None = None  # a failure outside a run (the bus, the restore)

    def failure(self) -> TkError | None:
        return tune_failure(self)


def tune_failure(r: TuneResult) -> TkError | None:
    """Exit codes (DESIGN §6): 130 interrupted, 8 a fault ended a step, 4 a missed
    deadline, 3 the bus, else the first error; a value not put back is reported too."""
    n = r.plan.node_id
    undone = [x for x in r.restores if not x.ok]
    leftover = ""
    if undone:
        leftover = "; not put back: " + ", ".join(
            f"{x.param.name} = {_shown(r.plan.model, x.param, x.value)}" for x in undone)
    not_off = [run for run in r.runs if run.disabled is False]
    if not_off:
        leftover += ("; the drive could not be confirmed disabled: its fieldbus timeout "
                     "(no command for 500 ms) is the backstop")
    if r.interrupted:
        return Interrupted(f"tune interrupted; node {n}: " + account(r) + leftover, node=n)
    for run in r.runs:
        if run.ended in (FAULT, EMCY):
            from tkcli.ops.faults import fault_text

            code = fault_text(r.plan.model, run.fault_code) if run.fault_code else \
                "a fault"
            return FaultActive(f"node {n}: {code} during the step of gain set "
                               f"{run.gains.name!r}; {_stop_text(run)}" + leftover,
                               node=n, hint=f"see `tkcli faults {n}`; clear it with "
                                            f"`tkcli faults {n} --clear` once the cause is gone")
        if run.ended == DEADLINE:
            return NoResponse(f"node {n} missed the sample deadline (no answer for "
                              f"{DEADLINE_PERIODS} sample periods, "
                              f"{r.plan.deadline * 1000:g} ms) during gain set "
                              f"{run.gains.name!r}; {_stop_text(run)}" + leftover,
                              node=n, hint="a slow or loaded bus: try a lower --rate")
        if run.ended in (BUS_ERROR, FAILED) and run.error is not None:
            e = run.error
            return type(e)(e.message + leftover, hint=e.hint, node=e.node, **e.details)
    if r.error is not None:
        e = r.error
        return type(e)(e.message + leftover, hint=e.hint, node=e.node, **e.details)
    if undone:
        first = undone[0].error
        if first is not None:
            return type(first)(f"node {n}: the tune ran, but{leftover[1:]}: {first.message}",
                               hint=first.hint, node=n)
    if not_off:
        return BusError(f"node {n}:{leftover[1:]}", node=n)
    return None


def _stop_text(run: TuneRun) -> str:
    """How the drive was stopped (the leftover says it when it was not confirmed off)."""
    if run.disabled:
        return "quick stop, then disabled" if run.stopped else "disabled"
    return "quick stop sent" if run.stopped else "the drive could not be stopped"


def _shown(model: DeviceModel, param: Param, value: float) -> str:
    """A value put back, as the user reads it (a mode by its name)."""
    return shown(model, param, int(value) if param.enum == "modes" else value)


def account(r: TuneResult) -> str:
    """What was done, in words (the interrupted report)."""
    parts = []
    for run in r.runs:
        if run.ended == NOT_RUN:
            parts.append(f"gain set {run.gains.name!r} not run")
            continue
        what = {COMPLETED: "completed", INTERRUPTED: "interrupted"}.get(run.ended, run.ended)
        off = "" if not run.enabled else (
            ", quick stop, then disabled" if run.stopped and run.disabled else
            ", disabled" if run.disabled else ", NOT confirmed disabled")
        parts.append(f"gain set {run.gains.name!r} {what} after {len(run.samples)} samples"
                     + off)
    done = [x.param.name for x in r.restores if x.ok]
    if done:
        parts.append("put back: " + ", ".join(done))
    return "; ".join(parts) or "nothing was written"
