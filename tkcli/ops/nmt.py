"""NMT commands, with the boot-up of a reset confirmed (listening before it is sent)."""

from __future__ import annotations

from dataclasses import dataclass

from tkcli.link import Link
from tkcli.link.link import NMT_COMMANDS

BOOT_TIMEOUT = 2.0


@dataclass
class NmtResult:
    node_id: int  # 0 = broadcast
    command: str
    booted: list[int] | None = None  # for resets: the nodes whose boot-up was heard


def plan(command: str, nodes: list[int] | None) -> list[str]:
    code = NMT_COMMANDS[command]
    targets = [0] if nodes is None else nodes
    return [f"NMT {command} {'all nodes' if t == 0 else f'node {t}'}: "
            f"frame 000#{code:02X}{t:02X}" for t in targets]


def send(link: Link, command: str, nodes: list[int] | None,
         boot_timeout: float = BOOT_TIMEOUT) -> list[NmtResult]:
    """Send ``command`` to each node (None = broadcast). Resets wait for the boot-ups."""
    targets = [0] if nodes is None else nodes
    results = []
    resets = command in ("reset", "reset-comm")

    def bootup(cob: int, data: bytes) -> bool:
        return 0x701 <= cob <= 0x77F and data[:1] == b"\x00"

    with link.capture(bootup) as cap:  # listening first: a fast boot-up is not missed
        for t in targets:
            link.nmt(t, command)
            results.append(NmtResult(t, command))
        if resets:
            want = None if nodes is None else set(nodes)
            import time

            deadline = time.monotonic() + boot_timeout
            while time.monotonic() < deadline:
                seen = {f.cob_id - 0x700 for f in cap.snapshot()}
                if want is not None and want <= seen:
                    break
                cap.wait_for(lambda f: False, 0.02)
            seen_ids = sorted({f.cob_id - 0x700 for f in cap.snapshot()})
            for r in results:
                r.booted = seen_ids if r.node_id == 0 else [i for i in seen_ids
                                                            if i == r.node_id]
    return results
