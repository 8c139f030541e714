"""The TK device model, loaded from the shipped EDS plus ``tk.json`` and model files.

Nothing else in tkcli types an index, a range or a fault text: they all come from here.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

from tkcli.device import codec
from tkcli.device.eds import EdsEntry, EdsObject, read_eds
from tkcli.errors import UsageError

Value = int | float | str | bytes


@dataclass(frozen=True)
class Param:
    """A named parameter of the TK actuator (DESIGN §3)."""

    name: str
    index: int
    subindex: int
    dtype: str
    access: str
    unit: str
    minimum: float | None
    maximum: float | None
    default: Value | None
    saved: bool
    help: str
    enum: str | None = None
    scale: str | None = None
    hex: bool = False

    @property
    def writable(self) -> bool:
        return self.access in ("rw", "wo", "rww", "rwr")

    @property
    def object(self) -> str:
        return format_object(self.index, self.subindex)

    def range_text(self, maximum: float | None = None) -> str:
        hi = self.maximum if maximum is None else maximum
        unit = f" {self.unit}" if self.unit else ""
        return f"{_num(self.minimum)} to {_num(hi)}{unit}"


@dataclass(frozen=True)
class Fault:
    code: int
    slug: str
    name: str
    cause: str
    recovery: str
    error_register: int
    known: bool = True
    # the CiA 301/402 emergency code of the cause (EMCY, 0x603F, 0x1003 low half; §3.2)
    emcy: int = 0xFF00
    emcy_name: str = "device specific"

    @property
    def hex(self) -> str:
        return f"0x{self.code:04X}"

    @property
    def emcy_hex(self) -> str:
        return f"0x{self.emcy:04X}"


@dataclass(frozen=True)
class ActuatorModel:
    name: str
    product_code: int
    rated_torque_nm: float
    data: dict[str, Any] = field(default_factory=dict, compare=False, hash=False)

    def position_to_si(self, counts: int) -> float:
        return counts * 2 * math.pi / float(self.data["position_counts_per_rev"])

    def position_from_si(self, rad: float) -> int:
        return round(rad * float(self.data["position_counts_per_rev"]) / (2 * math.pi))

    def velocity_to_si(self, counts: int) -> float:
        return counts * 2 * math.pi / float(self.data["velocity_counts_per_rev_per_s"])

    def velocity_from_si(self, rad_s: float) -> int:
        return round(rad_s * float(self.data["velocity_counts_per_rev_per_s"]) / (2 * math.pi))

    def torque_to_si(self, per_mille: int) -> float:
        return per_mille * self.rated_torque_nm / 1000.0

    def torque_from_si(self, nm: float) -> int:
        return round(nm * 1000.0 / self.rated_torque_nm)


def format_object(index: int, subindex: int = 0) -> str:
    return f"0x{index:04X}" if subindex == 0 else f"0x{index:04X}:{subindex}"


def _num(v: float | None) -> str:
    if v is None:
        return "?"
    if float(v).is_integer():
        return str(int(v))
    return f"{v:.6g}"


def _float_or_none(text: str | None) -> float | None:
    if text is None or text.strip() == "":
        return None
    t = text.strip()
    try:
        return float(int(t, 0))
    except ValueError:
        return float(t)


def _default_value(entry: EdsEntry) -> Value | None:
    if entry.default is None:
        return None
    if entry.dtype == "str":
        return entry.default
    if codec.is_float(entry.dtype):
        return float(entry.default)
    try:
        return int(entry.default, 0)
    except ValueError:
        return None


@dataclass(frozen=True)
class ObjectRef:
    """A resolved object: index, sub-index, type, and the named parameter if there is one."""

    index: int
    subindex: int
    dtype: str
    name: str
    access: str
    param: Param | None

    @property
    def text(self) -> str:
        return format_object(self.index, self.subindex)


class DeviceModel:
    """Everything tkcli knows about the TK actuator, from the shipped data files."""

    def __init__(
        self,
        eds_text: str,
        eds_path: str,
        data: dict[str, Any],
        models: list[dict[str, Any]],
    ) -> None:
        self.eds_path = eds_path
        self.objects: dict[int, EdsObject] = read_eds(eds_text)
        self.vendor_id = int(data["vendor_id"], 0)
        self.vendor_name: str = data["vendor_name"]
        self.modes: dict[str, int] = dict(data["modes"])
        self.mode_names: dict[int, str] = {v: k for k, v in self.modes.items()}
        self.baud_table: dict[int, int] = {int(k): v for k, v in data["baud"].items()}
        self.limits: dict[str, float] = dict(data["limits"])
        self.emcy_unknown = int(data["emcy_unknown"], 0)
        self.faults: dict[int, Fault] = {}
        for code_text, f in data["faults"].items():
            code = int(code_text, 0)
            self.faults[code] = Fault(code, f["slug"], f["name"], f["cause"], f["recovery"],
                                      int(f["error_register"]), emcy=int(f["emcy"], 0),
                                      emcy_name=f["emcy_name"])
        # the standard code back to its TK fault (the two sets of codes are disjoint)
        self.fault_of_emcy: dict[int, Fault] = {f.emcy: f for f in self.faults.values()}
        self.params: dict[str, Param] = {}
        for name, p in data["params"].items():
            index, sub = parse_object_text(p["object"])
            entry = self.entry(index, sub)
            self.params[name] = Param(
                name=name, index=index, subindex=sub, dtype=entry.dtype, access=entry.access,
                unit=p.get("unit", ""), minimum=_float_or_none(entry.low),
                maximum=_float_or_none(entry.high), default=_default_value(entry),
                saved=bool(p.get("saved")), help=p.get("help", ""), enum=p.get("enum"),
                scale=p.get("scale"), hex=bool(p.get("hex")),
            )
        self.models: dict[int, ActuatorModel] = {}
        for m in models:
            model = ActuatorModel(m["name"], int(m["product_code"], 0),
                                  float(m["rated_torque_nm"]), m)
            self.models[model.product_code] = model

    # -- lookups ---------------------------------------------------------------------------

    def entry(self, index: int, subindex: int = 0) -> EdsEntry:
        obj = self.objects[index]
        return obj.subs[subindex]

    def param(self, name: str) -> Param:
        key = name.strip().lower().replace("-", "_")
        try:
            return self.params[key]
        except KeyError:
            from tkcli.device.names import unknown

            raise UsageError(unknown("parameter", name, sorted(self.params))) from None

    def param_at(self, index: int, subindex: int = 0) -> Param | None:
        """The named parameter at an object, if tkcli names it."""
        return next((p for p in self.params.values()
                     if p.index == index and p.subindex == subindex), None)

    def object_at(self, index: int, subindex: int = 0) -> ObjectRef | None:
        """The TK EDS entry at an object (its type and access), or None when the EDS has
        no such object."""
        obj = self.objects.get(index)
        if obj is None or subindex not in obj.subs:
            return None
        entry = obj.subs[subindex]
        return ObjectRef(index, subindex, entry.dtype, entry.name, entry.access,
                         self.param_at(index, subindex))

    def writable_params(self) -> list[Param]:
        return [p for p in self.params.values() if p.writable]

    def fault(self, code: int) -> Fault:
        if code in self.faults:
            return self.faults[code]
        return Fault(code, "unknown", "Unknown fault", "not in the TK fault table",
                     "see the actuator's documentation for this code", 0, known=False,
                     emcy=self.emcy_unknown)

    def fault_of_code(self, code: int) -> Fault:
        """The TK fault an error code names in either form (DESIGN §3.2): a TK code itself
        (0x2040; 0x603F of firmware in the TK form), or a standard CiA 301/402 code of the
        table (0x603F, the low half of 0x1003) mapped back; else the unknown ``code``."""
        return self.faults.get(code) or self.fault_of_emcy.get(code) or self.fault(code)

    def fault_by_name(self, text: str) -> Fault:
        """A fault by slug, name or code; a code is a TK fault code 0x0001-0xFFFF (a U16:
        0x2040 cannot hold more, and 0 means no fault)."""
        t = text.strip().lower()
        for f in self.faults.values():
            if t in (f.slug, f.name.lower(), f.hex.lower()):
                return f
        names = ", ".join(f.slug for f in self.faults.values())
        try:
            code = int(t, 0)
        except ValueError:
            from tkcli.device.names import unknown

            slugs = [f.slug for f in self.faults.values()]
            raise UsageError(unknown("fault", text, slugs,
                                     listing=", ".join(slugs) + ", or a code like 0x1000"))\
                from None
        if not 0 < code <= 0xFFFF:
            raise UsageError(f"fault code {text} is out of range; allowed: 0x0001 to 0xFFFF "
                             f"(0 means no fault), or one of {names}")
        return self.fault(code)

    def model_for(self, product_code: int | None) -> ActuatorModel | None:
        if product_code is None:
            return None
        return self.models.get(product_code)

    def baud_index(self, text: str | int) -> int:
        """``250k``/``500k``/``1M``, a bitrate in bit/s, or an index 0-2."""
        t = str(text).strip()
        if t.isdigit() and int(t) in self.baud_table:
            return int(t)
        try:
            rate = parse_bitrate(t)
        except UsageError:
            rate = -1
        for idx, r in self.baud_table.items():
            if r == rate:
                return idx
        allowed = ", ".join(f"{format_bitrate(r)} ({i})" for i, r in self.baud_table.items())
        if rate in CIA_BITRATES:
            raise UsageError(f"unsupported bitrate {text!r}: a CiA 301 rate, but "
                             f"{TK_RATES_NOTE}; allowed: {allowed}")
        raise UsageError(f"unsupported bitrate {text!r}; allowed: {allowed}")

    # -- validation ------------------------------------------------------------------------

    def parse_value(self, param: Param, text: str | float | int,
                    maximum: float | None = None) -> Value:
        """Validate a user value against §3; raises UsageError naming the allowed range.

        A number may carry its unit (``90deg``, ``500ms``, ``35Nm/rad``: see
        :mod:`tkcli.device.units`); modes go by name, bitrates as ``500k``."""
        from tkcli.device import units

        if param.enum == "modes" and isinstance(text, str):
            return self.parse_mode(text, param.name)
        if param.name == "baud" and isinstance(text, str):
            return self.baud_index(text)
        hi = param.maximum if maximum is None else maximum
        allowed = f"allowed: {self.range_text(param, hi)}"
        if codec.is_float(param.dtype):
            try:
                value = units.quantity(text, param.unit) if isinstance(text, str) \
                    else float(text)
            except units.UnitError as exc:
                raise UsageError(f"{param.name}={text!r}: {exc}; {allowed}") from None
            except (TypeError, ValueError):
                raise UsageError(f"{param.name}={text!r} is not a number; {allowed}") \
                    from None
            if not math.isfinite(value):
                raise UsageError(f"{param.name}={text} is not a finite number; {allowed}")
            self._check_range(param, value, hi, plain=_plain(text))
            return value
        if codec.is_int(param.dtype):
            ivalue = self._integer(param, text, allowed)
            lo, top = codec.INT_BOUNDS[param.dtype]
            if not lo <= ivalue <= top:
                raise UsageError(f"{param.name}={text} does not fit {param.dtype}")
            self._check_range(param, float(ivalue), hi, plain=_plain(text))
            return ivalue
        return str(text)

    def _integer(self, param: Param, text: str | float | int, allowed: str) -> int:
        """An integer object's value: decimal, 0x hex, or a number with its unit
        (``heartbeat=0.5s`` is 500 ms)."""
        from tkcli.device import units

        if isinstance(text, int):
            return text
        t = str(text).strip()
        try:
            return int(t, 0)
        except ValueError:
            pass
        try:
            value = units.quantity(t, param.unit)
        except units.UnitError as exc:
            raise UsageError(f"{param.name}={text!r}: {exc}; {allowed}") from None
        except ValueError:
            raise UsageError(f"{param.name}={text!r} is not an integer; {allowed}") from None
        if not math.isfinite(value) or abs(value - round(value)) > 1e-9 * max(1.0, abs(value)):
            unit = f" of {param.unit}" if param.unit else ""
            raise UsageError(f"{param.name}={text} is not a whole number{unit}; {allowed}")
        return round(value)

    def parse_mode(self, text: str, name: str | None = None) -> int:
        """A control mode by name (``impedance``) or value (``32``); ``name`` is the
        parameter the user gave it to, for the message."""
        t = text.strip().lower()
        if t in self.modes:
            return self.modes[t]
        given = f"{name}={text!r}" if name else repr(text)
        allowed = ", ".join(f"{k} ({v})" for k, v in self.modes.items())
        try:
            value = int(t, 0)
        except ValueError:
            from tkcli.device.names import did_you_mean

            guess = did_you_mean(t, self.modes)
            raise UsageError(f"{given} is not a control mode; "
                             f"{guess + ' ' if guess else ''}allowed: {allowed}") from None
        if value not in self.mode_names:
            raise UsageError(f"{given} is not a control mode; allowed: {allowed}")
        return value

    def range_text(self, param: Param, maximum: float | None = None) -> str:
        """``-3.14159 to 3.14159 rad (-180° to 180°)``: the range, angles in degrees too."""
        from tkcli.device import units

        hi = param.maximum if maximum is None else maximum
        return param.range_text(hi) + units.range_text(param.unit, param.minimum, hi)

    def _check_range(self, param: Param, value: float, hi: float | None, *,
                     plain: bool = False) -> None:
        from tkcli.device import units

        lo = param.minimum
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            hint = units.range_hint(value, param.unit, lo, hi) if plain else ""
            raise UsageError(f"{param.name}={_num(value)} is out of range; "
                             f"allowed: {self.range_text(param, hi)}"
                             + (f"; {hint}" if hint else ""))

    def display(self, param: Param, value: Value) -> str:
        """A value as a user reads it: modes by name, faults and codes in hex."""
        if param.enum == "modes" and isinstance(value, int):
            return self.mode_names.get(value, f"unknown ({value})")
        if param.name == "firmware_version" and isinstance(value, int):
            return format_firmware(value)
        if param.name == "baud" and isinstance(value, int):
            rate = self.baud_table.get(value)
            return f"{value} ({format_bitrate(rate)})" if rate else f"{value} (invalid)"
        if param.enum == "faults" and isinstance(value, int):
            if value == 0:
                return "none"
            f = self.fault_of_code(value)
            if f.known and f.code != value:
                return f"0x{value:04X} {f.emcy_name} (TK {f.hex} {f.name})"
            return f"0x{value:04X} {f.name}"
        if param.hex and isinstance(value, int):
            return f"0x{value:0{2 * (codec.size_of(param.dtype) or 4)}X}"
        return str(value)


def _plain(text: object) -> bool:
    """A number given without a unit (the unit hint of a range error is for those)."""
    from tkcli.device import units

    return not isinstance(text, str) or not units.split(text)[1]


def parse_object_text(text: str) -> tuple[int, int]:
    t = text.strip().lower()
    if "sub" in t and ":" not in t:
        head, _, tail = t.partition("sub")
        index, sub = int(head, 16), int(tail, 16)
    else:
        head, _, tail = t.partition(":")
        index = int(head, 16) if not head.startswith("0x") else int(head, 0)
        sub = int(tail, 0) if tail else 0
    if not (0 <= index <= 0xFFFF and 0 <= sub <= 0xFF):
        raise ValueError(text)
    return index, sub


def format_firmware(value: int) -> str:
    return f"{(value >> 16) & 0xFF}.{(value >> 8) & 0xFF}.{value & 0xFF}"


def format_bitrate(rate: int | None) -> str:
    if rate is None:
        return "?"
    if rate % 1_000_000 == 0:
        return f"{rate // 1_000_000}M"
    if rate % 1000 == 0:
        return f"{rate // 1000}k"
    return str(rate)


# CiA 301 (CiA 102) bit timing table: the only bitrates a CANopen bus runs at (DESIGN §4)
CIA_BITRATES = (10_000, 20_000, 50_000, 125_000, 250_000, 500_000, 800_000, 1_000_000)
TK_RATES_NOTE = "the TK actuators support 250k, 500k and 1M"


def cia_rates_text() -> str:
    return ", ".join(format_bitrate(r) for r in CIA_BITRATES)


def parse_bitrate(text: str) -> int:
    """``250000``, ``250k``, ``500k``, ``1M``, ``1m``: a rate of the CiA 301 table only."""
    t = text.strip().lower().replace("bit/s", "").replace("bps", "")
    mult = 1
    if t.endswith("k"):
        mult, t = 1000, t[:-1]
    elif t.endswith("m"):
        mult, t = 1_000_000, t[:-1]
    allowed = f"allowed (CiA 301): {cia_rates_text()}; {TK_RATES_NOTE}"
    try:
        value = float(t) * mult
    except ValueError:
        raise UsageError(f"invalid bitrate {text!r}; {allowed}") from None
    if not value.is_integer() or int(value) not in CIA_BITRATES:
        raise UsageError(f"invalid bitrate {text!r}; {allowed}")
    return int(value)


@lru_cache(maxsize=4)
def load_model(extra_model_dir: str | None = None) -> DeviceModel:
    """The device model from package data, plus user model files from ``extra_model_dir``."""
    base = resources.files("tkcli.data")
    data = json.loads(base.joinpath("tk.json").read_text(encoding="utf-8"))
    eds_res = base.joinpath(data["eds"])
    eds_text = eds_res.read_text(encoding="utf-8")
    models = [json.loads(p.read_text(encoding="utf-8"))
              for p in sorted(base.joinpath("models").iterdir(), key=lambda p: p.name)
              if p.name.endswith(".json")]
    if extra_model_dir:
        d = Path(extra_model_dir)
        if d.is_dir():
            from tkcli.files import read_text

            for p in sorted(d.glob("*.json")):
                try:
                    m = json.loads(read_text(p))
                    if not isinstance(m, dict) or m.get("format") != "tkcli-model":
                        raise ValueError("format is not tkcli-model")
                    int(m["product_code"], 0)
                    float(m["rated_torque_nm"])
                except (ValueError, KeyError, TypeError) as exc:
                    raise UsageError(f"{p}: not a valid model file: {exc}") from None
                models.append(m)
    return DeviceModel(eds_text, str(eds_res), data, models)


SERVED_SIM_CHANNEL = "tkcli-serve-"  # prefix of the channels `tkcli sim serve` offers


def sim_channel(name: str, bitrate: int) -> str:
    """The in-process channel of a simulated bus at one bitrate.

    python-can's virtual bus ignores bitrates, so each bitrate is its own channel: a node
    whose active bitrate differs from the tool's is on another channel and stays silent.
    """
    return f"{name}@{bitrate}"
