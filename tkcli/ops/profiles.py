"""The two YAML file formats of DESIGN §9: gain profiles and bus files.

Both are read with PyYAML's safe loader only, composed to a node tree first so that every
error names the file, the line and the key (``nodes.3.impedance.kp``). A file is validated
whole before anything is sent: callers load first, then open the bus.

Gain profile::

    format: tkcli-gains
    version: 1
    name: soft
    description: optional text
    impedance: {kp: 5.0, kd: 0.5}          # any subset of kp, kd, theta_ref, tau_sat

Bus file (``tkcli dump`` and the backups write it; ``tkcli apply`` reads it)::

    format: tkcli-bus
    version: 1
    comment: optional text
    nodes:
      3:
        serial: 1234567                    # optional pin: apply skips a node with another
        baud: 1M                           # 250k / 500k / 1M or the index 0-2
        mode: impedance                    # position / velocity / torque / impedance
        heartbeat: 1000                    # ms, 0 = off
        impedance: {kp: 20.0, kd: 1.5, theta_ref: 0.0, tau_sat: 40.0}

Every key of a node entry is optional: apply holds only what the file names.
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from tkcli.device.model import DeviceModel, format_bitrate
from tkcli.errors import ProfileError, UsageError

GAIN_FORMAT = "tkcli-gains"
BUS_FORMAT = "tkcli-bus"
VERSION = 1
GAIN_KEYS = ("kp", "kd", "theta_ref", "tau_sat")
NODE_KEYS = ("serial", "baud", "mode", "heartbeat", "impedance")
BUILTIN_PACKAGE = "tkcli.profiles"
MAX_BYTES = 4 * 1024 * 1024  # DESIGN §7: profiles and bus files are read up to 4 MiB


@dataclass
class GainProfile:
    """Named impedance values; ``values`` holds a subset of kp, kd, theta_ref, tau_sat."""

    name: str
    values: dict[str, float]
    description: str | None = None
    source: str = ""
    lines: dict[str, int] = field(default_factory=dict, compare=False, repr=False)

    def check_rated_torque(self, rated_torque_nm: float | None, *, node: int | None = None) \
            -> None:
        """tau_sat above the node's rated torque is a ProfileError naming the line."""
        check_tau_sat(self.values, rated_torque_nm, self.source, self.lines.get("tau_sat"),
                      "impedance.tau_sat", node)


@dataclass
class NodeSpec:
    """What a bus file holds for one node; None means "not named, leave as is"."""

    node_id: int
    serial: int | None = None
    baud: int | None = None
    mode: int | None = None
    heartbeat: int | None = None
    impedance: dict[str, float] = field(default_factory=dict)
    line: int | None = field(default=None, compare=False)
    lines: dict[str, int] = field(default_factory=dict, compare=False, repr=False)
    # where the values sit in their file: "nodes.3" in a bus file, "" in a gain profile
    key_prefix: str | None = field(default=None, compare=False, repr=False)

    def targets(self) -> dict[str, int | float]:
        """Parameter name (model names: control_mode, kp, ...) -> value to hold."""
        out: dict[str, int | float] = {}
        if self.baud is not None:
            out["baud"] = self.baud
        if self.mode is not None:
            out["control_mode"] = self.mode
        if self.heartbeat is not None:
            out["heartbeat"] = self.heartbeat
        out.update(self.impedance)
        return out

    def check_rated_torque(self, rated_torque_nm: float | None, source: str) -> None:
        prefix = f"nodes.{self.node_id}" if self.key_prefix is None else self.key_prefix
        check_tau_sat(self.impedance, rated_torque_nm, source, self.lines.get("tau_sat"),
                      _join(prefix, "impedance.tau_sat"), self.node_id)


@dataclass
class BusFile:
    source: str
    nodes: dict[int, NodeSpec]
    comment: str | None = None


def specs_for(source: BusFile | GainProfile, nodes: Sequence[int] | None) \
        -> dict[int, NodeSpec]:
    """What to hold per node, by node ID. ``nodes`` picks a subset of a bus file (each must
    be in it); a gain profile needs the nodes (the caller resolves ``all`` to the TK
    actuators found)."""
    if isinstance(source, GainProfile):
        if nodes is None:
            raise UsageError(f"{source.source} is a gain profile ({source.name}): name the "
                             "nodes with --nodes, e.g. --nodes 1-6 or --nodes all")
        specs = {}
        for n in sorted(nodes):
            spec = NodeSpec(n, impedance=dict(source.values), key_prefix="")
            spec.lines.update(source.lines)
            specs[n] = spec
        return specs
    if nodes is None:
        return dict(sorted(source.nodes.items()))
    missing = [n for n in nodes if n not in source.nodes]
    if missing:
        raise UsageError(f"node(s) {', '.join(map(str, missing))} are not in {source.source}; "
                         f"it lists {', '.join(map(str, sorted(source.nodes)))}")
    return {n: source.nodes[n] for n in sorted(nodes)}


def check_tau_sat(values: dict[str, float], rated_torque_nm: float | None, source: str,
                  line: int | None, key: str, node: int | None) -> None:
    tau = values.get("tau_sat")
    if tau is None or rated_torque_nm is None or tau <= rated_torque_nm:
        return
    raise _error(source, line, key,
                 f"tau_sat={_num(tau)} is above the rated torque of node "
                 f"{node if node is not None else '?'} ({_num(rated_torque_nm)} Nm); "
                 f"allowed: 0 to {_num(rated_torque_nm)} Nm", node=node)


# -- errors and YAML plumbing ----------------------------------------------------------------


def _num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else f"{v:.6g}"


def _error(source: str, line: int | None, key: str | None, message: str,
           node: int | None = None) -> ProfileError:
    where = source if line is None else f"{source}, line {line}"
    what = f"key {key!r}: " if key else ""
    return ProfileError(f"{where}: {what}{message}", node=node, file=source, line=line,
                        key=key)


def _line(node: yaml.Node) -> int:
    return int(node.start_mark.line) + 1


# libyaml's safe loader where PyYAML was built with it (same safety, ~10x faster);
# both keep the node marks that give the line numbers
_SAFE_LOADER: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _Doc:
    """A composed YAML document: scalars are built with the safe constructor on demand."""

    def __init__(self, text: str, source: str) -> None:
        self.source = source
        self._loader = _SAFE_LOADER(text)
        try:
            root = self._loader.get_single_node()
        except yaml.MarkedYAMLError as exc:
            mark = exc.problem_mark or exc.context_mark
            line = int(mark.line) + 1 if mark is not None else None
            problem = exc.problem or exc.context or "invalid YAML"
            raise _error(source, line, _key_near(text, line), f"not valid YAML: {problem}")\
                from None
        except yaml.YAMLError as exc:
            raise _error(source, None, None, f"not valid YAML: {exc}") from None
        finally:
            self._loader.dispose()
        if root is None:
            raise _error(source, None, None, "the file is empty")
        self.root: yaml.Node = root

    def scalar(self, node: yaml.Node, key: str) -> Any:
        if not isinstance(node, yaml.ScalarNode):
            raise _error(self.source, _line(node), key,
                         f"expected a single value, found a {_kind(node)}")
        try:
            return self._loader.construct_object(node, deep=True)
        except yaml.YAMLError as exc:
            first = str(exc).splitlines()[0] if str(exc) else "unreadable"
            raise _error(self.source, _line(node), key, f"unreadable value: {first}")\
                from None

    def mapping(self, node: yaml.Node, key: str | None) -> Iterator[tuple[Any, yaml.Node,
                                                                       yaml.Node]]:
        """(key value, key node, value node) of a mapping, rejecting duplicate keys."""
        if not isinstance(node, yaml.MappingNode):
            raise _error(self.source, _line(node), key,
                         f"expected a mapping (key: value lines), found a {_kind(node)}")
        seen: set[Any] = set()
        for knode, vnode in node.value:
            k = self.scalar(knode, key or "(top level)")
            if isinstance(k, (list, dict)):
                raise _error(self.source, _line(knode), key, "a key must be a plain value")
            if k in seen:
                raise _error(self.source, _line(knode), _join(key, k), "duplicate key")
            seen.add(k)
            yield k, knode, vnode


def _key_near(text: str, line: int | None) -> str | None:
    """For a syntax error, the nearest key at or above the line, so the user finds it."""
    if line is None:
        return None
    lines = text.splitlines()
    for i in range(min(line, len(lines)) - 1, -1, -1):
        m = re.match(r"^\s*-?\s*([A-Za-z0-9_]+)\s*:", lines[i])
        if m:
            return m.group(1)
    return None


def _kind(node: yaml.Node) -> str:
    if isinstance(node, yaml.MappingNode):
        return "mapping"
    if isinstance(node, yaml.SequenceNode):
        return "list"
    return "value"


def _join(prefix: str | None, key: Any) -> str:
    return f"{prefix}.{key}" if prefix else str(key)


def _header(doc: _Doc, expected: str) -> dict[Any, tuple[yaml.Node, yaml.Node]]:
    """Top-level entries, after checking ``format`` and ``version``."""
    top = {k: (kn, vn) for k, kn, vn in doc.mapping(doc.root, None)}
    if "format" not in top:
        raise _error(doc.source, _line(doc.root), "format",
                     f"missing; the first line of this file should be 'format: {expected}'")
    fmt = doc.scalar(top["format"][1], "format")
    if fmt != expected:
        other = {GAIN_FORMAT: "a gain profile", BUS_FORMAT: "a bus file"}.get(str(fmt))
        hint = f" (this is {other})" if other else ""
        raise _error(doc.source, _line(top["format"][1]), "format",
                     f"is {fmt!r}{hint}; expected {expected!r}")
    if "version" not in top:
        raise _error(doc.source, _line(doc.root), "version", f"missing; expected {VERSION}")
    ver = doc.scalar(top["version"][1], "version")
    if isinstance(ver, bool) or ver != VERSION:
        raise _error(doc.source, _line(top["version"][1]), "version",
                     f"{ver!r} is not supported; this tkcli reads version {VERSION}")
    return top


def _unknown(doc: _Doc, knode: yaml.Node, key: str, allowed: tuple[str, ...]) -> ProfileError:
    from tkcli.device.names import did_you_mean

    guess = did_you_mean(key.rsplit(".", 1)[-1], allowed)
    return _error(doc.source, _line(knode), key,
                  f"unknown key; {guess + ' ' if guess else ''}allowed: {', '.join(allowed)}")


def _text(doc: _Doc, vnode: yaml.Node, key: str) -> str:
    v = doc.scalar(vnode, key)
    if v is None:
        return ""
    if isinstance(v, (bool, list, dict)):
        raise _error(doc.source, _line(vnode), key, f"expected text, found {v!r}")
    return str(v)


def _gains(doc: _Doc, vnode: yaml.Node, prefix: str, model: DeviceModel,
           lines: dict[str, int]) -> dict[str, float]:
    values: dict[str, float] = {}
    for k, knode, node in doc.mapping(vnode, prefix):
        key = _join(prefix, k)
        if k not in GAIN_KEYS:
            raise _unknown(doc, knode, key, GAIN_KEYS)
        raw = doc.scalar(node, key)
        if isinstance(raw, bool) or not isinstance(raw, (int, float)):
            raise _error(doc.source, _line(node), key,
                         f"expected a number, found {raw!r}; "
                         f"allowed: {model.range_text(model.param(k))}")
        values[k] = float(_checked(doc, node, key, model, k, raw))
        lines[k] = _line(node)
    return values


def _checked(doc: _Doc, node: yaml.Node, key: str, model: DeviceModel, param: str,
             raw: Any) -> Any:
    try:
        return model.parse_value(model.param(param), raw)
    except UsageError as exc:
        raise _error(doc.source, _line(node), key, exc.message) from None


# -- gain profiles ---------------------------------------------------------------------------


def builtin_profiles() -> list[str]:
    """Names of the gain profiles shipped in the package (soft, default, stiff)."""
    base = resources.files(BUILTIN_PACKAGE)
    names = [p.name[:-5] for p in base.iterdir() if p.name.endswith(".yaml")]
    out = []
    for n in sorted(names):
        try:
            text = base.joinpath(f"{n}.yaml").read_text(encoding="utf-8")
        except OSError:
            continue
        if f"format: {GAIN_FORMAT}" in text:
            out.append(n)
    return out


def _read(path: Path) -> str:
    """A regular file of at most MAX_BYTES, as text (a FIFO or a device is refused)."""
    from tkcli.files import read_text

    try:
        return read_text(path, limit=MAX_BYTES)
    except UsageError as exc:
        why = exc.message
        if "not a regular file" in why:
            why += "; give a YAML file"
        elif "larger than" in why:
            why += "; a bus file or gain profile is far smaller"
        raise ProfileError(why, file=str(path), line=None, key=None) from None


def load_gain_profile(name_or_path: str, model: DeviceModel) -> GainProfile:
    """A built-in profile by name (``soft``), or a gain profile file; validated whole."""
    path = Path(name_or_path)
    looks_like_path = (path.suffix in (".yaml", ".yml") or "/" in name_or_path
                       or path.exists())
    if not looks_like_path:
        base = resources.files(BUILTIN_PACKAGE)
        res = base.joinpath(f"{name_or_path}.yaml")
        names = builtin_profiles()
        if name_or_path not in names:
            from tkcli.device.names import did_you_mean

            guess = did_you_mean(name_or_path, names)
            raise ProfileError(
                f"no gain profile named {name_or_path!r}; {guess + ' ' if guess else ''}"
                f"built-in: {', '.join(names)}, or give a file path", file=name_or_path,
                line=None, key=None)
        return parse_gain_profile(res.read_text(encoding="utf-8"),
                                  f"built-in profile {name_or_path}", model)
    return parse_gain_profile(_read(path), str(path), model)


def parse_gain_profile(text: str | _Doc, source: str, model: DeviceModel) -> GainProfile:
    doc = text if isinstance(text, _Doc) else _Doc(text, source)
    top = _header(doc, GAIN_FORMAT)
    allowed = ("format", "version", "name", "description", "impedance")
    name = ""
    description: str | None = None
    values: dict[str, float] = {}
    lines: dict[str, int] = {}
    for k, (knode, vnode) in top.items():
        if k not in allowed:
            raise _unknown(doc, knode, str(k), allowed)
        if k == "name":
            name = _text(doc, vnode, "name")
        elif k == "description":
            description = _text(doc, vnode, "description")
        elif k == "impedance":
            values = _gains(doc, vnode, "impedance", model, lines)
    if not name:
        raise _error(source, _line(doc.root), "name", "missing; a gain profile has a name")
    if "impedance" not in top:
        raise _error(source, _line(doc.root), "impedance",
                     f"missing; give at least one of {', '.join(GAIN_KEYS)}")
    if not values:
        raise _error(source, _line(top["impedance"][1]), "impedance",
                     f"empty; give at least one of {', '.join(GAIN_KEYS)}")
    return GainProfile(name, values, description, source, lines)


def gain_document(profile: GainProfile) -> dict[str, object]:
    doc: dict[str, object] = {"format": GAIN_FORMAT, "version": VERSION, "name": profile.name}
    if profile.description:
        doc["description"] = profile.description
    doc["impedance"] = {k: profile.values[k] for k in GAIN_KEYS if k in profile.values}
    return doc


# -- bus files -------------------------------------------------------------------------------


def load_bus_file(path: str | Path, model: DeviceModel) -> BusFile:
    p = Path(path)
    return parse_bus_file(_read(p), str(p), model)


def load_file(path: str | Path, model: DeviceModel) -> BusFile | GainProfile:
    """A bus file or a gain profile (or a built-in profile name), told apart by ``format``."""
    text = str(path)
    p = Path(path)
    if not p.exists() and "/" not in text:
        # a shipped example bus file by name (arm-6dof), else a built-in gain profile
        stem = text[:-5] if text.endswith(".yaml") else text
        res = resources.files(BUILTIN_PACKAGE).joinpath(f"{stem}.yaml")
        if stem not in builtin_profiles() and res.is_file():
            return parse_bus_file(res.read_text(encoding="utf-8"),
                                  f"built-in bus file {stem}", model)
        if p.suffix not in (".yaml", ".yml"):
            return load_gain_profile(text, model)
    content = _read(p)
    doc = _Doc(content, str(p))
    fmt = None
    if isinstance(doc.root, yaml.MappingNode):
        for knode, vnode in doc.root.value:
            if isinstance(knode, yaml.ScalarNode) and knode.value == "format" \
                    and isinstance(vnode, yaml.ScalarNode):
                fmt = vnode.value
    if fmt == GAIN_FORMAT:
        return parse_gain_profile(doc, str(p), model)
    return parse_bus_file(doc, str(p), model)


def parse_bus_file(text: str | _Doc, source: str, model: DeviceModel) -> BusFile:
    doc = text if isinstance(text, _Doc) else _Doc(text, source)
    top = _header(doc, BUS_FORMAT)
    allowed = ("format", "version", "comment", "nodes")
    comment: str | None = None
    nodes: dict[int, NodeSpec] = {}
    for k, (knode, vnode) in top.items():
        if k not in allowed:
            raise _unknown(doc, knode, str(k), allowed)
        if k == "comment":
            comment = _text(doc, vnode, "comment")
        elif k == "nodes":
            nodes = _nodes(doc, vnode, model)
    if "nodes" not in top:
        raise _error(source, _line(doc.root), "nodes", "missing; a bus file lists its nodes")
    if not nodes:
        raise _error(source, _line(top["nodes"][1]), "nodes", "no nodes listed")
    return BusFile(source, nodes, comment)


def _node_id(doc: _Doc, knode: yaml.Node, raw: Any) -> int:
    key = f"nodes.{raw}"
    if isinstance(raw, str) and raw.strip().isdigit():
        raw = int(raw.strip())
    if isinstance(raw, bool) or not isinstance(raw, int):
        raise _error(doc.source, _line(knode), key, "a node ID must be a number 1-127")
    if not 1 <= raw <= 127:
        raise _error(doc.source, _line(knode), key, f"node ID {raw} is out of range; allowed: "
                     "1 to 127")
    return raw


def _nodes(doc: _Doc, vnode: yaml.Node, model: DeviceModel) -> dict[int, NodeSpec]:
    out: dict[int, NodeSpec] = {}
    for raw, knode, node in doc.mapping(vnode, "nodes"):
        nid = _node_id(doc, knode, raw)
        if nid in out:
            raise _error(doc.source, _line(knode), f"nodes.{nid}", "node listed twice")
        spec = NodeSpec(nid, line=_line(knode))
        prefix = f"nodes.{nid}"
        if isinstance(node, yaml.ScalarNode) and doc.scalar(node, prefix) is None:
            out[nid] = spec  # "3:" with nothing under it: check presence and pin only
            continue
        for k, kn, vn in doc.mapping(node, prefix):
            key = _join(prefix, k)
            if k not in NODE_KEYS:
                raise _unknown(doc, kn, key, NODE_KEYS)
            if k == "impedance":
                spec.impedance = _gains(doc, vn, key, model, spec.lines)
                continue
            value = doc.scalar(vn, key)
            spec.lines[str(k)] = _line(vn)
            if k == "serial":
                spec.serial = _serial(doc, vn, key, value)
            elif k == "baud":
                spec.baud = _baud(doc, vn, key, value, model)
            elif k == "mode":
                spec.mode = _mode(doc, vn, key, value, model)
            elif k == "heartbeat":
                if isinstance(value, bool) or not isinstance(value, int):
                    raise _error(doc.source, _line(vn), key,
                                 f"expected a whole number of milliseconds, found {value!r}")
                spec.heartbeat = int(_checked(doc, vn, key, model, "heartbeat", value))
        out[nid] = spec
    return out


def _serial(doc: _Doc, vn: yaml.Node, key: str, value: Any) -> int:
    if isinstance(value, str):
        try:
            value = int(value.strip(), 0)
        except ValueError:
            pass
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 0xFFFFFFFF:
        raise _error(doc.source, _line(vn), key,
                     f"expected the serial number (0 to 4294967295), found {value!r}")
    return value


def _baud(doc: _Doc, vn: yaml.Node, key: str, value: Any, model: DeviceModel) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, str)):
        raise _error(doc.source, _line(vn), key, f"expected a bitrate like 1M, found {value!r}")
    try:
        return model.baud_index(value)
    except UsageError as exc:
        raise _error(doc.source, _line(vn), key, exc.message) from None


def _mode(doc: _Doc, vn: yaml.Node, key: str, value: Any, model: DeviceModel) -> int:
    names = ", ".join(model.modes)
    if isinstance(value, str) and value.strip().lower() in model.modes:
        return model.modes[value.strip().lower()]
    if isinstance(value, int) and not isinstance(value, bool) and value in model.mode_names:
        return value
    raise _error(doc.source, _line(vn), key, f"{value!r} is not a control mode; allowed: "
                 f"{names}")


def node_entry(spec: NodeSpec, model: DeviceModel) -> dict[str, object]:
    entry: dict[str, object] = {}
    if spec.serial is not None:
        entry["serial"] = spec.serial
    if spec.baud is not None:
        entry["baud"] = format_bitrate(model.baud_table.get(spec.baud))
    if spec.mode is not None:
        entry["mode"] = model.mode_names.get(spec.mode, spec.mode)
    if spec.heartbeat is not None:
        entry["heartbeat"] = spec.heartbeat
    if spec.impedance:
        entry["impedance"] = {k: spec.impedance[k] for k in GAIN_KEYS if k in spec.impedance}
    return entry


def bus_file_document(bus: BusFile, model: DeviceModel) -> dict[str, object]:
    doc: dict[str, object] = {"format": BUS_FORMAT, "version": VERSION}
    if bus.comment:
        doc["comment"] = bus.comment
    doc["nodes"] = {n: node_entry(bus.nodes[n], model) for n in sorted(bus.nodes)}
    return doc


def to_yaml(doc: dict[str, object]) -> str:
    """The text tkcli writes for either format (safe dumper, keys in document order)."""
    return yaml.safe_dump(doc, sort_keys=False, allow_unicode=True, default_flow_style=False)
