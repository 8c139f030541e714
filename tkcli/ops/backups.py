"""The backup files of DESIGN §7: list them by serial and date, show one, prune old ones.

Every persistent change writes a backup first (``tkcli/ops/backup.py``), named
``<serial>-<UTC time>.yaml`` (``node<ID>-...`` when the serial was not known), so a day of
commissioning leaves many. Pruning keeps a file when any rule keeps it: ``keep`` keeps
the newest N of each serial, ``older_than_days`` keeps those younger than that; the newest
backup of each serial is always kept unless ``include_newest`` (the CLI's ``--all``).
Files of other names in the directory are not backups and are never touched.
"""

from __future__ import annotations

import datetime
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tkcli.errors import PartialFailure, TkError, UsageError
from tkcli.files import read_text

_NAME = re.compile(r"^(?:(?P<serial>\d+)|node(?P<node>\d+))-"
                   r"(?P<stamp>\d{8}T\d{6}(?:\.\d{1,6})?)Z\.yaml$")
_COMMENT = re.compile(r"^backup of node (?P<node>\d+) before (?P<reason>.+?), "
                      r"(?P<when>\S+)$")
MAX_BYTES = 4 * 1024 * 1024


@dataclass(frozen=True)
class BackupFile:
    path: Path
    serial: int | None  # None: written for a node whose serial was not known
    time: datetime.datetime  # UTC, from the file name
    node_id: int | None = None  # the node ID it was taken at (from the file)
    reason: str | None = None  # the command it was taken before
    size_bytes: int = 0

    @property
    def key(self) -> str:
        """What 'the same actuator' means for pruning: its serial (else its node ID)."""
        return str(self.serial) if self.serial is not None else f"node{self.node_id}"

    def as_dict(self) -> dict[str, Any]:
        return {"file": self.path.name, "path": str(self.path), "serial": self.serial,
                "node_id": self.node_id, "time": self.time.isoformat(),
                "reason": self.reason, "size_bytes": self.size_bytes}


def backup_file(path: Path) -> BackupFile | None:
    """``path`` as a backup (None when its name is not a backup's)."""
    m = _NAME.match(path.name)
    if m is None:
        return None
    stamp = m.group("stamp")
    fmt = "%Y%m%dT%H%M%S.%f" if "." in stamp else "%Y%m%dT%H%M%S"
    try:
        when = datetime.datetime.strptime(stamp, fmt).replace(tzinfo=datetime.timezone.utc)
    except ValueError:
        return None
    serial = int(m.group("serial")) if m.group("serial") else None
    node = int(m.group("node")) if m.group("node") else None
    reason = None
    try:
        size = path.stat().st_size
        head = read_text(path, limit=MAX_BYTES)[:2000] if size <= MAX_BYTES else ""
    except (OSError, UsageError):  # not a regular UTF-8 file: listed without its reason
        size, head = 0, ""
    for line in head.splitlines():
        if line.startswith("comment:"):
            c = _COMMENT.match(_unquote(line[len("comment:"):].strip()))
            if c is not None:
                node, reason = int(c.group("node")), c.group("reason")
            break
    return BackupFile(path, serial, when, node, reason, size)


def _unquote(text: str) -> str:
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"":
        return text[1:-1].replace("''", "'")
    return text


def find_backups(backup_dir: Path, serial: int | None = None) -> list[BackupFile]:
    """Every backup in ``backup_dir`` (of one serial), newest first."""
    if not backup_dir.is_dir():
        return []
    found = [b for p in backup_dir.iterdir() if p.is_file() and not p.is_symlink()
             for b in [backup_file(p)] if b is not None]
    if serial is not None:
        found = [b for b in found if b.serial == serial]
    return sorted(found, key=lambda b: (b.time, b.path.name), reverse=True)


def newest_per_serial(backups: Sequence[BackupFile]) -> set[Path]:
    seen: set[str] = set()
    newest: set[Path] = set()
    for b in sorted(backups, key=lambda b: b.time, reverse=True):
        if b.key not in seen:
            seen.add(b.key)
            newest.add(b.path)
    return newest


# -- list ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ListResult:
    backup_dir: Path
    backups: tuple[BackupFile, ...]
    serial: int | None = None

    @property
    def newest(self) -> set[Path]:
        return newest_per_serial(self.backups)

    def failure(self) -> TkError | None:
        return None


def list_backups(backup_dir: Path, serial: int | None = None) -> ListResult:
    return ListResult(backup_dir, tuple(find_backups(backup_dir, serial)), serial)


# -- show ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ShowResult:
    backup: BackupFile
    text: str
    document: dict[str, Any]

    def failure(self) -> TkError | None:
        return None


def resolve(backup_dir: Path, name: str) -> Path:
    """A backup named by its file name (in ``backup_dir``), its name without ``.yaml``,
    or a path."""
    given = Path(name)
    for candidate in (backup_dir / name, backup_dir / f"{name}.yaml", given):
        if candidate.is_file():
            return candidate
    names = [b.path.name for b in find_backups(backup_dir)]
    from tkcli.device.names import did_you_mean

    guess = did_you_mean(name, names)
    raise UsageError(f"no backup {name!r} in {backup_dir}" + (f"; {guess}" if guess else ""),
                     hint="`tkcli backups list` shows them")


def show(backup_dir: Path, name: str) -> ShowResult:
    import yaml

    path = resolve(backup_dir, name)
    b = backup_file(path)
    if b is None:
        raise UsageError(f"{path}: not a backup file (named <serial>-<UTC time>.yaml)")
    text = read_text(path, limit=MAX_BYTES)  # a regular file of a backup's size, or exit 2
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise UsageError(f"{path}: cannot read this backup: {exc}") from None
    if not isinstance(doc, dict):
        raise UsageError(f"{path}: not a bus file")
    return ShowResult(b, text, doc)


# -- prune -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class PrunePlan:
    backup_dir: Path
    keep: int | None
    older_than_days: float | None
    include_newest: bool
    delete: tuple[BackupFile, ...]
    kept: tuple[BackupFile, ...]


@dataclass
class PruneResult:
    plan: PrunePlan
    deleted: list[BackupFile] = field(default_factory=list)
    errors: dict[str, str] = field(default_factory=dict)  # file -> why it is still there

    def failure(self) -> TkError | None:
        if not self.errors:
            return None
        text = "; ".join(f"{f}: {why}" for f, why in self.errors.items())
        return PartialFailure(f"could not delete {len(self.errors)} backup(s): {text}",
                              failed=sorted(self.errors))


def plan_prune(backup_dir: Path, *, keep: int | None = None,
               older_than_days: float | None = None, include_newest: bool = False,
               now: datetime.datetime | None = None) -> PrunePlan:
    """Which backups go: those no rule keeps (see the module docstring)."""
    if keep is None and older_than_days is None:
        raise UsageError("say which backups go: --keep N (the newest N of each serial stay) "
                         "and/or --older-than DAYS")
    if keep is not None and keep < 0:
        raise UsageError(f"--keep {keep}: give 0 or more")
    backups = find_backups(backup_dir)
    when = now or datetime.datetime.now(datetime.timezone.utc)
    newest = newest_per_serial(backups)
    rank: dict[Path, int] = {}
    count: dict[str, int] = {}
    for b in backups:  # newest first
        count[b.key] = count.get(b.key, 0) + 1
        rank[b.path] = count[b.key]
    delete: list[BackupFile] = []
    kept: list[BackupFile] = []
    for b in backups:
        keeps = []
        if keep is not None:
            keeps.append(rank[b.path] <= keep)
        if older_than_days is not None:
            keeps.append(when - b.time < datetime.timedelta(days=older_than_days))
        if b.path in newest and not include_newest:
            keeps.append(True)
        (kept if any(keeps) else delete).append(b)
    return PrunePlan(backup_dir, keep, older_than_days, include_newest, tuple(delete),
                     tuple(kept))


def run_prune(plan: PrunePlan) -> PruneResult:
    result = PruneResult(plan)
    for b in plan.delete:
        try:
            b.path.unlink()
        except FileNotFoundError:
            result.deleted.append(b)  # gone already: what was asked for holds
        except OSError as exc:
            result.errors[b.path.name] = exc.strerror or str(exc)
        else:
            result.deleted.append(b)
    return result
