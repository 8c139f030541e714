"""monitor: JointState samples (position, velocity, torque, temperature, mode, fault) in SI.

One sample reads every node at once (``Link.read_many``); samples are paced to an absolute
schedule (start + k / rate), so the rate does not drift with the cost of each read. A
sample that would start more than one period late is skipped and counted, not crowded in.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from tkcli.device.model import ActuatorModel, DeviceModel
from tkcli.errors import TkError
from tkcli.link import Link
from tkcli.ops.values import to_si

SAMPLE_PARAMS = ("position", "velocity", "torque", "winding_temp", "housing_temp",
                 "control_mode", "last_fault")
# the JointState field names of the firmware reference, plus the housing temperature
FIELDS = ("position", "velocity", "torque", "temperature", "housing_temperature", "mode",
          "fault_code")
UNITS = {"position": "rad", "velocity": "rad/s", "torque": "Nm", "temperature": "°C",
         "housing_temperature": "°C"}
CSV_HEADER = ("t_s", "seq", "node_id", "position_rad", "velocity_rad_s", "torque_nm",
              "temperature_c", "housing_temperature_c", "mode", "fault_code")


@dataclass
class JointState:
    node_id: int
    position: float | None = None
    velocity: float | None = None
    torque: float | None = None
    temperature: float | None = None  # winding, as in the firmware's JointState
    housing_temperature: float | None = None
    mode: int | None = None
    fault_code: int | None = None
    error: TkError | None = None

    def as_dict(self, model: DeviceModel) -> dict[str, Any]:
        d: dict[str, Any] = {"node_id": self.node_id}
        if self.error is not None and self.position is None and self.mode is None:
            d["error"] = self.error.as_dict()
            return d
        for f in FIELDS:
            d[f] = getattr(self, f)
        d["mode_name"] = None if self.mode is None else model.mode_names.get(self.mode,
                                                                             "unknown")
        d["fault_hex"] = None if self.fault_code is None else f"0x{self.fault_code:04X}"
        return d

    def csv_row(self, t: float, seq: int) -> list[str]:
        def c(v: Any) -> str:
            return "" if v is None else str(v)

        return [f"{t:.4f}", str(seq), str(self.node_id), *[c(getattr(self, f))
                                                          for f in FIELDS]]


@dataclass
class Sample:
    seq: int
    t: float  # s since the start of the monitor, when the sample was taken
    joints: list[JointState] = field(default_factory=list)
    skipped: int = 0  # schedule slots skipped before this sample (the bus was too slow)


def models_of(link: Link, nodes: Sequence[int]) -> dict[int, ActuatorModel | None]:
    """The actuator model of each node (for the SI scaling), from 0x1018:2."""
    ref = link.model.param("product_code")
    res = link.read_many(list(nodes), [ref])
    out: dict[int, ActuatorModel | None] = {}
    for n in nodes:
        v = res[n][0]
        out[n] = link.model.model_for(v) if isinstance(v, int) else None
    return out


def read_sample(link: Link, nodes: Sequence[int],
                models: dict[int, ActuatorModel | None]) -> list[JointState]:
    model = link.model
    params = [model.param(n) for n in SAMPLE_PARAMS]
    raw = link.read_many(list(nodes), params)
    out = []
    for n in nodes:
        js = JointState(n)
        am = models.get(n)
        for p, v in zip(params, raw[n]):
            if isinstance(v, TkError):
                js.error = js.error or v
                continue
            value = to_si(p, v, am)
            if p.name in ("position", "velocity", "torque"):
                # without a model the raw CiA 402 units cannot be called SI: leave them out
                if isinstance(value, float):
                    setattr(js, p.name, value)
            elif p.name == "winding_temp" and isinstance(value, (int, float)):
                js.temperature = round(float(value), 2)
            elif p.name == "housing_temp" and isinstance(value, (int, float)):
                js.housing_temperature = round(float(value), 2)
            elif p.name == "control_mode" and isinstance(value, int):
                js.mode = value
            elif p.name == "last_fault" and isinstance(value, int):
                js.fault_code = value
        out.append(js)
    return out


def samples(link: Link, nodes: Sequence[int], rate: float, duration: float | None,
            clock: Callable[[], float] = time.monotonic,
            sleep: Callable[[float], None] = time.sleep) -> Iterator[Sample]:
    """Samples at ``rate`` Hz for ``duration`` s (None: until the consumer stops)."""
    models = models_of(link, nodes)
    period = 1.0 / rate
    start = clock()
    k = 0
    seq = 0
    skipped = 0
    while True:
        due = start + k * period
        if duration is not None and due - start >= duration - 1e-9:
            return
        now = clock()
        if now < due:
            sleep(due - now)
        elif now - due >= period:
            # too late for this slot: move to the next slot in the future, on the schedule
            missed = int((now - due) / period)
            k += missed
            skipped += missed
            continue
        t = clock() - start
        joints = read_sample(link, nodes, models)
        yield Sample(seq, t, joints, skipped)
        skipped = 0
        seq += 1
        k += 1
