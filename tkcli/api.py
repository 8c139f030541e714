"""tkcli as a Python library: open a bus as the CLI does, run any job, get its Result.

    from tkcli import api

    with api.connect("sim") as bus:               # or connect("socketcan", "can0")
        found = bus.scan()
        bus.set_impedance([3], kp=35, kd=2, save=True)
        report = bus.faults("all", check=False)

Every method plans (the identity guard and every check run first, nothing is written
before they pass), runs, and returns the job's Result dataclass. With ``check=True`` (the
default) a Result whose ``failure()`` is not None raises that error (the same
:class:`~tkcli.errors.TkError` subclass, and exit code, as the CLI); its ``result``
attribute holds the Result. ``dry_run=True`` returns the Plan instead (nothing written).

Options left out fall back as in the CLI: ``TKCLI_*`` variables, then python-can's own
configuration; ``-i sim`` state and backups go to the user's state directory.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

from tkcli import bus as _connect
from tkcli import paths
from tkcli.clock import MONOTONIC, Clock
from tkcli.device.model import DeviceModel, load_model
from tkcli.device.nodes import parse_nodes
from tkcli.errors import TkError
from tkcli.link import Link
from tkcli.ops.job import Event, JobContext

Nodes = int | str | Sequence[int]
P = TypeVar("P")
R = TypeVar("R")


def node_list(nodes: Nodes) -> list[int] | None:
    """``3``, ``[1, 2]``, ``"1-6"``, ``"all"`` -> sorted IDs, or None for all."""
    if isinstance(nodes, int):
        return parse_nodes(str(nodes), allow_all=False)
    if isinstance(nodes, str):
        return parse_nodes(nodes)
    return sorted({int(n) for n in nodes})


class Bus:
    """An open bus and the context jobs run in; see the module docstring."""

    def __init__(self, link: Link, context: JobContext) -> None:
        self.link = link
        self.context = context

    @property
    def model(self) -> DeviceModel:
        return self.link.model

    def _do(self, plan: P, run: Callable[[Link, P, JobContext], R], dry_run: bool,
            check: bool) -> Any:
        if dry_run:
            return plan
        result = run(self.link, plan, self.context)
        failure = getattr(result, "failure", lambda: None)()
        if check and failure is not None:
            failure.result = result
            raise failure
        return result

    # -- configuration ---------------------------------------------------------------------

    def set(self, node: int, values: Mapping[str, object], *, save: bool = False,
            dry_run: bool = False, check: bool = True) -> Any:
        """Write named parameters of one node (``{"kp": 35, "control_mode": "impedance"}``),
        each read back; ``save`` stores them to EEPROM after a backup. -> WriteResult"""
        from tkcli.ops import set_params
        from tkcli.ops.params import parse_assignment

        pairs = [parse_assignment(self.model, f"{k}={v}") for k, v in values.items()]
        return self._do(set_params.plan(self.link, node, pairs, save), set_params.run,
                        dry_run, check)

    def set_impedance(self, nodes: Nodes, *, kp: float | None = None,
                      kd: float | None = None, theta_ref: float | None = None,
                      tau_sat: float | None = None, profile: str | None = None,
                      save: bool = False, dry_run: bool = False, check: bool = True) -> Any:
        """Kp, Kd, θ_ref, τ_sat of NODES (a gain profile by name or file first, the values
        given over it); each read back. -> WriteResult"""
        from tkcli.ops import impedance
        from tkcli.ops.profiles import load_gain_profile

        prof = load_gain_profile(profile, self.model) if profile is not None else None
        values = impedance.gains(self.model, {"kp": kp, "kd": kd, "theta_ref": theta_ref,
                                              "tau_sat": tau_sat}, prof)
        plan = impedance.plan(self.link, node_list(nodes), values, save,
                              prof.name if prof else None)
        return self._do(plan, impedance.run, dry_run, check)

    def mode(self, nodes: Nodes, mode: str | int | None = None, *, save: bool = False,
             dry_run: bool = False, check: bool = True) -> Any:
        """Read (``mode`` None: -> mode.ReadResult) or set the control mode (-> WriteResult)."""
        from tkcli.ops import mode as job

        if mode is None:
            return self._do(job.plan_read(self.link, node_list(nodes)), job.run_read,
                            dry_run, check)
        value = job.parse_mode(self.model, str(mode))
        return self._do(job.plan(self.link, node_list(nodes), value, save), job.run,
                        dry_run, check)

    def save(self, nodes: Nodes, *, dry_run: bool = False, check: bool = True) -> Any:
        """Store the configuration of NODES to EEPROM (0x1010 'save'), backed up. -> WriteResult"""
        from tkcli.ops import save as job

        return self._do(job.plan(self.link, node_list(nodes)), job.run, dry_run, check)


    def set_node_id(self, node: int, new_id: int, *, boot_timeout: float = 3.0,
                    allow_enabled: bool = False, dry_run: bool = False,
                    check: bool = True) -> Any:
        """The node-ID transaction of DESIGN §5, verified on the new ID. -> NodeIdResult"""
        from tkcli.ops import node_id as job

        plan = job.plan(self.link, node, new_id, boot_timeout=boot_timeout,
                        allow_enabled=allow_enabled)
        return self._do(plan, job.run, dry_run, check)

    def set_baud(self, nodes: Nodes, rate: str | int, *, boot_timeout: float = 3.0,
                 allow_enabled: bool = False, dry_run: bool = False,
                 check: bool = True) -> Any:
        """The coordinated bitrate change (``"500k"``, ``1000000`` or the index 0-2); the
        bus is reopened at the new rate. -> BaudResult"""
        from tkcli.ops import baud as job

        index = self.model.baud_index(str(rate))
        plan = job.plan(self.link, node_list(nodes), index, boot_timeout=boot_timeout,
                        allow_enabled=allow_enabled)
        return self._do(plan, job.run, dry_run, check)

    def restore_defaults(self, nodes: Nodes, *, boot_timeout: float = 3.0,
                         allow_enabled: bool = False, dry_run: bool = False,
                         check: bool = True) -> Any:
        """0x1011 'load', reset, the values in force (node ID and bitrate kept).
        -> RestoreResult"""
        from tkcli.ops import restore as job

        plan = job.plan(self.link, node_list(nodes), boot_timeout=boot_timeout,
                        allow_enabled=allow_enabled)
        return self._do(plan, job.run, dry_run, check)

    def nmt(self, command: str, nodes: Nodes, *, broadcast: bool = False,
            boot_timeout: float = 3.0, allow_enabled: bool = False, dry_run: bool = False,
            check: bool = True) -> Any:
        """start, stop, preop, reset or reset-comm, per node (a reset waits for the boot-up).
        -> NmtResult"""
        from tkcli.ops import nmt as job

        plan = job.plan(self.link, command, node_list(nodes), broadcast=broadcast,
                        boot_timeout=boot_timeout, allow_enabled=allow_enabled)
        return self._do(plan, job.run, dry_run, check)

    def apply(self, file: str | Path, nodes: Nodes | None = None, *, save: bool = False,
              dry_run: bool = False, check: bool = True) -> Any:
        """Bring the devices to a bus file or gain profile (by name or path): only the
        differences are written, each read back. -> ApplyResult"""
        from tkcli.ops import apply as job
        from tkcli.ops.profiles import load_file

        source = load_file(str(file), self.model)
        ids = node_list(nodes) if nodes is not None else None
        return self._do(job.plan(self.link, source, ids, save), job.run, dry_run, check)

    def commission(self, robot: str | Path, *, next_: bool = False,
                   resume: str | Path | None = None, records_dir: str | Path | None = None,
                   cut_off_devices: bool = False, allow_enabled: bool = False,
                   boot_timeout: float = 3.0, lss_timeout: float | None = None,
                   dry_run: bool = False, check: bool = True) -> Any:
        """Commission the robot of a robot file (DESIGN §12): find, assign IDs (LSS or the
        one factory-fresh actuator present), bitrate, configure, verify, health, and (with
        ``records_dir``) the record. ``next_``: one joint's assignment, then stop.
        ``resume``: a record of an earlier run to continue. -> CommissionResult"""
        from tkcli.ops import commission as job
        from tkcli.ops.commission_record import load_record
        from tkcli.ops.robot import load_robot

        options = job.Options(next_=next_, cut_off_devices=cut_off_devices,
                              allow_enabled=allow_enabled, boot_timeout=boot_timeout,
                              lss_timeout=lss_timeout,
                              records_dir=Path(records_dir) if records_dir is not None
                              else None)
        previous = load_record(resume) if resume is not None else None
        plan = job.plan(self.link, load_robot(robot, self.model), options, resume=previous)
        if dry_run:
            return job.dry_run(self.link, plan, self.context)
        return self._do(plan, job.run, False, check)

    def lss_scan(self, *, timeout: float | None = None, check: bool = True) -> Any:
        """Every unconfigured TK actuator, by LSS fastscan (nothing is changed).
        -> lss.ScanResult (``found``: LSS addresses)"""
        from tkcli.ops import lss as job

        return self._do(job.plan_scan(self.link, timeout), job.run_scan, False, check)

    def lss_assign(self, serial: int, product: int, revision: int, node_id: int, *,
                   store: bool = True, timeout: float | None = None,
                   dry_run: bool = False, check: bool = True) -> Any:
        """Give one unconfigured (or configured) TK actuator a node ID by LSS, verified.
        -> lss.AssignResult"""
        from tkcli.ops import lss as job

        address = job.tk_address(self.model, product, revision, serial)
        plan = job.plan_assign(self.link, address, node_id, store=store, timeout=timeout)
        return self._do(plan, job.run_assign, dry_run, check)

    # -- reading -----------------------------------------------------------------------------

    def scan(self, ids: Nodes = "1-127", *, expect: Nodes | None = None,
             expect_firmware: str | None = None, check: bool = True) -> Any:
        """Every node in ``ids``, identified (DESIGN §5); ``expect_firmware``: conditions
        such as ``">=2.4.0"`` every TK actuator must meet. -> ScanResult"""
        from tkcli.device.versions import parse_spec
        from tkcli.ops import scan as job

        probe = node_list(ids) or list(range(1, 128))
        expected = node_list(expect) if expect is not None else None
        spec = parse_spec(expect_firmware) if expect_firmware is not None else None
        return self._do(job.plan(self.link, probe, expected, spec), job.run, False, check)

    def find_bitrates(self, *, check: bool = True) -> Any:
        """Which bitrates the nodes use (DESIGN §4, ``-b auto``): listen-only at every rate
        first, probes only where listening found no error frames. The bus is left open
        at the first rate found. -> AutoResult"""
        from tkcli.ops import autobaud as job

        self.link.reopen(self.link.bitrate or job.RATES[0], listen_only=True)
        result = self._do(job.plan(), job.run, False, check)
        found = result.found
        self.link.reopen(found[0] if found else job.RATES[0])
        self.link.meter.reset()
        return result

    def info(self, nodes: Nodes, *, check: bool = True) -> Any:
        """Everything the nodes tell about themselves. -> InfoResult"""
        from tkcli.ops import info as job

        return self._do(job.plan(self.link, node_list(nodes)), job.run, False, check)

    def get(self, node: int, *params: str, raw: bool = False, check: bool = True) -> Any:
        """Named parameters of one node, in SI units (``raw``: as on the wire). -> GetResult"""
        from tkcli.ops import get as job

        plist = [self.model.param(p) for p in params]
        return self._do(job.plan(self.link, node, plist, raw), job.run, False, check)

    def status(self, nodes: Nodes = "all", *, listen: float = 1.5, check: bool = True) -> Any:
        """NMT state, drive state, mode, temperatures, fault per node. -> StatusResult"""
        from tkcli.ops import status as job

        return self._do(job.plan(self.link, node_list(nodes), listen), job.run, False, check)

    def faults(self, nodes: Nodes = "all", *, check: bool = True) -> Any:
        """Active fault and history of each node, decoded. -> FaultsResult"""
        from tkcli.ops import faults as job

        return self._do(job.plan(self.link, node_list(nodes)), job.run, False, check)

    def clear_faults(self, nodes: Nodes = "all", *, reset_timeout: float = 1.0,
                     dry_run: bool = False, check: bool = True) -> Any:
        """The fault reset of DESIGN §7 on every faulted node (never enables). -> ClearResult"""
        from tkcli.ops import fault_reset as job

        plan = job.plan(self.link, node_list(nodes), reset_timeout)
        return self._do(plan, job.run, dry_run, check)

    def dump(self, nodes: Nodes = "all", *, dcf_dir: str | Path | None = None,
             check: bool = True) -> Any:
        """The bus file of NODES (``result.document`` holds it); with ``dcf_dir`` also a
        CiA 306 DCF per node written there (``result.dcf_files``). -> DumpResult"""
        from tkcli.ops import dump as job

        directory = Path(dcf_dir) if dcf_dir is not None else None
        return self._do(job.plan(self.link, node_list(nodes), dcf_dir=directory), job.run,
                        False, check)

    def diff(self, file: str | Path, nodes: Nodes | None = None, *,
             check: bool = True) -> Any:
        """How the devices differ from a bus file or gain profile. -> DiffResult"""
        from tkcli.ops import diff as job
        from tkcli.ops.profiles import load_file

        source = load_file(str(file), self.model)
        ids = node_list(nodes) if nodes is not None else None
        return self._do(job.plan(self.link, source, ids), job.run, False, check)

    def sdo_read(self, node: int, obj: str, *, type: str | None = None,
                 check: bool = True) -> Any:
        """Raw upload of any object (``"0x1018:4"``, ``"kp"``); ``type`` as ``--type``.
        -> sdo_access.ReadResult"""
        from tkcli.ops import sdo_access as job

        spec = job.parse_object(self.model, obj)
        return self._do(job.plan_read(self.link, node, spec, type), job.run_read, False,
                        check)

    def sdo_write(self, node: int, obj: str, value: str | int | float, *,
                  type: str | None = None, dry_run: bool = False, check: bool = True) -> Any:
        """Raw download, read back. -> sdo_access.WriteResult"""
        from tkcli.ops import sdo_access as job

        spec = job.parse_object(self.model, obj)
        plan = job.plan_write(self.link, node, spec, str(value), type)
        return self._do(plan, job.run_write, dry_run, check)

    # -- motion ------------------------------------------------------------------------------

    def tune(self, node: int, step: float, *, enable_motion: bool = False,
             kp: float | None = None, kd: float | None = None, tau_sat: float | None = None,
             profile: str | None = None, compare: Sequence[str] = (), keep: bool = False,
             max_step: float = 0.25, duration: float = 1.0, rate: float = 500.0,
             stop: threading.Event | None = None, dry_run: bool = False,
             check: bool = True) -> Any:
        """The impedance step response of one joint: THE JOINT MOVES (``enable_motion=True``
        is required, as ``--enable-motion`` is). Trial gains (``kp``/``kd``/``tau_sat``,
        ``profile``) are put back afterwards unless ``keep``; ``compare`` runs several
        profiles in turn; ``stop`` (a threading.Event) ends the motion with a quick stop.
        -> tune.TuneResult (metrics, prediction, samples per gain set)"""
        from tkcli.errors import UsageError
        from tkcli.ops import tune as job

        if not enable_motion and not dry_run:
            raise UsageError("tune moves the joint: pass enable_motion=True")
        specs = job.gain_specs(self.model, {"kp": kp, "kd": kd, "tau_sat": tau_sat}, profile,
                               compare)
        plan = job.plan(self.link, node, step, specs=specs, max_step=max_step,
                        duration=duration, rate=rate, keep=keep)
        if dry_run:
            return plan
        context = self.context
        if stop is not None:
            from dataclasses import replace

            context = replace(context, stop=stop)
        result = job.run(self.link, plan, context)
        failure = result.failure()
        if check and failure is not None:
            failure.result = result
            raise failure
        return result

    # -- streams -----------------------------------------------------------------------------

    def monitor(self, nodes: Nodes = "all", *, rate: float = 10.0,
                duration: float | None = None) -> Any:
        """A Stream of samples (iterate it; ``stream.result`` at its end)."""
        from tkcli.ops import monitor as job

        return job.run(self.link, job.plan(self.link, node_list(nodes), rate, duration),
                       self.context)

    def watch(self, nodes: Nodes = "all", *, duration: float | None = None,
              poll: float = 0.25) -> Any:
        """A Stream of fault events: EMCY and polled changes."""
        from tkcli.ops import fault_watch as job

        return job.run(self.link, job.plan(self.link, node_list(nodes), duration, poll),
                       self.context)

    def trace(self, *, nodes: Nodes | None = None, kinds: Sequence[str] | None = None,
              until: float | None = None, tk: Nodes | None = None,
              all_heartbeats: bool = False, stats: bool = False) -> Any:
        """A Stream of the decoded events on this bus (listen-only: the bus link then
        refuses to send), until ``until`` s or the context's stop event. -> TraceResult"""
        from tkcli.ops import trace as job

        options = _trace_options(nodes, kinds, None, until, tk, all_heartbeats, stats,
                                 1.0, None)
        return job.run(self.link, job.plan_live(self.link, options), self.context)


@contextlib.contextmanager
def connect(interface: str | None = None, channel: str | None = None,
            bitrate: int | str | None = None, timeout: float | None = None, *,
            sim_state: str | Path | None = None,
            backup_dir: str | Path | None = None,
            events: Callable[[Event], None] | None = None,
            environ: Mapping[str, str] | None = None,
            clock: Clock = MONOTONIC) -> Iterator[Bus]:
    """Open the bus (``"sim"`` for the virtual actuators) and yield a :class:`Bus`.

    ``environ`` defaults to ``os.environ`` (pass ``{}`` to ignore the environment);
    ``backup_dir`` defaults to ``$XDG_STATE_HOME/tkcli/backups``; ``events`` receives the
    progress, warnings and backup notices of every job."""
    env = dict(os.environ if environ is None else environ)
    config = _connect.resolve(interface, channel, bitrate, timeout, environ=env,
                              python_can_config=environ is None)
    model = load_model(str(paths.config_dir(env) / "models"))
    state = Path(sim_state) if sim_state is not None else (
        Path(env["TKCLI_SIM_STATE"]) if env.get("TKCLI_SIM_STATE") else
        paths.sim_state_file(env))
    ctx = JobContext(clock=clock, backup_dir=Path(backup_dir) if backup_dir is not None
                     else paths.backup_dir(env))
    if events is not None:
        ctx.events = events
    with _connect.open_link(config, model, clock=clock, sim_state=state) as link:
        yield Bus(link, ctx)


def export_ros2_canopen(robot: str | Path, directory: str | Path, *,
                        master_id: int | None = None,
                        environ: Mapping[str, str] | None = None) -> Any:
    """ros2_canopen's bus.yml per bus, a DCF per joint and the namespace table of a robot
    file, written into ``directory`` (all files or none). No bus needed.
    -> export_ros2.ExportResult"""
    from tkcli.ops import export_ros2 as job
    from tkcli.ops.robot import load_robot

    env = dict(os.environ if environ is None else environ)
    model = load_model(str(paths.config_dir(env) / "models"))
    plan = job.plan(load_robot(robot, model), Path(directory), model, master=master_id)
    return job.run(plan)


def commission_robot(robot: str | Path, *, next_: bool = False,
                     resume: str | Path | None = None,
                     records_dir: str | Path | None = None, cut_off_devices: bool = False,
                     allow_enabled: bool = False, boot_timeout: float = 3.0,
                     lss_timeout: float | None = None, timeout: float | None = None,
                     sim_state: str | Path | None = None, sim_channel: str | None = None,
                     backup_dir: str | Path | None = None,
                     events: Callable[[Event], None] | None = None,
                     environ: Mapping[str, str] | None = None, check: bool = True) -> Any:
    """Commission a robot whose joints are on several buses (DESIGN §12, §15): every bus of
    the robot file opened (``interface: sim``: the sim bench's bus of that name, on
    ``sim_channel`` as ``-i sim -c`` gives it), each bus's stages side by side, one record.
    -> commission_buses.BusesResult"""
    from tkcli import buses
    from tkcli.ops import commission as one
    from tkcli.ops import commission_buses as job
    from tkcli.ops.commission_record import load_record
    from tkcli.ops.robot import load_robot

    env = dict(os.environ if environ is None else environ)
    model = load_model(str(paths.config_dir(env) / "models"))
    r = load_robot(robot, model)
    state = Path(sim_state) if sim_state is not None else (
        Path(env["TKCLI_SIM_STATE"]) if env.get("TKCLI_SIM_STATE") else
        paths.sim_state_file(env))
    previous = None
    if resume is not None:
        previous = job.load_buses_record(resume, load_record(resume))
    options = one.Options(next_=next_, cut_off_devices=cut_off_devices,
                          allow_enabled=allow_enabled, boot_timeout=boot_timeout,
                          lss_timeout=lss_timeout,
                          records_dir=Path(records_dir) if records_dir is not None else None)
    ctx = JobContext(backup_dir=_backup_dir(backup_dir, env))
    if events is not None:
        ctx.events = events
    named = []
    for name, spec in r.buses.items():
        if r.joints_on(name):
            nb = buses.from_spec(spec)
            named.append(buses.sim_bus(name, sim_channel, spec.bitrate) if nb.simulated
                         else nb)
    with buses.open_buses(named, model, timeout=timeout, sim_state=state) as opened:
        links = {}
        for name, got in opened.items():
            if isinstance(got, TkError):
                raise got
            links[name] = got
        result = job.run(links, job.plan(links, r, options, resume=previous), ctx)
    failure = result.failure()
    if check and failure is not None:
        failure.result = result
        raise failure
    return result


def _trace_options(nodes: Nodes | None, kinds: Sequence[str] | None, since: float | None,
                   until: float | None, tk: Nodes | None, all_heartbeats: bool,
                   stats: bool, interval: float, sdo_timeout: float | None) -> Any:
    from tkcli.ops import trace as job

    ids = node_list(nodes) if nodes is not None else None
    tk_ids = node_list(tk) if tk is not None else ()
    return job.Options(job.Filters(frozenset(ids) if ids else None,
                                   job.parse_kinds(",".join(kinds)) if kinds else None,
                                   since, until),
                       frozenset(tk_ids or ()), tk is not None and tk_ids is None,
                       all_heartbeats, stats, interval,
                       sdo_timeout or job.DEFAULT_SDO_TIMEOUT)


def trace(path: str | Path, *, nodes: Nodes | None = None, kinds: Sequence[str] | None = None,
          since: float | None = None, until: float | None = None, tk: Nodes | None = None,
          all_heartbeats: bool = False, stats: bool = False, interval: float = 1.0,
          bitrate: int | str | None = None, sdo_timeout: float | None = None) -> Any:
    """Decode a log file (candump .log, .asc, .blf, .trc, .csv): a Stream of events
    (``Event.kind``, ``.node``, ``.fields`` as in ``tkcli trace --json``), then its
    TraceResult (``.stats`` with ``stats=True``; ``bitrate`` for the bus load). No bus is
    opened.

        stream = api.trace("run.log", nodes=[3], kinds=["sdo"])
        for event in stream:
            print(event.t, event.fields["object"], event.fields["value"])
    """
    from tkcli.device.model import parse_bitrate
    from tkcli.ops import trace as job
    from tkcli.ops.job import JobContext

    options = _trace_options(nodes, kinds, since, until, tk, all_heartbeats, stats,
                             interval, sdo_timeout)
    rate = parse_bitrate(bitrate) if isinstance(bitrate, str) else bitrate
    plan = job.plan_file(load_model(), Path(path), options, bitrate=rate)
    return job.run(None, plan, JobContext())


def _backup_dir(backup_dir: str | Path | None, environ: Mapping[str, str] | None) -> Path:
    if backup_dir is not None:
        return Path(backup_dir)
    return paths.backup_dir(dict(os.environ if environ is None else environ))


def backups(*, serial: int | None = None, backup_dir: str | Path | None = None,
            environ: Mapping[str, str] | None = None) -> Any:
    """The configuration backups (of one serial), newest first. No bus needed.
    -> backups.ListResult (``.backups``: BackupFile with path, serial, time, node_id,
    reason)"""
    from tkcli.ops import backups as job

    return job.list_backups(_backup_dir(backup_dir, environ), serial)


def prune_backups(*, keep: int | None = None, older_than_days: float | None = None,
                  include_newest: bool = False, dry_run: bool = False,
                  backup_dir: str | Path | None = None,
                  environ: Mapping[str, str] | None = None, check: bool = True) -> Any:
    """Delete the backups no rule keeps: ``keep`` the newest N of each serial, those
    younger than ``older_than_days``; the newest of each serial stays unless
    ``include_newest``. -> backups.PruneResult (``dry_run``: the PrunePlan)"""
    from tkcli.ops import backups as job

    plan = job.plan_prune(_backup_dir(backup_dir, environ), keep=keep,
                          older_than_days=older_than_days, include_newest=include_newest)
    if dry_run:
        return plan
    result = job.run_prune(plan)
    failure = result.failure()
    if check and failure is not None:
        failure.result = result
        raise failure
    return result


__all__ = ["Bus", "TkError", "backups", "connect", "node_list", "prune_backups", "trace"]
