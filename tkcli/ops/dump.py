"""dump: a bus file of the live devices (DESIGN §9), the input of ``diff`` and ``apply``.

``plan`` identifies the nodes: a foreign device or a shared ID named by ID is refused
(exit 9), ``all`` skips foreign devices (listed). ``run`` reads every TK actuator's
configuration at once and, given an output path, writes the file atomically; the nodes
that could not be read are listed and left out of the file (exit 7).
"""

from __future__ import annotations

import datetime
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from tkcli.device.nodes import format_nodes
from tkcli.errors import PartialFailure, TkError, UsageError
from tkcli.link import Link
from tkcli.ops import compare, identity, job, write
from tkcli.ops.backup import NodeConfig, bus_document
from tkcli.ops.compare import Present
from tkcli.ops.identity import Identity
from tkcli.ops.profiles import to_yaml
from tkcli.ops.write import Skip

NOTHING_DUMPED = "dump reads TK actuators only; nothing was dumped"
AMBIGUOUS = "their answers cannot be told apart; nothing was dumped"


@dataclass(frozen=True)
class DumpPlan:
    bus: str
    simulated: bool
    targets: tuple[Identity, ...]
    skipped: tuple[Skip, ...]
    steps: tuple[job.Step, ...]
    output: Path | None = None
    dcf_dir: Path | None = None  # --format dcf: one DCF per node into this directory


def plan(link: Link, nodes: Sequence[int] | None, output: Path | None = None, *,
         dcf_dir: Path | None = None) -> DumpPlan:
    """Who is dumped: TK actuators only; named foreign or shared IDs refuse (exit 9)."""
    if output is not None:
        check_output(output)
    if dcf_dir is not None:
        check_dcf_dir(dcf_dir)
    selection = identity.select(link, nodes)
    if selection.shared:
        raise identity.shared_error(selection.shared[0], AMBIGUOUS)
    if not selection.all and selection.foreign:
        raise identity.not_tk_error(selection.foreign[0], NOTHING_DUMPED)
    targets = selection.targets
    skipped = write.skips_of(selection)
    if not targets:
        silent = selection.unidentified
        if silent:
            raise identity.silent_error(silent, len(selection.identities), "nothing was dumped")
        selection.require_targets(NOTHING_DUMPED)  # 'all' and nothing TK: no response
    steps = [*identity.identify_steps(nodes)]
    steps += [compare.read_step(t.node_id, False, "configuration") for t in targets]
    if output is not None:
        steps.append(job.Step(None, job.NOTE, f"write the bus file {output} (atomically)"))
    if dcf_dir is not None:
        steps.append(job.Step(None, job.NOTE, f"write a DCF per node into {dcf_dir} (all "
                                              "files or none)"))
    return DumpPlan(link.describe(), link.simulated, tuple(targets), skipped, tuple(steps),
                    output, dcf_dir)


def check_output(path: Path) -> None:
    """Only a regular, writable file is replaced (DESIGN §7); checked before the first frame."""
    from tkcli.files import check_replaceable

    try:
        check_replaceable(path)
    except IsADirectoryError:
        raise UsageError(f"-o {path} is a directory; give a file name (e.g. {path}/bus.yaml)")\
            from None
    except OSError as exc:
        raise UsageError(f"-o {exc.filename or path} {exc.strerror or exc}",
                         hint="nothing was read or written; choose another -o path or make "
                              "the file writable") from None


def check_dcf_dir(path: Path) -> None:
    """--format dcf: -o is a directory that exists or can be made; checked before any frame."""
    from tkcli.ops.export_files import check_directory

    check_directory(path)


@dataclass(frozen=True)
class DumpResult:
    plan: DumpPlan
    configs: tuple[NodeConfig, ...]  # the nodes in the file
    failed: tuple[tuple[int, TkError], ...]  # TK actuators that could not be read
    document: dict[str, object]  # the bus file
    text: str  # ... as YAML
    written: Path | None = None
    dcf_files: tuple[Path, ...] = ()  # --format dcf: the DCFs written

    @property
    def models(self) -> dict[int, str | None]:
        return {t.node_id: t.model_name for t in self.plan.targets}

    def failure(self) -> TkError | None:
        bad_skips = [s for s in self.plan.skipped if s.failed]
        if not self.failed and not bad_skips:
            return None
        if not self.configs and len(self.failed) == 1 and not bad_skips:
            return self.failed[0][1]
        parts = [f"node {n}: {e.message}" for n, e in self.failed]
        parts += [f"node {s.node_id}: {s.reason}" for s in bad_skips]
        ids = sorted([n for n, _ in self.failed] + [s.node_id for s in bad_skips])
        done = [c.node_id for c in self.configs]
        return PartialFailure(
            f"{len(ids)} node(s) could not be dumped and are not in the "
            f"{'file' if self.written else 'bus file'}: " + "; ".join(parts)
            + (f"; dumped node(s) {format_nodes(done)}" if done else ""),
            node=ids[0], failed=ids,
            hint="check those nodes with `tkcli scan`, then dump them again")


def run(link: Link, plan: DumpPlan, ctx: job.JobContext) -> DumpResult:
    """Read every target's configuration; write the file (if asked) with those that answered."""
    present = compare.read_present(link, list(plan.targets))
    configs = tuple(p.config for p in present.values() if isinstance(p, Present))
    failed = tuple((n, p) for n, p in present.items() if isinstance(p, TkError))
    now = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    comment = (f"tkcli dump of node(s) {format_nodes([c.node_id for c in configs])} on "
               f"{plan.bus}, {now}")
    document = bus_document(link.model, list(configs), comment)
    text = to_yaml(document)
    written = None
    if plan.output is not None and configs:
        from tkcli.files import write_atomic

        try:
            write_atomic(plan.output, text)
        except OSError as exc:
            raise UsageError(f"cannot write {plan.output}: {exc.strerror or exc}",
                             hint="nothing was written; choose another -o path") from None
        written = plan.output
        ctx.tell("progress", f"wrote {written}")
    dcf_files: tuple[Path, ...] = ()
    if plan.dcf_dir is not None and configs:
        from tkcli.ops.export_dcf import write_dcfs

        dcf_files = write_dcfs(link.model, plan.dcf_dir, plan.bus, plan.targets,
                               configs)
        ctx.tell("progress", f"wrote {len(dcf_files)} DCF(s) into {plan.dcf_dir}")
    return DumpResult(plan, configs, failed, document, text, written, dcf_files)

