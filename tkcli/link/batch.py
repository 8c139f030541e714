"""Pipelined SDO uploads to many nodes at once.

Each node has at most one transaction in flight (CiA 301 allows one per SDO channel), but
all nodes are asked at the same time, so reading N nodes costs about as long as reading
one. Expedited and segmented uploads are supported.
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass, field

from tkcli.errors import DeviceRefused, NoResponse, TkError
from tkcli.link.aborts import ABORT_HINT, abort_text


@dataclass
class _NodeJob:
    node_id: int
    todo: list[tuple[int, int]]
    results: list[bytes | TkError] = field(default_factory=list)
    current: tuple[int, int] | None = None
    buffer: bytearray = field(default_factory=bytearray)
    toggle: int = 0
    segmented: bool = False
    deadline: float = 0.0
    silent: bool = False


def upload_many(link: object, jobs: dict[int, list[tuple[int, int]]], timeout: float) \
        -> dict[int, list[bytes | TkError]]:
    """For each node, the raw upload result (or error) of each (index, sub), in order."""
    from tkcli.link.link import Link

    assert isinstance(link, Link)
    nodes = {nid: _NodeJob(nid, list(todo)) for nid, todo in jobs.items() if todo}
    locks = [link.node_lock(nid) for nid in sorted(nodes)]
    for lock in locks:
        lock.acquire()
    try:
        wanted = {0x580 + nid for nid in nodes}
        with link.capture(lambda cob, data: cob in wanted) as cap:
            for job in nodes.values():
                _next(link, job, timeout)
            seen = 0
            wait = 0.0
            while any(j.current is not None for j in nodes.values()):
                fresh = cap.since(seen, wait)
                seen += len(fresh)
                for f in fresh:
                    _handle(link, nodes[f.cob_id - 0x580], f.data, timeout)
                now = time.monotonic()
                for job in nodes.values():
                    if job.current is not None and now > job.deadline:
                        _timeout(link, job, timeout)
                pending = [j.deadline for j in nodes.values() if j.current is not None]
                wait = min(0.05, max(0.0, min(pending) - now)) if pending else 0.0
    finally:
        for lock in locks:
            lock.release()
    return {nid: job.results for nid, job in nodes.items()}


def _send(link: object, job: _NodeJob, data: bytes) -> None:
    from tkcli.link.link import Link

    assert isinstance(link, Link)
    link.send(0x600 + job.node_id, data)


def _next(link: object, job: _NodeJob, timeout: float) -> None:
    job.current = None
    if not job.todo:
        return
    index, sub = job.todo.pop(0)
    if job.silent:
        job.results.append(_no_response(job.node_id, index, sub, timeout))
        _next(link, job, timeout)
        return
    job.current = (index, sub)
    job.buffer = bytearray()
    job.segmented = False
    job.toggle = 0
    job.deadline = time.monotonic() + timeout
    _send(link, job, struct.pack("<BHB4x", 0x40, index, sub))


def _finish(link: object, job: _NodeJob, result: bytes | TkError, timeout: float) -> None:
    job.results.append(result)
    _next(link, job, timeout)


def _handle(link: object, job: _NodeJob, data: bytes, timeout: float) -> None:
    if job.current is None or len(data) < 8:
        return
    index, sub = job.current
    cmd = data[0]
    if not job.segmented:
        got_index, got_sub = struct.unpack_from("<HB", data, 1)
        if (got_index, got_sub) != (index, sub):
            return  # a late or foreign answer
        if cmd == 0x80:
            code = struct.unpack_from("<I", data, 4)[0]
            _finish(link, job, _refused(job.node_id, index, sub, code), timeout)
        elif cmd & 0xE0 == 0x40:
            if cmd & 0x02:  # expedited
                size = 4 - ((cmd >> 2) & 0x3) if cmd & 0x01 else 4
                _finish(link, job, bytes(data[4:4 + size]), timeout)
            else:
                job.segmented = True
                job.deadline = time.monotonic() + timeout
                _send(link, job, bytes([0x60, 0, 0, 0, 0, 0, 0, 0]))
        else:
            _finish(link, job, _garbled(job.node_id, index, sub, cmd), timeout)
        return
    if cmd == 0x80:
        code = struct.unpack_from("<I", data, 4)[0]
        _finish(link, job, _refused(job.node_id, index, sub, code), timeout)
        return
    if cmd & 0xE0 != 0x00 or (cmd & 0x10) != job.toggle:
        _finish(link, job, _garbled(job.node_id, index, sub, cmd), timeout)
        return
    unused = (cmd >> 1) & 0x7
    job.buffer += data[1:8 - unused]
    if cmd & 0x01:
        _finish(link, job, bytes(job.buffer), timeout)
        return
    job.toggle ^= 0x10
    job.deadline = time.monotonic() + timeout
    _send(link, job, bytes([0x60 | job.toggle, 0, 0, 0, 0, 0, 0, 0]))


def _timeout(link: object, job: _NodeJob, timeout: float) -> None:
    assert job.current is not None
    index, sub = job.current
    # tell the server the transfer is over, as canopen's client does
    _send(link, job, struct.pack("<BHBI", 0x80, index, sub, 0x05040000))
    job.silent = True
    _finish(link, job, _no_response(job.node_id, index, sub, timeout), timeout)


def _obj(index: int, sub: int) -> str:
    return f"0x{index:04X}" if sub == 0 else f"0x{index:04X}:{sub}"


def _refused(node_id: int, index: int, sub: int, code: int) -> TkError:
    return DeviceRefused(
        f"node {node_id} refused read of {_obj(index, sub)}: SDO abort 0x{code:08X} "
        f"({abort_text(code)})", hint=ABORT_HINT.get(code), node=node_id, abort_code=code,
        abort_code_hex=f"0x{code:08X}", abort_text=abort_text(code))


def _no_response(node_id: int, index: int, sub: int, timeout: float) -> TkError:
    return NoResponse(f"node {node_id} did not answer read of {_obj(index, sub)} within "
                      f"{timeout:g} s", node=node_id,
                      hint=f"is node {node_id} powered, at this bitrate, and not STOPPED?")


def _garbled(node_id: int, index: int, sub: int, cmd: int) -> TkError:
    return NoResponse(f"node {node_id} gave an invalid answer (command 0x{cmd:02X}) to read of "
                      f"{_obj(index, sub)}", node=node_id,
                      hint="two devices sharing one node ID, or a faulty node")
