"""backups list | show | prune: the backup files by serial and date."""

from __future__ import annotations

from typing import Any

from tkcli.ops.backups import BackupFile, ListResult, PrunePlan, PruneResult, ShowResult
from tkcli.render.common import schema
from tkcli.render.output import Out


def _when(b: BackupFile) -> str:
    return b.time.strftime("%Y-%m-%d %H:%M:%S UTC")


def _row(b: BackupFile, newest: set[Any]) -> list[str]:
    return [str(b.serial) if b.serial is not None else "?", _when(b),
            "" if b.node_id is None else str(b.node_id), b.reason or "?",
            "newest" if b.path in newest else "", b.path.name]


HEADERS = ("serial", "time", "node", "before", "", "file")


class _List:
    def document(self, result: ListResult) -> dict[str, Any]:
        newest = result.newest
        return {"schema": schema("backups-list"), "backup_dir": str(result.backup_dir),
                "serial": result.serial,
                "backups": [dict(b.as_dict(), newest=b.path in newest)
                            for b in result.backups]}

    def human(self, result: ListResult, out: Out) -> None:
        if not result.backups:
            which = f" of serial {result.serial}" if result.serial is not None else ""
            out.line(f"no backups{which} in {result.backup_dir}")
            return
        newest = result.newest
        serials = {b.key for b in result.backups}
        out.table(HEADERS, [_row(b, newest) for b in result.backups],
                  title=f"{len(result.backups)} backup(s) of {len(serials)} actuator(s) in "
                        f"{result.backup_dir}")
        out.line("restore one: tkcli apply FILE --save   (tkcli backups show FILE first)")


class _Show:
    def document(self, result: ShowResult) -> dict[str, Any]:
        d: dict[str, Any] = {"schema": schema("backups-show")}
        d.update(result.backup.as_dict())
        d["content"] = result.document
        return d

    def human(self, result: ShowResult, out: Out) -> None:
        b = result.backup
        out.line(f"{b.path}")
        out.line(f"serial {b.serial if b.serial is not None else '?'}, node "
                 f"{b.node_id if b.node_id is not None else '?'}, taken {_when(b)} before "
                 f"{b.reason or '?'}")
        out.line("")
        out.line(result.text.rstrip("\n"))
        out.line("")
        out.line(f"restore: tkcli apply {b.path} --save")


class _Prune:
    def document(self, result: PruneResult) -> dict[str, Any]:
        p = result.plan
        return {"schema": schema("backups-prune"), "backup_dir": str(p.backup_dir),
                "dry_run": False, "keep": p.keep, "older_than_days": p.older_than_days,
                "all": p.include_newest,
                "deleted": [b.as_dict() for b in result.deleted],
                "kept": [b.as_dict() for b in p.kept],
                "errors": [{"file": f, "message": m} for f, m in result.errors.items()]}

    def human(self, result: PruneResult, out: Out) -> None:
        p = result.plan
        out.line(f"deleted {len(result.deleted)} backup(s) from {p.backup_dir}; kept "
                 f"{len(p.kept)}" + ("" if p.include_newest else
                                     " (the newest of each serial always stays)"))
        for b in result.deleted:
            out.line(f"  deleted {b.path.name}")


list_ = _List()  # the two faces of each document (``document``, ``human``)
show = _Show()
prune = _Prune()


def plan_document(plan: PrunePlan) -> dict[str, Any]:
    return {"schema": schema("backups-prune"), "backup_dir": str(plan.backup_dir),
            "dry_run": True, "keep": plan.keep, "older_than_days": plan.older_than_days,
            "all": plan.include_newest, "deleted": [b.as_dict() for b in plan.delete],
            "kept": [b.as_dict() for b in plan.kept], "errors": []}


def plan_human(plan: PrunePlan, out: Out) -> None:
    out.line(f"dry run: nothing is deleted. {len(plan.delete)} of "
             f"{len(plan.delete) + len(plan.kept)} backup(s) in {plan.backup_dir} would go:")
    for b in plan.delete:
        out.line(f"  {b.path.name}  (serial {b.serial}, {_when(b)}, before {b.reason or '?'})")
    if not plan.delete:
        out.line("  (none)")
