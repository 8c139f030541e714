"""monitor: one JSON line per sample (schema tkcli.monitor/1), CSV rows, a live table."""

from __future__ import annotations

import csv
import sys
from typing import Any

from tkcli.device.model import DeviceModel
from tkcli.ops.monitor import JointState, MonitorPlan, MonitorResult, Sample
from tkcli.render.common import error_doc, head, mode_fields
from tkcli.render.faults import active_fault

CSV_HEADER = ("t_s", "seq", "node_id", "position_rad", "velocity_rad_s", "torque_nm",
              "winding_temp_c", "housing_temp_c", "control_mode", "control_mode_value",
              "faulted", "fault_code", "fault_hex")
TABLE_HEADER = ("node", "position rad", "velocity rad/s", "torque Nm", "winding °C",
                "housing °C", "mode", "fault")


def joint_doc(model: DeviceModel, js: JointState) -> dict[str, Any]:
    d: dict[str, Any] = {"node_id": js.node_id, "position_rad": js.position,
                         "velocity_rad_s": js.velocity, "torque_nm": js.torque,
                         "winding_temp_c": js.winding_temp, "housing_temp_c": js.housing_temp}
    d.update(mode_fields(model, js.control_mode))
    d["faulted"] = js.faulted
    d["fault"] = active_fault(model, js.faulted, js.fault_code)
    d["error"] = error_doc(js.error)
    return d


def sample_doc(plan: MonitorPlan, sample: Sample) -> dict[str, Any]:
    d = head("monitor", plan.bus, plan.simulated)
    d.update(t=round(sample.t, 4), seq=sample.seq, skipped=sample.skipped,
             nodes=[joint_doc(plan.model, js) for js in sample.joints])
    return d


def _c(v: object) -> str:
    return "" if v is None else str(v)


def csv_rows(plan: MonitorPlan, sample: Sample) -> list[list[str]]:
    model = plan.model
    rows = []
    for js in sample.joints:
        mode = mode_fields(model, js.control_mode)
        code = js.fault_code if js.faulted is not None else None
        rows.append([f"{sample.t:.4f}", str(sample.seq), str(js.node_id), _c(js.position),
                     _c(js.velocity), _c(js.torque), _c(js.winding_temp),
                     _c(js.housing_temp), _c(mode["control_mode"]),
                     _c(mode["control_mode_value"]),
                     "" if js.faulted is None else str(js.faulted).lower(), _c(code),
                     "" if code is None else f"0x{code:04X}"])
    return rows


def _fmt(v: float | None, spec: str) -> str:
    return "?" if v is None else format(v, spec)


def table_rows(model: DeviceModel, sample: Sample) -> list[list[str]]:
    rows = []
    for js in sample.joints:
        if not js.answered:
            rows.append([str(js.node_id), "no answer", "", "", "", "", "", ""])
            continue
        mode = mode_fields(model, js.control_mode)["control_mode"] or "?"
        fault = "?" if js.faulted is None else "none" if not js.faulted else \
            f"0x{js.fault_code:04X} {model.fault(js.fault_code).name}"
        rows.append([str(js.node_id), _fmt(js.position, "+.4f"), _fmt(js.velocity, "+.4f"),
                     _fmt(js.torque, "+.3f"), _fmt(js.winding_temp, ".1f"),
                     _fmt(js.housing_temp, ".1f"), mode, fault])
    return rows


class LiveTable:
    """The rich live display of a terminal (only there: never with --json or NO_COLOR)."""

    def __init__(self, model: DeviceModel, rate: float) -> None:
        from rich.console import Console
        from rich.live import Live

        self.model = model
        self._live = Live(console=Console(), refresh_per_second=min(rate, 10.0),
                          auto_refresh=True, transient=False)

    def __enter__(self) -> LiveTable:
        self._live.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._live.stop()

    def update(self, sample: Sample) -> None:
        from rich.table import Table

        t = Table(title=f"t = {sample.t:.2f} s, sample {sample.seq}", title_justify="left",
                  header_style="bold")
        for h in TABLE_HEADER:
            left = h in ("mode", "fault")
            t.add_column(h, justify="left" if left else "right", no_wrap=left)
        for row in table_rows(self.model, sample):
            t.add_row(*row)
        self._live.update(t)


class PlainRows:
    """A terminal with NO_COLOR: aligned text rows, one per node per sample; no colour,
    boxes or cursor movements."""

    # t, seq and the numbers right-aligned; mode padded; the fault last, as it comes
    WIDTHS = (8, 6, 4, 12, 14, 9, 10, 10)

    def __init__(self, plan: MonitorPlan, out: Any) -> None:
        self.plan = plan
        self.out = out

    def __enter__(self) -> PlainRows:
        self.out.line(self._row(["t s", "seq", *TABLE_HEADER]))
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def _row(self, cells: list[str]) -> str:
        n = len(self.WIDTHS)
        numbers = [c.rjust(w) for c, w in zip(cells[:n], self.WIDTHS)]
        return "  ".join([*numbers, cells[n].ljust(9), *cells[n + 1:]]).rstrip()

    def update(self, sample: Sample) -> None:
        for row in table_rows(self.plan.model, sample):
            self.out.line(self._row([f"{sample.t:.2f}", str(sample.seq), *row]))


class Lines:
    """Off a terminal or with --json: one compact JSON object per sample per line."""

    def __init__(self, plan: MonitorPlan) -> None:
        self.plan = plan
        self.count = 0

    def __enter__(self) -> Lines:
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def update(self, sample: Sample) -> None:
        from tkcli.render.output import dump_json

        dump_json(sample_doc(self.plan, sample), compact=True)
        self.count += 1


class Csv(Lines):
    """--csv: a header line, then one row per node per sample."""

    def __enter__(self) -> Csv:
        self._writer = csv.writer(sys.stdout, lineterminator="\n")
        self._writer.writerow(CSV_HEADER)
        return self

    def update(self, sample: Sample) -> None:
        self._writer.writerows(csv_rows(self.plan, sample))
        sys.stdout.flush()
        self.count += 1


def sink(plan: MonitorPlan, *, as_csv: bool, live: bool, out: Any, plain: bool = False) \
        -> Lines | Csv | LiveTable | PlainRows:
    """Where the samples go: CSV rows, a live table on a terminal (plain rows with
    NO_COLOR), or JSON lines."""
    if as_csv:
        return Csv(plan)
    if live or plain:
        from tkcli.render.common import bus_line

        out.line(bus_line(plan.bus, plan.simulated))
        return LiveTable(plan.model, plan.rate) if live else PlainRows(plan, out)
    return Lines(plan)


def summary(result: MonitorResult) -> str:
    how = "interrupted" if result.interrupted else "done"
    p = result.plan
    note = (f", {result.skipped_slots} slot(s) skipped (bus too slow for {p.rate:g} Hz)"
            if result.skipped_slots else "")
    return (f"monitor {how}: {result.samples} sample(s) of {len(p.targets)} node(s) in "
            f"{result.elapsed_s:.1f} s{note}")
