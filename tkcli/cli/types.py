"""click ParamTypes: every argument is parsed and checked once, before any frame is sent.

A bad value is click's usage error (exit 2, one line, the help of the command given).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import click

from tkcli.errors import TkError

if TYPE_CHECKING:  # click >= 8.2 makes ParamType generic; older click cannot subscript it
    _Int = click.ParamType[int]
    _Float = click.ParamType[float]
    _Nodes = click.ParamType["NodeList"]
    _Any = click.ParamType[Any]
    _Choice = click.Choice[Any]
else:
    _Int = _Float = _Nodes = _Any = click.ParamType
    _Choice = click.Choice


@dataclass(frozen=True)
class NodeList:
    """A parsed NODES argument: sorted IDs, or ``ids`` None for ``all``."""

    ids: tuple[int, ...] | None
    text: str

    @property
    def all(self) -> bool:
        return self.ids is None

    @property
    def many(self) -> bool:
        """More than one node may be touched: a change asks for confirmation."""
        return self.ids is None or len(self.ids) > 1

    def as_list(self) -> list[int] | None:
        return None if self.ids is None else list(self.ids)

    def describe(self) -> str:
        if self.ids is None:
            return "all nodes"
        return f"node {self.text}" if len(self.ids) == 1 else f"nodes {self.text}"


class NodeType(_Int):
    """NODE: a node ID, 1-127 (or a narrower range)."""

    name = "node"

    def __init__(self, low: int = 1, high: int = 127) -> None:
        self.low, self.high = low, high

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> int:
        if isinstance(value, int):
            text: str = str(value)
        else:
            text = str(value)
        from tkcli.device.nodes import parse_node

        try:
            return parse_node(text, low=self.low, high=self.high)
        except TkError as exc:
            self.fail(exc.message, param, ctx)


class NodesType(_Nodes):
    """NODES: ``3``, ``1-6``, ``1,3,5-7`` or ``all``."""

    name = "nodes"

    def __init__(self, allow_all: bool = True) -> None:
        self.allow_all = allow_all

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> NodeList:
        if isinstance(value, NodeList):
            return value
        from tkcli.device.nodes import parse_nodes

        try:
            ids = parse_nodes(str(value), allow_all=self.allow_all)
        except TkError as exc:
            self.fail(exc.message, param, ctx)
        return NodeList(None if ids is None else tuple(ids), str(value).strip())


class RateType(_Int):
    """A bitrate of the CiA 301 table: ``250000``, ``250k``, ``500k``, ``1M``, ..."""

    name = "rate"

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> int:
        from tkcli.device.model import parse_bitrate

        try:
            return parse_bitrate(str(value))
        except TkError as exc:
            self.fail(exc.message, param, ctx)


class Finite(_Float):
    """A finite number in [low, high]: click's FloatRange lets NaN through, this does not."""

    name = "number"

    def __init__(self, low: float | None = None, high: float | None = None, *,
                 unit: str = "", low_open: bool = False) -> None:
        self.low, self.high, self.unit, self.low_open = low, high, unit, low_open

    def _range(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        if self.low is not None and self.high is not None:
            lo = f"more than {self.low:g}" if self.low_open else f"{self.low:g}"
            return f"{lo} to {self.high:g}{unit}"
        if self.low is not None:
            return f"{'more than' if self.low_open else 'at least'} {self.low:g}{unit}"
        return f"at most {self.high:g}{unit}" if self.high is not None else "a finite number"

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> float:
        from tkcli.device import units

        if isinstance(value, float) and math.isfinite(value):
            v = value
        else:
            try:
                # a unit where it is unambiguous: 500ms or 0.5s for seconds, 50Hz
                v = units.quantity(value, self.unit) if isinstance(value, str) \
                    else float(value)
            except units.UnitError as exc:
                self.fail(f"{value!r}: {exc}; allowed: {self._range()}", param, ctx)
            except (TypeError, ValueError):
                self.fail(f"{value!r} is not a number; allowed: {self._range()}", param, ctx)
        if not math.isfinite(v):
            self.fail(f"{value} is not a finite number; allowed: {self._range()}", param, ctx)
        too_low = self.low is not None and (v <= self.low if self.low_open else v < self.low)
        too_high = self.high is not None and v > self.high
        if too_low or too_high:
            plain = not isinstance(value, str) or not units.split(value)[1]
            hint = units.range_hint(v, self.unit, self.low, self.high) if plain else ""
            self.fail(f"{value} is out of range; allowed: {self._range()}"
                      + (f"; {hint}" if hint else ""), param, ctx)
        return v


class AssignmentType(_Any):
    """PARAM=VALUE, checked against the device model (``kp=35``)."""

    name = "param=value"

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> Any:
        if isinstance(value, tuple):
            return value
        from tkcli.cli.runtime import runtime
        from tkcli.ops.params import parse_assignment

        try:
            return parse_assignment(runtime().model, str(value))
        except TkError as exc:
            self.fail(exc.message, param, ctx)


class Choice(_Choice):
    """click's Choice, with the choice a typo probably meant (``strt`` -> ``start``)."""

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> Any:
        try:
            return super().convert(value, param, ctx)
        except click.BadParameter:
            from tkcli.device.names import did_you_mean

            choices = [str(c) for c in self.choices]
            guess = did_you_mean(str(value), choices)
            self.fail(f"{value!r} is not one of {', '.join(map(repr, choices))}"
                      + (f"; {guess}" if guess else ""), param, ctx)


class Group(click.Group):
    """click's Group, with the command a typo probably meant (``scna`` -> ``scan``)."""

    def resolve_command(self, ctx: click.Context, args: list[str]) \
            -> tuple[str | None, click.Command | None, list[str]]:
        name = str(args[0]) if args else ""
        if name and not name.startswith("-") and not ctx.resilient_parsing \
                and self.get_command(ctx, name) is None:
            from tkcli.device.names import did_you_mean

            guess = did_you_mean(name, self.list_commands(ctx))
            if guess:
                ctx.fail(f"no such command {name!r}; {guess}")
        return super().resolve_command(ctx, args)


NODE = NodeType()
NODES = NodesType()
RATE = RateType()
ASSIGNMENT = AssignmentType()
SECONDS = Finite(0, 86400 * 365, unit="s", low_open=True)
