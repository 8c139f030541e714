"""The identity guard for read-only jobs (DESIGN §3.1): which nodes are read, which reported.

A write job refuses a list whole when one named node does not answer; a read-only job
(faults, faults --watch, monitor) reads what can be read and reports the rest per node.
Foreign devices and shared IDs are refused exactly as for writes: TK objects are read only
on a node whose identity says TK, one device.
"""

from __future__ import annotations

from dataclasses import dataclass

from tkcli.errors import NoResponse, PartialFailure, TkError
from tkcli.ops.identity import Identity, Selection, not_tk_error, shared_error
from tkcli.ops.write import Skip, skips_of


@dataclass(frozen=True)
class Readable:
    targets: tuple[Identity, ...]  # TK actuators, one device each: read these
    unidentified: tuple[Identity, ...]  # answered nothing usable: reported per node
    skipped: tuple[Skip, ...]  # 'all': foreign devices, listed (not a failure)


def readable(selection: Selection, action: str) -> Readable:
    """The nodes a read-only job reads, or the refusal of §3.1 before any TK object is read.

    ``action`` ends the refusal message (``"TK objects are read only on TK actuators"``)."""
    if selection.shared:
        raise shared_error(selection.shared[0], "its answers would be ambiguous")
    if not selection.all and selection.foreign:
        raise not_tk_error(selection.foreign[0], action)
    targets = tuple(sorted(selection.targets, key=lambda i: i.node_id))
    silent = tuple(sorted(selection.unidentified, key=lambda i: i.node_id))
    if not targets:
        if silent:
            raise none_answered(silent)
        raise NoResponse("no TK actuator answered",
                         hint="check power, wiring, termination and the bitrate (-b); "
                              "`tkcli scan` lists what answers")
    skipped = tuple(s for s in skips_of(selection) if not s.failed) if selection.all else ()
    return Readable(targets, silent, skipped)


def none_answered(silent: tuple[Identity, ...]) -> TkError:
    """Not one of the named nodes could be identified: that error, or one for all."""
    errors = [i.error for i in silent if i.error is not None]
    if len(silent) == 1 and errors:
        return errors[0]
    text = "; ".join(f"node {i.node_id}: {i.error.message if i.error else 'no identity'}"
                     for i in silent)
    if errors and all(isinstance(e, NoResponse) for e in errors):
        return NoResponse(f"no node answered: {text}", node=silent[0].node_id,
                          hint="`tkcli scan` lists the nodes that answer")
    return PartialFailure(f"no node could be identified: {text}", node=silent[0].node_id,
                          failed=[i.node_id for i in silent])
