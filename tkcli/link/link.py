"""Link: one canopen network on one python-can bus, with per-node SDO serialisation.

Every library exception (canopen, python-can, python-can-remote's ``OSError``\\ s) is mapped
here onto the project's exception tree, so nothing above this layer sees them.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any, NamedTuple

from tkcli.device import codec
from tkcli.device.model import (
    SERVED_SIM_CHANNEL,
    DeviceModel,
    ObjectRef,
    Param,
    Value,
    format_object,
    sim_channel,
)
from tkcli.errors import BusError, DeviceRefused, NoResponse, TkError, UsageError
from tkcli.link.aborts import ABORT_HINT, abort_text
from tkcli.link.config import BusConfig

NMT_COMMANDS = {"start": 0x01, "stop": 0x02, "preop": 0x80, "reset": 0x81, "reset-comm": 0x82}
NMT_STATES = {0x00: "boot-up", 0x04: "stopped", 0x05: "operational", 0x7F: "pre-operational"}

# bits of one 8-byte standard frame with worst-case stuffing, for pacing and wait sizing
FRAME_BITS = 135


class Frame(NamedTuple):
    cob_id: int
    data: bytes
    timestamp: float


class Capture:
    """Frames seen on the bus while it is active; thread-safe."""

    def __init__(self, accept: Callable[[int, bytes], bool] | None = None) -> None:
        self._accept = accept
        self.frames: list[Frame] = []
        self._cond = threading.Condition()
        self.last_time = 0.0

    def feed(self, cob_id: int, data: bytes, timestamp: float) -> None:
        if self._accept is not None and not self._accept(cob_id, data):
            return
        with self._cond:
            self.frames.append(Frame(cob_id, bytes(data), timestamp))
            self.last_time = time.monotonic()
            self._cond.notify_all()

    def wait_for(self, pred: Callable[[Frame], bool], timeout: float) -> Frame | None:
        deadline = time.monotonic() + timeout
        seen = 0
        with self._cond:
            while True:
                for f in self.frames[seen:]:
                    if pred(f):
                        return f
                seen = len(self.frames)
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)

    def snapshot(self) -> list[Frame]:
        with self._cond:
            return list(self.frames)

    def since(self, seen: int, timeout: float = 0.0) -> list[Frame]:
        """Frames after the first ``seen``; waits up to ``timeout`` for one to arrive."""
        with self._cond:
            if len(self.frames) <= seen and timeout > 0:
                self._cond.wait(timeout)
            return self.frames[seen:]


class _Tap:
    """A python-can listener feeding every received frame to the active captures."""

    def __init__(self) -> None:
        self.captures: list[Capture] = []
        self.lock = threading.Lock()

    def on_message_received(self, msg: Any) -> None:
        if msg.is_error_frame or msg.is_remote_frame:
            return
        with self.lock:
            caps = list(self.captures)
        for c in caps:
            c.feed(msg.arbitration_id, bytes(msg.data), msg.timestamp)

    __call__ = on_message_received

    def on_error(self, exc: Exception) -> None:  # python-can calls this on receive errors
        pass

    def stop(self) -> None:
        pass


class Link:
    """An open connection to the bus, for SDO, NMT and passive listening."""

    def __init__(self, config: BusConfig, model: DeviceModel) -> None:
        self.config = config
        self.model = model
        self._network: Any = None
        self._nodes: dict[int, Any] = {}
        self._locks: dict[int, threading.Lock] = {}
        self._locks_guard = threading.Lock()
        self._tap = _Tap()
        self.frames_sent = 0
        self.served_sim = False

    # -- lifetime ------------------------------------------------------------------------

    @property
    def simulated(self) -> bool:
        """In-process sim, or the actuators of a `tkcli sim serve` reached over remote."""
        return self.config.simulated or self.served_sim

    @property
    def bitrate(self) -> int | None:
        return self.config.bitrate

    def describe(self) -> str:
        text = self.config.describe()
        return text + " (tkcli sim serve: simulated actuators)" if self.served_sim else text

    def open(self) -> None:
        import can
        import canopen

        # canopen's default (1 s) makes every disconnect cost ~0.7 s (canopen-notes §4.1)
        canopen.Network.NOTIFIER_CYCLE = 0.01
        cfg = self.config
        kwargs: dict[str, Any] = dict(cfg.extra)
        if cfg.simulated:
            assert cfg.bitrate is not None
            kwargs.update(interface="virtual", channel=sim_channel(cfg.channel or "tkcli",
                                                                   cfg.bitrate))
        else:
            if cfg.interface is None:
                raise BusError("no CAN interface configured",
                               hint="give -i/--interface (e.g. -i socketcan -c can0), set "
                                    "TKCLI_INTERFACE, or try the virtual actuators with -i sim")
            kwargs["interface"] = cfg.interface
            if cfg.channel is not None:
                kwargs["channel"] = cfg.channel
            if cfg.bitrate is not None:
                kwargs["bitrate"] = cfg.bitrate
        try:
            bus = can.Bus(**kwargs)
        except (can.CanError, OSError, ValueError, ImportError, TypeError) as exc:
            hint = ("is `tkcli sim serve` running at that URL?" if cfg.interface == "remote"
                    else "check the adapter, its driver and -i/-c; "
                         "or use -i sim for the virtual actuators")
            raise BusError(f"cannot open CAN interface {self.describe()}: {exc}",
                           hint=hint) from None
        except Exception as exc:  # python-can-remote raises its own types on connect
            raise BusError(f"cannot open CAN interface {self.describe()}: {exc}",
                           hint="check -i/-c; or use -i sim for the virtual actuators") from None
        if cfg.interface == "remote":
            # the server names its channel after itself: say that these are simulated
            self.served_sim = SERVED_SIM_CHANNEL in str(getattr(bus, "channel_info", ""))
            # python-can-remote's server-side periodic tasks are broken (canopen-notes §5.2)
            bus._send_periodic_internal = (  # type: ignore[method-assign]
                can.BusABC._send_periodic_internal.__get__(bus))
        net: Any = canopen.Network(bus)
        net.listeners.append(self._tap)
        try:
            net.connect()
        except Exception as exc:
            raise BusError(f"cannot start the CAN notifier on {self.describe()}: {exc}") \
                from None
        self._network = net

    def close(self) -> None:
        net, self._network = self._network, None
        self._nodes.clear()
        if net is None:
            return
        with contextlib.suppress(Exception):
            net.disconnect()
        bus = getattr(net, "bus", None)
        if bus is not None and getattr(bus, "_is_shutdown", True) is False:
            # python-can-remote's shutdown raises on a dead socket before it marks the bus
            # closed; python-can would then retry at exit and print a traceback
            bus._is_shutdown = True

    def reopen(self, bitrate: int) -> None:
        """Close and open again at another bitrate (most adapters cannot change it live)."""
        self.close()
        self.config = self.config.with_bitrate(bitrate)
        self.open()

    def __enter__(self) -> Link:
        if self._network is None:
            self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- plumbing ------------------------------------------------------------------------

    def _net(self) -> Any:
        if self._network is None:
            raise BusError("the bus is not open")
        return self._network

    def node_lock(self, node_id: int) -> threading.Lock:
        with self._locks_guard:
            lock = self._locks.get(node_id)
            if lock is None:
                lock = self._locks[node_id] = threading.Lock()
            return lock

    def _remote(self, node_id: int) -> Any:
        node = self._nodes.get(node_id)
        if node is None:
            import canopen

            od: Any = canopen.ObjectDictionary()  # type: ignore[no-untyped-call]
            node = canopen.RemoteNode(node_id, od)
            node.associate_network(self._net())
            node.sdo.RESPONSE_TIMEOUT = self.config.timeout
            node.sdo.MAX_RETRIES = 1  # counts attempts (canopen-notes §4.3): one, no retry
            self._nodes[node_id] = node
        return node

    def forget(self, node_id: int) -> None:
        node = self._nodes.pop(node_id, None)
        if node is not None:
            with contextlib.suppress(Exception):
                node.remove_network()

    def send(self, cob_id: int, data: bytes) -> None:
        try:
            self._net().send_message(cob_id, bytes(data))
            self.frames_sent += 1
        except TkError:
            raise
        except Exception as exc:
            raise BusError(f"cannot send on {self.describe()}: {exc}",
                           hint="check the adapter and the bus (bus-off? server gone?)") \
                from None

    @contextlib.contextmanager
    def capture(self, accept: Callable[[int, bytes], bool] | None = None) -> Iterator[Capture]:
        """Listen passively; frames received while the block runs are in the capture."""
        cap = Capture(accept)
        with self._tap.lock:
            self._tap.captures.append(cap)
        try:
            yield cap
        finally:
            with self._tap.lock:
                self._tap.captures.remove(cap)

    def _sdo(self, node_id: int, what: str, fn: Callable[[Any], Any]) -> Any:
        import can
        from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

        with self.node_lock(node_id):
            node = self._remote(node_id)
            try:
                return fn(node)
            except SdoAbortedError as exc:
                code = int(exc.code)
                raise DeviceRefused(
                    f"node {node_id} refused {what}: SDO abort 0x{code:08X} ({abort_text(code)})",
                    hint=ABORT_HINT.get(code), node=node_id, abort_code=code,
                    abort_code_hex=f"0x{code:08X}", abort_text=abort_text(code),
                ) from None
            except SdoCommunicationError as exc:
                text = str(exc)
                if "No SDO response" in text:
                    raise NoResponse(
                        f"node {node_id} did not answer {what} within "
                        f"{self.config.timeout:g} s on {self.describe()}",
                        hint=f"is node {node_id} powered, at this bitrate, and not STOPPED? "
                             "`tkcli scan` lists the nodes that answer", node=node_id,
                    ) from None
                raise NoResponse(f"node {node_id} gave an invalid answer to {what}: {text}",
                                 hint="two devices sharing one node ID, or another SDO client "
                                      "on the bus; `tkcli scan` flags duplicates",
                                 node=node_id) from None
            except (can.CanError, OSError) as exc:
                raise BusError(f"bus error during {what} on node {node_id}: {exc}",
                               hint="check the adapter and the bus (bus-off? server gone?)",
                               node=node_id) from None
            except TkError:
                raise
            except Exception as exc:
                if type(exc).__name__ == "WebsocketClosed":
                    raise BusError(f"the sim server closed the connection: {exc}",
                                   hint="is `tkcli sim serve` still running?") from None
                raise

    # -- SDO -----------------------------------------------------------------------------

    def upload(self, node_id: int, index: int, subindex: int = 0) -> bytes:
        what = f"read of {format_object(index, subindex)}"
        data: bytes = self._sdo(node_id, what, lambda n: n.sdo.upload(index, subindex))
        return data

    def download(self, node_id: int, index: int, subindex: int, data: bytes) -> None:
        what = f"write of {format_object(index, subindex)}"
        self._sdo(node_id, what, lambda n: n.sdo.download(index, subindex, bytes(data)))

    def read(self, node_id: int, ref: Param | ObjectRef) -> Value:
        data = self.upload(node_id, ref.index, ref.subindex)
        return codec.decode(ref.dtype, data)

    def read_name(self, node_id: int, name: str) -> Value:
        return self.read(node_id, self.model.param(name))

    def write(self, node_id: int, ref: Param | ObjectRef, value: Value) -> None:
        if not ref.access or ref.access in ("ro", "const"):
            raise UsageError(f"{_ref_name(ref)} is read-only")
        self.download(node_id, ref.index, ref.subindex, codec.encode(ref.dtype, value))

    def read_many(self, nodes: Sequence[int], refs: Sequence[Param | ObjectRef]) \
            -> dict[int, list[Value | TkError]]:
        """Read ``refs`` from every node in ``nodes``, all nodes at once (see batch.py)."""
        from tkcli.link.batch import upload_many

        jobs = {n: [(r.index, r.subindex) for r in refs] for n in nodes}
        raw = upload_many(self, jobs, self.config.timeout)
        out: dict[int, list[Value | TkError]] = {}
        for n, results in raw.items():
            out[n] = [r if isinstance(r, TkError) else codec.decode(ref.dtype, r)
                      for r, ref in zip(results, refs)]
        return out

    # -- NMT -----------------------------------------------------------------------------

    def nmt(self, node_id: int, command: str) -> None:
        """Send an NMT command to one node (0 = all). No confirmation exists in CANopen."""
        code = NMT_COMMANDS[command]
        self.send(0x000, bytes([code, node_id]))

    # -- discovery -----------------------------------------------------------------------

    def probe(self, ids: list[int], window: float | None = None) -> dict[int, list[bytes]]:
        """Paced SDO uploads of 0x1000 to ``ids``; every answer per node (2+ = duplicate IDs).

        Answers arrive in the capture while the probes go out; the wait after the last
        probe comes from the bitrate on a real bus and from the bench on the sim.
        """
        wanted = set(ids)
        answers: dict[int, list[bytes]] = {}
        request = bytes([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0])

        def sdo_reply(cob: int, data: bytes) -> bool:
            return 0x581 <= cob <= 0x5FF and (cob - 0x580) in wanted \
                and data[1:4] == b"\x00\x10\x00"

        rate = self.config.bitrate or 125_000
        frame_time = FRAME_BITS / rate
        burst = 16
        with self.capture(sdo_reply) as cap:
            for i, node_id in enumerate(ids):
                self.send(0x600 + node_id, request)
                if not self.simulated and (i + 1) % burst == 0:
                    # keep the adapter's transmit queue from overflowing (canopen-notes §4.2)
                    time.sleep(burst * frame_time * 1.5)
            if window is None:
                window = self.scan_window(len(ids))
            time.sleep(window)
        for f in cap.snapshot():
            answers.setdefault(f.cob_id - 0x580, []).append(f.data)
        return answers

    def collect_serials(self, node_id: int) -> list[int]:
        """Every serial number (0x1018:4) answered on one ID: two or more = a duplicate ID."""
        request = bytes([0x40, 0x18, 0x10, 0x04, 0, 0, 0, 0])

        def reply(cob: int, data: bytes) -> bool:
            return cob == 0x580 + node_id and data[:4] == bytes([0x43, 0x18, 0x10, 0x04])

        with self.node_lock(node_id), self.capture(reply) as cap:
            self.send(0x600 + node_id, request)
            time.sleep(self.scan_window(1))
        return [int.from_bytes(f.data[4:8], "little") for f in cap.snapshot()]

    def scan_window(self, count: int) -> float:
        """How long to wait for probe answers after the last probe went out."""
        if self.config.scan_window is not None:
            return self.config.scan_window
        rate = self.config.bitrate or 125_000
        wire = count * 2 * FRAME_BITS / rate
        return wire + 0.05


def _ref_name(ref: Param | ObjectRef) -> str:
    return ref.name if isinstance(ref, Param) else f"{ref.text} ({ref.name})"
