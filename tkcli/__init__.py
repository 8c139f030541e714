"""tkcli: configuration and diagnostics for Tendonkindle TK actuators over CANopen.

``tkcli.connect`` and ``tkcli.Bus`` are :mod:`tkcli.api`'s, loaded on first use so that
``import tkcli`` (and ``tkcli --help``) loads no bus library.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    if name in ("connect", "Bus"):
        from tkcli import api

        return getattr(api, name)
    raise AttributeError(f"module 'tkcli' has no attribute {name!r}")
