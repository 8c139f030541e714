"""``--bus a,b`` / ``--bus all``: one command on several buses in parallel (DESIGN §15).

The command line runs once per bus, each in a thread of its own with a Runtime whose bus
is that bus's Link (``Runtime.bus_link``) and whose output is captured (``Runtime.sink``,
JSON always), so the job is the command's own plan + run, unchanged. The parts are merged
into one ``tkcli.buses/1`` document (each bus's own document inside, and every node with
its ``bus``), or a table with a bus column; the exit code is the worst by DESIGN §6 (7 when
some buses failed and others did not; 8 or 9 when a fault or a mismatch is all there is).

A bus that cannot be opened is that bus's error (exit 3 for it); the others still run.
Commands that make no sense across buses are refused before any bus is opened (exit 2).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from tkcli.errors import UsageError

if TYPE_CHECKING:
    from tkcli.cli.runtime import Runtime
    from tkcli.link import Link

# node-addressed commands that run on each bus
READS = {"scan", "info", "get", "status", "faults", "dump"}
# write commands: only with NODES `all` (node 3 of two buses is two actuators)
WRITES = {"set-impedance", "mode", "save"}
COMMANDS = READS | WRITES


class FanOut(Exception):  # a signal to the entry point, not an error
    """Raised by ``Runtime.link`` when --bus names several buses: run the line per bus."""


def check(rt: Runtime, command: str, params: dict[str, Any]) -> None:
    """Before any bus is opened: the command can run across buses (UsageError if not)."""
    if command not in COMMANDS:
        raise UsageError(f"{command} works on one bus at a time and --bus {rt.bus} names "
                         "several; give one bus (--bus NAME)",
                         hint="commands that run on several buses: "
                              f"{', '.join(sorted(COMMANDS))}")
    if rt.auto_bitrate:
        raise UsageError(f"-b auto with --bus {rt.bus}: find each bus's rate on its own "
                         "(--bus NAME -b auto scan), then name it in the buses file")
    output = params.get("output")
    if command == "dump" and output is not None and "{bus}" not in str(output):
        raise UsageError(f"dump -o {output} on several buses: one file per bus needs {{bus}} "
                         "in the path, e.g. -o dump-{bus}.yaml")
    nodes = params.get("nodes")
    if command in WRITES and getattr(nodes, "ids", None) is not None:
        raise UsageError(f"{command} {nodes.describe() if nodes is not None else ''} on "
                         f"several buses: the same node ID on two buses is two actuators; "
                         "address all, or one bus with --bus NAME")


@dataclass
class Part:
    """One bus's run: its exit code, its document (or error document) and stderr notes."""

    bus: str
    code: int = 0
    docs: list[dict[str, Any]] = field(default_factory=list)

    @property
    def document(self) -> dict[str, Any] | None:
        """The command's own document (inside the error document of a failure)."""
        for d in self.docs:
            if "error" in d and str(d.get("schema", "")).startswith("tkcli.error/"):
                result = d["error"].get("result")
                return result if isinstance(result, dict) else None
            return d
        return None

    @property
    def error(self) -> dict[str, Any] | None:
        for d in self.docs:
            if str(d.get("schema", "")).startswith("tkcli.error/"):
                err = d.get("error")
                return dict(err) if isinstance(err, dict) else None
        return None


def run(args: list[str], rt: Runtime, prog_name: str) -> int:
    """The command line on every bus --bus names, in parallel; the merged result."""
    from tkcli.cli import buses as cli_buses
    from tkcli.cli import interrupt
    from tkcli.errors import TkError

    names = cli_buses.selection(rt) or []
    named = cli_buses.named(rt, names)
    parts = {b.name: Part(b.name) for b in named}
    interrupt.begin()
    with cli_buses.open_many(rt, named) as links:
        threads = []
        for name, link in links.items():
            if isinstance(link, TkError):
                parts[name].code = link.exit_code
                parts[name].docs.append(error_doc(link))
                continue
            t = threading.Thread(target=_one, args=(args, rt, link, parts[name], prog_name),
                                 daemon=True, name=f"tkcli-bus-{name}")
            t.start()
            threads.append(t)
        for t in threads:
            t.join()
    return report(rt, [parts[b.name] for b in named])


def _one(args: list[str], rt: Runtime, link: Link, part: Part, prog_name: str) -> None:
    from tkcli.cli.main import run as run_line
    from tkcli.cli.runtime import Runtime

    child = Runtime(interface=rt.interface, channel=rt.channel, bitrate=rt.bitrate,
                    timeout=rt.timeout, json=True, debug=rt.debug, sim_state=rt.sim_state,
                    yes_all=rt.yes_all, dry_run_all=rt.dry_run_all, can_prompt=False,
                    no_prompt="it runs on several buses at once")
    child._model = rt.model
    child.bus_link = link
    child.sink = part.docs.append
    # `dump -o dump-{bus}.yaml`: each bus its own file
    part.code = run_line([a.replace("{bus}", part.bus) for a in args], prog_name, child)


def error_doc(exc: Any) -> dict[str, Any]:
    from tkcli.render.common import schema

    return {"schema": schema("error"), "error": exc.as_dict()}


def worst(codes: list[int]) -> int:
    """DESIGN §6 for parts: 130 if interrupted; all alike: theirs; only faults or
    mismatches beside successes: 8 (or 9); otherwise 7 when some failed."""
    if 130 in codes:
        return 130
    failed = [c for c in codes if c]
    if not failed:
        return 0
    if set(failed) <= {8, 9}:
        return 8 if 8 in failed else 9
    if len(failed) == len(codes) and len(set(failed)) == 1:
        return failed[0]
    return 7


def report(rt: Runtime, parts: list[Part], *, human: bool = True) -> int:
    """Print the merged result (0), or raise the merged failure (the worst code)."""
    from tkcli.errors import TkError
    from tkcli.render import buses as render

    code = worst([p.code for p in parts])
    doc = render.document(parts, code)
    rt.quiet()
    if code == 0:
        if rt.json:
            rt.emit(doc)
        elif human:
            render.human(parts, rt.out())
        return 0
    if not rt.json and human:
        render.human(parts, rt.out())
    failed = [p for p in parts if p.code]
    first = failed[0].error or {}
    text = "; ".join(f"bus {p.bus}: {(p.error or {}).get('message', f'exit {p.code}')}"
                     for p in failed)
    node = first.get("node")
    err = TkError(text, hint=first.get("hint"), node=node if isinstance(node, int) else None,
                  bus=failed[0].bus, result=doc)
    err.exit_code = code
    err.kind = "buses"
    raise err
