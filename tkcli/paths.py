"""Where tkcli keeps its files (XDG); callers pass the environment in."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path


def _base(environ: Mapping[str, str], var: str, *default: str) -> Path:
    value = environ.get(var)
    if value:
        return Path(value)
    home = environ.get("HOME") or os.path.expanduser("~")
    return Path(home, *default)


def state_dir(environ: Mapping[str, str]) -> Path:
    return _base(environ, "XDG_STATE_HOME", ".local", "state") / "tkcli"


def config_dir(environ: Mapping[str, str]) -> Path:
    return _base(environ, "XDG_CONFIG_HOME", ".config") / "tkcli"


def backup_dir(environ: Mapping[str, str]) -> Path:
    return state_dir(environ) / "backups"


def sim_state_file(environ: Mapping[str, str]) -> Path:
    return state_dir(environ) / "sim-state.json"


def tune_dir(environ: Mapping[str, str]) -> Path:
    """Where ``tune`` keeps the journal of a motion in progress (what to put back)."""
    return state_dir(environ) / "tune"
