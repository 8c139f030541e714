"""What the jobs that reset a node share (DESIGN §5, §7): set-node-id, set-baud,
restore-defaults and nmt.

- A reset drops the torque of an enabled drive: refused unless the caller allows it.
- A reset is confirmed by the boot-up frame, so the listening starts before the NMT frame.
- Ctrl-C stops at a safe point: the job runs with SIGINT turned into its stop event, so a
  wait or the bookkeeping between two phases is never torn apart by KeyboardInterrupt.
- A value written before the reset is put back on failure (the rollback program).
- A node that did not come back where it should is searched for by its serial.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

from tkcli.clock import Clock
from tkcli.device import codec
from tkcli.device.model import Param, Value
from tkcli.device.nodes import format_nodes
from tkcli.errors import (
    DeviceRefused,
    InvalidAnswer,
    Mismatch,
    NoResponse,
    TkError,
    VerifyError,
)
from tkcli.link import Capture, Link, frames, sdo
from tkcli.link.link import decode
from tkcli.ops import job
from tkcli.ops.identity import ALL_IDS
from tkcli.ops.job import JobContext
from tkcli.ops.write import NodeOutcome, same

BOOT_UP = frames.HEARTBEAT  # 0x700 + node: boot-up (data 00) and heartbeats
BOOT_TIMEOUT = 3.0
WAIT_SLICE = 0.05  # s: the longest a wait goes without looking at the stop event
ENABLED = "operation_enabled"


def check_not_enabled(states: Mapping[int, str | None], allow: bool, action: str) -> None:
    """DESIGN §7: a reset of an enabled drive drops its torque; exit 9 unless allowed."""
    enabled = sorted(n for n, s in states.items() if s == ENABLED)
    if not enabled or allow:
        return
    ids = format_nodes(enabled)
    raise Mismatch(
        f"the drive of node(s) {ids} is enabled (Operation Enabled): {action} resets it, "
        "which drops its torque; nothing was written and no reset sent", node=enabled[0],
        enabled=enabled,
        hint="disable the drive first (bring the joint to a safe rest), or pass "
             "--allow-enabled when the joint is safe without torque")


def boot_up_frame(node_id: int) -> str:
    return f"{BOOT_UP + node_id:03X}#00"


@contextlib.contextmanager
def listening(link: Link) -> Iterator[Capture]:
    """Boot-up frames (0x701-0x77F, data 00) heard while the block runs."""
    with link.capture(lambda cob, data: BOOT_UP < cob < BOOT_UP + 0x80
                      and data[:1] == b"\x00") as cap:
        yield cap


def booted(cap: Capture) -> set[int]:
    return {f.cob_id - BOOT_UP for f in cap.snapshot()}


def wait_boot_ups(cap: Capture, wanted: set[int], timeout: float, clock: Clock,
                  stop: threading.Event) -> bool:
    """Wait until every node of ``wanted`` booted or ``timeout``; False when stopped."""
    deadline = clock.now() + timeout
    while not wanted <= booted(cap):
        if stop.is_set():
            return False
        left = deadline - clock.now()
        if left <= 0:
            break
        cap.since(len(cap.snapshot()), min(left, WAIT_SLICE))
    return True


@contextlib.contextmanager
def stop_on_sigint(ctx: JobContext) -> Iterator[threading.Event]:
    """The job's stop event, set by Ctrl-C while the block runs (main thread only)."""
    stop = ctx.stop if ctx.stop is not None else threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def handler(signum: int, frame: object) -> None:
        stop.set()

    try:
        previous = signal.signal(signal.SIGINT, handler)
    except ValueError:  # not the main interpreter
        yield stop
        return
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, previous)


def run_programs(link: Link, programs: Mapping[int, sdo.Program[None]],
                 stop: threading.Event) -> dict[int, TkError | None]:
    """One engine run; a Ctrl-C the engine caught also stops the rest of the job."""
    done = link.run(programs, stop)
    if done.interrupted:
        stop.set()
    return {n: r if isinstance(r, TkError) else None for n, r in done.results.items()}


def settle(outcomes: Mapping[int, NodeOutcome], results: Mapping[int, TkError | None]) -> None:
    """An error that ended a program outside its own handling (as write.run does)."""
    from tkcli.errors import Interrupted

    for n, err in results.items():
        o = outcomes[n]
        if err is not None and o.status in ("pending", "applied"):
            o.status = "interrupted" if isinstance(err, Interrupted) else "failed"
            o.error = err


def refused(err: TkError | None) -> bool:
    """The device said no (an SDO abort): the request was certainly not applied."""
    return isinstance(err, DeviceRefused) and not isinstance(err, InvalidAnswer)


def touched(out: NodeOutcome) -> bool:
    """A write of ``out`` may have been applied: confirmed, or sent and its answer lost or
    garbled (an abort is a clear no; a failure before sending sent nothing)."""
    if any(c.written for c in out.changes):
        return True
    return out.status == "failed" and isinstance(out.error, (NoResponse, InvalidAnswer))


def resave_needed(out: NodeOutcome) -> bool:
    """The save may have stored the new value: the rollback stores the old one over it."""
    return out.saved or (out.save_attempted and not refused(out.error))


@dataclass
class Rollback:
    """A value written before the reset, put back after a failure or Ctrl-C."""

    resave: bool  # the new value may be stored: the old one is saved over it
    done: bool = False
    error: TkError | None = None


def put_back_program(node_id: int, param: Param, value: Value, resave: bool) \
        -> sdo.Program[None]:
    """The rollback of one node: the old value written and read back, saved again where
    the new one may be stored. Every request is critical: it goes out after Ctrl-C too."""
    label = f"{param.name} ({param.object})"
    got = yield sdo.Download(param.index, param.subindex, codec.encode(param.dtype, value),
                             critical=True, label=label)
    if isinstance(got, TkError):
        raise got
    back = yield sdo.Upload(param.index, param.subindex, critical=True, label=label)
    if isinstance(back, TkError):
        raise back
    read = decode(node_id, param, back or b"")
    if isinstance(read, TkError) or not same(param, value, read):
        now = "?" if isinstance(read, TkError) else str(read)
        raise VerifyError(f"node {node_id} {label} reads {now} after the old value "
                          f"{value!s} was written back", node=node_id)
    if resave:
        # a new save of the old value, not a repeat of a failed one
        got = yield sdo.Download(job.STORE_INDEX, 1, job.SAVE_SIGNATURE, critical=True,
                                 label="0x1010:1 (save)")
        if isinstance(got, TkError):
            raise got


def locate(link: Link, serial: int | None) -> list[int]:
    """Every node ID (1-127) that answers with ``serial`` in 0x1018:4 (CiA 301: any node),
    also where it shares the ID with another device (every answer is collected)."""
    if serial is None:
        return []
    found = sorted(link.probe(ALL_IDS))
    if not found:
        return []
    answers = link.collect(found, 0x1018, 4, until_all=True, window=link.duplicate_window())
    return [n for n in found
            if serial in (int.from_bytes(f[4:8], "little") for f in answers.get(n, [])
                          if len(f) == 8 and f[0] & 0xE2 == 0x42)]
