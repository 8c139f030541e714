"""Where backups go, and telling the user where they went."""

from __future__ import annotations

from pathlib import Path

import click

from tkcli.cli.runtime import Runtime, state_dir


def backup_dir() -> Path:
    return state_dir() / "backups"


def backup(rt: Runtime, link: object, node_id: int, reason: str) -> Path:
    """Write a backup of the node before a persistent change; say where it is on stderr."""
    from tkcli.link import Link
    from tkcli.ops.backup import write_backup

    assert isinstance(link, Link)
    path = write_backup(link, node_id, backup_dir(), reason)
    if not rt.json:
        click.echo(f"backup of node {node_id}: {path}", err=True)
    return path
