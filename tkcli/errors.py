"""The one exception tree of tkcli; each class carries the exit code of DESIGN §6.

Kept free of heavy imports: the CLI imports it on every start-up path.
"""

from __future__ import annotations

from typing import Any


class TkError(Exception):
    """Base of every error tkcli reports; ``exit_code`` is the process exit status."""

    exit_code = 1
    kind = "internal"

    def __init__(
        self,
        message: str,
        *,
        hint: str | None = None,
        node: int | None = None,
        **details: Any,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.hint = hint
        self.node = node
        self.details = details
        self.result: object = None  # the job's Result, when a library call raised this

    def as_dict(self) -> dict[str, Any]:
        doc: dict[str, Any] = {
            "type": self.kind,
            "message": self.message,
            "hint": self.hint,
            "node": self.node,
            "exit_code": self.exit_code,
        }
        doc.update(self.details)
        return doc


class UsageError(TkError):
    """Bad option or value; nothing was sent on the bus."""

    exit_code = 2
    kind = "usage"


class ProfileError(UsageError):
    """A malformed profile or bus file."""

    kind = "profile"


class BusError(TkError):
    """The bus cannot be used: interface missing, cannot open, bus-off, server gone."""

    exit_code = 3
    kind = "bus"


class NoResponse(TkError):
    """A node did not answer (absent, muted, timed out, or answered garbage)."""

    exit_code = 4
    kind = "no_response"


class DeviceRefused(TkError):
    """The device refused a request: SDO abort (code in ``details['abort_code']``)."""

    exit_code = 5
    kind = "refused"


class InvalidAnswer(DeviceRefused):
    """A device answered, but not with a valid SDO frame or a possible value."""

    kind = "invalid_answer"


class VerifyError(TkError):
    """A read-back differed or a node did not reappear where it should."""

    exit_code = 6
    kind = "verify"


class PartialFailure(TkError):
    """A multi-part job where some parts failed."""

    exit_code = 7
    kind = "partial"


class FaultActive(TkError):
    """Faults were found or could not be cleared."""

    exit_code = 8
    kind = "fault"


class Mismatch(TkError):
    """Found something other than expected (diff, scan --expect)."""

    exit_code = 9
    kind = "mismatch"


class NotTkActuator(Mismatch):
    """The node's identity (0x1018) says it is not a TK actuator: nothing TK is done to it."""

    kind = "not_tk"


class SharedId(Mismatch):
    """Two or more devices answer on one node ID: no write is sent to that ID."""

    kind = "shared_id"


class Interrupted(TkError):
    """Ctrl-C; the job stopped at a safe point."""

    exit_code = 130
    kind = "interrupted"


EXIT_CODES: list[tuple[int, str]] = [
    (0, "success"),
    (1, "internal error (a bug: the message says how to report it)"),
    (2, "usage or invalid value: bad option, out-of-range parameter, malformed profile; "
        "nothing was sent"),
    (3, "bus unavailable: interface missing, cannot open, bus-off, sim server gone"),
    (4, "no response: node absent or timed out"),
    (5, "refused by the device: SDO abort (code shown), invalid answer, LSS error"),
    (6, "verification failed: read-back differs, node did not reappear at its new ID or bitrate"),
    (7, "partial: a multi-node or multi-parameter job where some parts failed (each listed); "
        "with `--bus a,b`, some buses failed and others did not"),
    (8, "fault active: faults found, or --clear could not clear them"),
    (9, "mismatch: diff found differences, scan --expect found another set, the node is "
        "not a TK actuator, two devices share the ID"),
    (130, "interrupted"),
]
