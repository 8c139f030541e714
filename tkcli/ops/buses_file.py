"""The buses file (DESIGN §4): ``$XDG_CONFIG_HOME/tkcli/buses.yaml`` names each bus.

```yaml
format: tkcli-buses
version: 1
buses:
  arm:  {interface: socketcan, channel: can0, bitrate: 1M}
  hand: {interface: pcan, channel: PCAN_USBBUS1, bitrate: 500k}
  test: {interface: sim}              # bus 'test' of the sim bench (sim init --bus test:...)
```

Validated whole before any bus is opened, like profiles and bus files (§7, §9): an unknown
key, a bus without ``interface``, a name given twice, an unknown interface or a bitrate
outside the CiA 301 table is a ProfileError (exit 2) naming the file, the line and the key.
A robot file (``tkcli-robot: 1``) in its place gives its ``buses:`` (or ``bus:``) the same
way.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tkcli import paths
from tkcli.buses import NamedBus
from tkcli.errors import TkError
from tkcli.ops.profiles import _Doc, _error, _header, _line, _read, _unknown

if TYPE_CHECKING:
    import yaml

    from tkcli.device.model import DeviceModel
    from tkcli.ops.robot import Robot

@dataclass(frozen=True)
class BusesFile:
    """The named buses of one file, and where its ``buses:`` (or ``bus:``) stands."""

    source: str
    line: int | None
    buses: dict[str, NamedBus]

    def get(self, name: str) -> NamedBus:
        """Bus ``name``; ProfileError (exit 2) naming the file, line and key otherwise."""
        if name in self.buses:
            return self.buses[name]
        from tkcli.device.names import did_you_mean

        guess = did_you_mean(name, list(self.buses))
        raise _error(self.source, self.line, f"buses.{name}",
                     f"unknown bus {name!r}; {guess + ' ' if guess else ''}the file's buses: "
                     f"{', '.join(self.buses)}")


FORMAT = "tkcli-buses"
FILE_NAME = "buses.yaml"
TOP_KEYS = ("format", "version", "buses")
BUS_KEYS = ("interface", "channel", "bitrate")


def default_path(environ: Mapping[str, str] | None = None) -> Path:
    return paths.config_dir(os.environ if environ is None else environ) / FILE_NAME


def load_default(model: DeviceModel, environ: Mapping[str, str] | None = None) \
        -> BusesFile | None:
    """The user's buses file; None when there is none."""
    path = default_path(environ)
    if not path.exists() and not path.is_symlink():
        return None
    return load(path, model)


def load(path: str | Path, model: DeviceModel) -> BusesFile:
    """Every bus of a buses file (or of a robot file), by name, validated whole."""
    text = _read(Path(path))
    if "tkcli-robot" in text.split("\n", 3)[0] or text.lstrip().startswith("tkcli-robot"):
        from tkcli.ops.robot import parse_robot

        return of_robot(parse_robot(text, str(path), model, base=Path(path).parent))
    return parse(text, str(path))


def of_robot(robot: Robot) -> BusesFile:
    """A robot file's buses as named buses (the robot's bitrate on each)."""
    from tkcli.buses import from_spec

    buses = {name: dataclasses.replace(from_spec(spec), source=robot.source)
             for name, spec in robot.buses.items()}
    lines = [b.line for b in buses.values() if b.line is not None]
    return BusesFile(robot.source, min(lines) if lines else None, buses)


def parse(text: str, source: str) -> BusesFile:
    doc = _Doc(text, source)
    top = _header(doc, FORMAT)
    for k, (kn, _) in top.items():
        if k not in TOP_KEYS:
            raise _unknown(doc, kn, str(k), TOP_KEYS)
    if "buses" not in top:
        raise _error(source, _line(doc.root), "buses",
                     "missing; list the buses as 'buses: {NAME: {interface: ..., "
                     "channel: ..., bitrate: ...}}'")
    node = top["buses"][1]
    out: dict[str, NamedBus] = {}
    for name, kn, vn in doc.mapping(node, "buses"):  # a name twice: "duplicate key"
        out[str(name)] = _bus(doc, str(name), kn, vn)
    if not out:
        raise _error(source, _line(node), "buses", "no bus listed")
    return BusesFile(source, _line(top["buses"][0]), out)


def _bus(doc: _Doc, name: str, knode: yaml.Node, node: yaml.Node) -> NamedBus:
    from tkcli.sim.state import BUS_NAME

    key = f"buses.{name}"
    if not BUS_NAME.match(name) or name == "all":
        raise _error(doc.source, _line(knode), key, "not a bus name: a letter, then letters, "
                     "digits, - or _ (at most 32); not 'all'")
    values: dict[str, tuple[yaml.Node, Any]] = {}
    for k, kn, vn in doc.mapping(node, key):
        if k not in BUS_KEYS:
            raise _unknown(doc, kn, f"{key}.{k}", BUS_KEYS)
        values[str(k)] = (vn, doc.scalar(vn, f"{key}.{k}"))
    if "interface" not in values or values["interface"][1] is None:
        raise _error(doc.source, _line(node), f"{key}.interface",
                     "missing; the python-can interface (socketcan, pcan, kvaser, ...) or "
                     "sim")
    interface = _interface(doc, *values["interface"], f"{key}.interface")
    channel = values.get("channel", (None, None))[1]
    bitrate = None
    if "bitrate" in values and values["bitrate"][1] is not None:
        bitrate = _bitrate(doc, *values["bitrate"], f"{key}.bitrate")
    return NamedBus(name, interface, None if channel is None else str(channel), bitrate,
                    source=doc.source, line=_line(knode))


def _interface(doc: _Doc, node: yaml.Node, value: Any, key: str) -> str:
    import can

    text = str(value).strip().lower()
    if text == "sim" or text in can.VALID_INTERFACES:
        return text
    from tkcli.device.names import did_you_mean

    guess = did_you_mean(text, sorted([*can.VALID_INTERFACES, "sim"]))
    raise _error(doc.source, _line(node), key,
                 f"unknown interface {value!r}; {guess + ' ' if guess else ''}allowed: sim or "
                 "a python-can interface (socketcan, pcan, kvaser, slcan, remote, ...)")


def _bitrate(doc: _Doc, node: yaml.Node, value: Any, key: str) -> int:
    from tkcli.device.model import parse_bitrate

    if isinstance(value, bool) or not isinstance(value, (int, str)):
        raise _error(doc.source, _line(node), key, f"expected a bitrate like 500k, found "
                     f"{value!r}")
    try:
        return parse_bitrate(str(value))
    except TkError as exc:
        raise _error(doc.source, _line(node), key, exc.message) from None
