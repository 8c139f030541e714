"""SDO transfers as they cross the bus: each request paired with its answer into one
event, segmented transfers reassembled (CiA 301 §7.2.4; frame layouts in
canopen-notes §1.2).

One transfer per node is in flight at a time (the SDO server has one channel). A new
initiate request while one is open closes the open one as unanswered; so does the end of
the trace or ``timeout`` seconds of trace time without an answer. An answer with no
request seen (the trace started mid-transfer, another client) is decoded as far as it
goes by itself. A second answer to a request already answered is flagged: two devices
on one ID.
"""

from __future__ import annotations

import heapq
import struct
from collections.abc import Callable

from tkcli.link.aborts import abort_text
from tkcli.link.frames import format_object
from tkcli.trace.events import SDO, Event, Fields, FrameRef
from tkcli.trace.objects import NodeBook, shown
from tkcli.trace.pdo import PdoBook

MAX_FRAMES = 64  # frames kept per transfer (a long domain transfer keeps its first ones)
MAX_DATA = 65536  # bytes reassembled per transfer, as the tool's own client believes
OK, ABORT, NO_ANSWER, INVALID, UNPAIRED = "ok", "abort", "no answer", "invalid", "unpaired"
INITIATE, SEGMENTS = 0, 1


class Transfer:
    __slots__ = (
        "action",
        "block",
        "data",
        "dropped",
        "frames",
        "index",
        "last_sent",
        "node",
        "phase",
        "problem",
        "segmented",
        "seq",
        "size",
        "sub",
        "t",
        "toggle",
    )

    def __init__(self, t: float, seq: int, node: int, action: str, index: int,
                 sub: int) -> None:
        self.t = t
        self.seq = seq
        self.node = node
        self.action = action  # read, write, block read, block write
        self.index = index
        self.sub = sub
        self.data = bytearray()
        self.size: int | None = None
        self.segmented = False
        self.toggle = 0
        self.last_sent = False
        self.frames: list[FrameRef] = []
        self.block = False
        self.problem: str | None = None
        self.dropped = 0  # frames beyond MAX_FRAMES
        self.phase = INITIATE


class SdoTracker:
    """The SDO transfers of every node; finished ones go to ``emit``."""

    def __init__(self, book: NodeBook, pdos: PdoBook, emit: Callable[[Event], None],
                 next_seq: Callable[[], int], timeout: float) -> None:
        self.book = book
        self.pdos = pdos
        self.emit = emit
        self.next_seq = next_seq
        self.timeout = timeout
        self.open: dict[int, Transfer] = {}
        self.misses = 0  # unanswered reads closed since the decoder last looked
        self.starts: list[tuple[float, int, int]] = []  # (t, seq, node): lazy heap
        self._answered: dict[int, tuple[int, int, float]] = {}  # node -> last (index, sub)

    # -- the oldest open transfer (what later events wait behind) --------------------------

    def oldest(self) -> tuple[float, int] | None:
        starts = self.starts
        while starts:
            t, seq, node = starts[0]
            tr = self.open.get(node)
            if tr is not None and tr.seq == seq:
                return t, seq
            heapq.heappop(starts)
        return None

    def expire(self, now: float) -> None:
        """Close transfers that have waited ``timeout`` s of trace time for an answer."""
        for tr in [tr for tr in self.open.values() if now - tr.t > self.timeout]:
            self._close(tr, NO_ANSWER, detail=f"no answer within {self.timeout:g} s")

    def finish(self) -> None:
        for tr in list(self.open.values()):
            self._close(tr, NO_ANSWER, detail="the trace ended before the answer")

    # -- frames ------------------------------------------------------------------------------

    def request(self, t: float, node: int, data: bytes) -> None:
        """A frame of the client (COB-ID 0x600 + node)."""
        frame = (0x600 + node, data)
        if len(data) < 8:
            self._lone(t, node, frame, INVALID, f"a {len(data)}-byte SDO request "
                       "(SDO frames have 8)")
            return
        cmd = data[0]
        ccs = cmd >> 5
        tr = self.open.get(node)
        if ccs in (1, 2, 5, 6):  # initiate download / upload, block download / upload
            if tr is not None:
                self._close(tr, NO_ANSWER, detail="no answer before the next request")
            index, sub = struct.unpack_from("<HB", data, 1)
            action = {1: "write", 2: "read", 5: "block read", 6: "block write"}[ccs]
            tr = Transfer(t, self.next_seq(), node, action, index, sub)
            tr.frames.append(frame)
            self.open[node] = tr
            heapq.heappush(self.starts, (t, tr.seq, node))
            if ccs == 1:
                if cmd & 0x02:  # expedited
                    size = 4 - ((cmd >> 2) & 0x3) if cmd & 0x01 else 4
                    tr.data += data[4:4 + size]
                else:
                    tr.segmented = True
                    if cmd & 0x01:
                        tr.size = struct.unpack_from("<I", data, 4)[0]
            elif ccs in (5, 6):
                tr.block = True
            return
        if ccs == 4:  # abort by the client
            code = struct.unpack_from("<I", data, 4)[0]
            if tr is not None:
                self._add(tr, frame)
                self._close(tr, ABORT, code=code, by="client")
            else:
                self._lone(t, node, frame, ABORT, None, code=code, by="client",
                           index=struct.unpack_from("<HB", data, 1))
            return
        if tr is None or not tr.segmented:
            self._lone(t, node, frame, UNPAIRED,
                       f"SDO segment request 0x{cmd:02X} outside a segmented transfer")
            return
        self._add(tr, frame)
        if ccs == 0 and tr.action == "write":  # download segment
            if cmd & 0x10 != tr.toggle and tr.problem is None:
                tr.problem = "toggle bit not alternated (client)"
            unused = (cmd >> 1) & 0x7
            if len(tr.data) < MAX_DATA:
                tr.data += data[1:8 - unused]
            tr.last_sent = bool(cmd & 0x01)
        elif ccs == 3 and tr.action == "read":  # upload segment request
            if cmd & 0x10 != tr.toggle and tr.problem is None:
                tr.problem = "toggle bit not alternated (client)"
        elif tr.problem is None:
            tr.problem = f"request 0x{cmd:02X} does not fit a {tr.action}"

    def answer(self, t: float, node: int, data: bytes) -> None:
        """A frame of the server (COB-ID 0x580 + node)."""
        frame = (0x580 + node, data)
        tr = self.open.get(node)
        if len(data) < 8:
            if tr is not None:
                self._add(tr, frame)
                self._close(tr, INVALID, detail=f"a {len(data)}-byte answer (SDO frames "
                                                "have 8)")
            else:
                self._lone(t, node, frame, INVALID, f"a {len(data)}-byte SDO answer")
            return
        cmd = data[0]
        scs = cmd >> 5
        if tr is None:
            self._unrequested(t, node, frame, cmd, data)
            return
        if tr.phase == INITIATE and struct.unpack_from("<HB", data, 1) != (tr.index, tr.sub):
            self._unrequested(t, node, frame, cmd, data)  # a late answer to another request
            return
        self._add(tr, frame)
        if scs == 4:
            self._close(tr, ABORT, code=struct.unpack_from("<I", data, 4)[0], by="device")
            return
        if tr.block:
            self._close(tr, INVALID, detail="block transfers are not decoded")
            return
        if tr.action == "read":
            if scs == 2:  # initiate upload response
                if cmd & 0x02:
                    size = 4 - ((cmd >> 2) & 0x3) if cmd & 0x01 else 4
                    tr.data = bytearray(data[4:4 + size])
                    self._close(tr, OK)
                    return
                tr.segmented = True
                tr.phase = SEGMENTS
                if cmd & 0x01:
                    tr.size = struct.unpack_from("<I", data, 4)[0]
                return
            if scs == 0 and tr.phase == SEGMENTS:  # upload segment
                if cmd & 0x10 != tr.toggle:
                    self._close(tr, INVALID, detail="toggle bit not alternated")
                    return
                tr.toggle ^= 0x10
                unused = (cmd >> 1) & 0x7
                if len(tr.data) < MAX_DATA:
                    tr.data += data[1:8 - unused]
                if cmd & 0x01:
                    if tr.size is not None and len(tr.data) != tr.size:
                        self._close(tr, INVALID, detail=f"{len(tr.data)} of the {tr.size} "
                                                        "bytes announced")
                        return
                    self._close(tr, OK)
                return
        elif tr.action == "write":
            if scs == 3 and tr.phase == INITIATE:
                if not tr.segmented:
                    self._close(tr, OK)
                else:
                    tr.phase = SEGMENTS  # the segments follow
                return
            if scs == 1 and tr.phase == SEGMENTS:
                if cmd & 0x10 != tr.toggle:
                    self._close(tr, INVALID, detail="toggle bit not alternated")
                    return
                tr.toggle ^= 0x10
                if tr.last_sent:
                    if tr.size is not None and len(tr.data) != tr.size:
                        self._close(tr, INVALID, detail=f"{len(tr.data)} of the {tr.size} "
                                                        "bytes announced")
                        return
                    self._close(tr, OK)
                return
        self._close(tr, INVALID, detail=f"answer 0x{cmd:02X} does not fit a {tr.action}")

    # -- events ------------------------------------------------------------------------------

    def _add(self, tr: Transfer, frame: FrameRef) -> None:
        if len(tr.frames) < MAX_FRAMES:
            tr.frames.append(frame)
        else:
            tr.dropped += 1

    def _close(self, tr: Transfer, result: str, *, detail: str | None = None,
               code: int | None = None, by: str | None = None) -> None:
        self.open.pop(tr.node, None)
        if result == NO_ANSWER and tr.action == "read":
            self.misses += 1
        if result == OK:
            self._answered[tr.node] = (tr.index, tr.sub, tr.t)
        fields = self._fields(tr.node, tr.action, tr.index, tr.sub,
                              bytes(tr.data) if (result == OK or tr.action == "write") else
                              None, result)
        fields["segmented"] = tr.segmented
        if tr.segmented:
            fields["size"] = len(tr.data)
        if code is not None:
            fields.update(_abort(code, by))
        if detail is None and tr.problem is not None and result == OK:
            detail = tr.problem
        fields["detail"] = detail
        if tr.dropped:
            fields["frames_left_out"] = tr.dropped
        if result == OK and tr.action == "read":
            news = self.book.learn(tr.node, tr.index, tr.sub, bytes(tr.data))
            if news:
                fields["identity"] = news
        if result == OK:
            self.pdos.learn(tr.node, tr.index, tr.sub, bytes(tr.data))
        self.emit(Event(tr.t, SDO, tr.node, fields, tr.frames, tr.seq))

    def _fields(self, node: int, action: str, index: int, sub: int, data: bytes | None,
                result: str) -> Fields:
        obj = self.book.resolve(node, index, sub)
        fields: Fields = {"action": action, "object": format_object(index, sub),
                          "index": index, "subindex": sub, "name": obj.name,
                          "dictionary": obj.dictionary, "result": result}
        if data is not None and (data or action == "read"):
            d = self.book.decode(node, obj, data, index)
            fields.update(value=d.value, raw=d.raw, unit=d.unit,
                          value_text=shown(d.value, d.unit, d.text),
                          data_hex=data.hex().upper())
            if d.invalid is not None:
                fields["invalid"] = d.invalid
                if result == OK:
                    fields["result"] = INVALID
        else:
            fields.update(value=None, raw=None, unit=None, value_text=None, data_hex=None)
        if obj.dictionary == "raw" and index >= 0x2000 and not self.book.is_tk(node):
            fields["note"] = (f"node {node} not identified as a TK actuator: not read with "
                              f"the TK EDS (--tk {node} if it is one)")
        return fields

    def _lone(self, t: float, node: int, frame: FrameRef, result: str, detail: str | None,
              *, code: int | None = None, by: str | None = None,
              index: tuple[int, int] | None = None) -> None:
        fields: Fields
        if index is not None:
            fields = self._fields(node, "abort", index[0], index[1], None, result)
        else:
            fields = {"action": "frame", "object": None, "index": None, "subindex": None,
                      "name": None, "dictionary": "raw", "result": result, "value": None,
                      "raw": None, "unit": None, "value_text": None,
                      "data_hex": frame[1].hex().upper()}
        fields["segmented"] = False
        if code is not None:
            fields.update(_abort(code, by))
        fields["detail"] = detail
        self.emit(Event(t, SDO, node, fields, [frame], self.next_seq()))

    def _unrequested(self, t: float, node: int, frame: FrameRef, cmd: int,
                     data: bytes) -> None:
        """An answer with no open request: a duplicate, or one whose request was not seen."""
        scs = cmd >> 5
        index, sub = struct.unpack_from("<HB", data, 1)
        last = self._answered.get(node)
        if scs == 4:
            fields = self._fields(node, "abort", index, sub, None, UNPAIRED)
            fields.update(_abort(struct.unpack_from("<I", data, 4)[0], "device"))
            fields["detail"] = "abort with no transfer open (its request was not seen)"
        elif scs == 2 and cmd & 0x02:
            size = 4 - ((cmd >> 2) & 0x3) if cmd & 0x01 else 4
            fields = self._fields(node, "read", index, sub, bytes(data[4:4 + size]),
                                  UNPAIRED)
            fields["detail"] = "answer with no request seen"
        elif scs == 3:
            fields = self._fields(node, "write", index, sub, None, UNPAIRED)
            fields["detail"] = "write confirmed with no request seen"
        else:
            fields = {"action": "frame", "object": None, "index": None, "subindex": None,
                      "name": None, "dictionary": "raw", "result": UNPAIRED, "value": None,
                      "raw": None, "unit": None, "value_text": None,
                      "data_hex": data.hex().upper(),
                      "detail": f"SDO answer 0x{cmd:02X} outside a transfer"}
        if scs in (2, 3, 4) and last is not None and last[:2] == (index, sub):
            fields["detail"] = ("a second answer to the same request: two devices on node "
                                f"{node}?")
            fields["duplicate"] = True
        fields["segmented"] = False
        self.emit(Event(t, SDO, node, fields, [frame], self.next_seq()))


def _abort(code: int, by: str | None) -> Fields:
    return {"abort_code": code, "abort_code_hex": f"0x{code:08X}",
            "abort_text": abort_text(code), "aborted_by": by}
