"""The global ``-b``: a bitrate as ``RATE`` takes it, or ``auto`` (DESIGN §4)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import click

from tkcli.cli.types import RATE

if TYPE_CHECKING:  # click >= 8.2 makes ParamType generic (see tkcli.cli.types)
    _RateOrAuto = click.ParamType[int | str]
else:
    _RateOrAuto = click.ParamType

AUTO = "auto"


class RateOrAutoType(_RateOrAuto):
    """``250k``, ``500k``, ``1M`` ... or ``auto``: find the rate (listen-only first)."""

    name = "rate"

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> int | str:
        if isinstance(value, str) and value.strip().lower() == AUTO:
            return AUTO
        return RATE.convert(value, param, ctx)


RATE_OR_AUTO = RateOrAutoType()
