"""tkcli backups list | show | prune: the backups of DESIGN §7, by serial and date."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from conftest import Sim, backups, check_schema, load_backup

from tkcli import api


def _make(sim: Sim, home: Path) -> list[Path]:
    """Five real backups: three of node 3 (serial 24110079), two of node 4 (24110116)."""
    for kp in (30, 31, 32):
        assert sim("set", "3", f"kp={kp}", "--save").exit_code == 0
    for kp in (40, 41):
        assert sim("set", "4", f"kp={kp}", "--save").exit_code == 0
    found = backups(home)
    assert len(found) == 5
    return found


def _aged(path: Path, stamp: str) -> Path:
    """A copy of a backup as if taken at ``stamp`` (UTC, the file name's form)."""
    serial = path.name.split("-", 1)[0]
    old = path.with_name(f"{serial}-{stamp}Z.yaml")
    shutil.copy(path, old)
    return old


def invoke_json(sim: Sim, *args: str) -> dict[str, object]:
    r = sim("backups", *args, "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    doc = r.json
    assert isinstance(doc, dict)
    return doc


def test_list_by_serial_and_date(sim: Sim, isolated: Path) -> None:
    _make(sim, isolated)
    r = invoke_json(sim, "list")
    docs = r["backups"]
    assert len(docs) == 5
    assert [d["time"] for d in docs] == sorted((d["time"] for d in docs), reverse=True)
    newest = {d["serial"]: d["file"] for d in docs if d["newest"]}
    assert set(newest) == {24110079, 24110116}
    assert {d["reason"] for d in docs} == {"set"}
    assert {d["node_id"] for d in docs} == {3, 4}
    only = invoke_json(sim, "list", "--serial", "24110116")
    assert [d["serial"] for d in only["backups"]] == [24110116, 24110116]
    text = sim("backups", "list")
    assert text.exit_code == 0
    assert "5 backup(s) of 2 actuator(s)" in text.stdout
    assert text.stdout.count("newest") == 2
    assert "tkcli apply FILE --save" in text.stdout


def test_show_one(sim: Sim, isolated: Path) -> None:
    first = _make(sim, isolated)[0]
    doc = invoke_json(sim, "show", first.name)
    assert doc["file"] == first.name and doc["serial"] == int(first.name.split("-")[0])
    assert doc["content"] == json.loads(json.dumps(load_backup(first)))
    by_stem = sim("backups", "show", first.name[:-len(".yaml")])
    assert by_stem.exit_code == 0
    assert f"restore: tkcli apply {first}" in by_stem.stdout
    missing = sim("backups", "show", first.name[:-8] + "9Z.yam")
    assert missing.exit_code == 2 and "did you mean" in missing.stderr


def test_prune_keeps_the_newest_per_serial(sim: Sim, isolated: Path) -> None:
    found = _make(sim, isolated)
    newest = {p.name.split("-")[0]: max(q for q in found
                                        if q.name.startswith(p.name.split("-")[0]))
              for p in found}
    dry = invoke_json(sim, "prune", "--keep", "1", "--dry-run")
    assert dry["dry_run"] is True and len(dry["deleted"]) == 3
    assert len(backups(isolated)) == 5  # a dry run deletes nothing
    off_tty = sim("backups", "prune", "--keep", "1")
    assert off_tty.exit_code == 2 and off_tty.stderr.count("--yes") == 1
    assert len(backups(isolated)) == 5
    done = invoke_json(sim, "prune", "--keep", "1", "--yes")
    assert len(done["deleted"]) == 3
    assert sorted(backups(isolated)) == sorted(newest.values())
    # --keep 0 and --older-than 0 still leave the newest of each serial without --all
    assert len(invoke_json(sim, "prune", "--keep", "0", "--older-than", "0",
                           "--yes")["deleted"]) == 0
    assert sorted(backups(isolated)) == sorted(newest.values())
    gone = invoke_json(sim, "prune", "--keep", "0", "--all", "--yes")
    assert len(gone["deleted"]) == 2 and backups(isolated) == []


def test_prune_older_than_days(sim: Sim, isolated: Path) -> None:
    found = _make(sim, isolated)
    old = _aged(found[0], "20200101T000000.000000")
    older = _aged(found[-1], "20190101T000000")
    other = found[0].parent / "notes.txt"
    other.write_text("not a backup")
    r = invoke_json(sim, "prune", "--older-than", "30", "--yes")
    assert sorted(d["file"] for d in r["deleted"]) == sorted([old.name, older.name])
    assert not old.exists() and not older.exists()
    assert other.exists() and len(backups(isolated)) == 5
    # both rules: a file goes only when neither keeps it
    _aged(found[0], "20200101T000000.000000")
    r = invoke_json(sim, "prune", "--keep", "2", "--older-than", "1", "--yes")
    assert [d["file"] for d in r["deleted"]] == ["24110079-20200101T000000.000000Z.yaml"]


def test_prune_needs_a_rule(sim: Sim, isolated: Path) -> None:
    _make(sim, isolated)
    r = sim("backups", "prune", "--yes")
    assert r.exit_code == 2 and "--keep N" in r.stderr and "--older-than" in r.stderr
    assert len(backups(isolated)) == 5


def test_through_the_library(sim: Sim, isolated: Path) -> None:
    _make(sim, isolated)
    d = isolated / "state" / "tkcli" / "backups"
    listed = api.backups(backup_dir=d)
    assert len(listed.backups) == 5
    plan = api.prune_backups(keep=1, dry_run=True, backup_dir=d)
    assert len(plan.delete) == 3 and len(backups(isolated)) == 5
    result = api.prune_backups(keep=1, backup_dir=d)
    assert len(result.deleted) == 3 and len(backups(isolated)) == 2
