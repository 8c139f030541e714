"""tune: the document (``tkcli.tune/1``), the human table and chart, the CSV, the question."""

from __future__ import annotations

import csv
import io
from typing import Any

from tkcli.device import cia402
from tkcli.device.model import DeviceModel
from tkcli.ops.step_response import Metrics, Prediction
from tkcli.ops.tune import TunePlan, TuneResult, TuneRun
from tkcli.render.common import bus_line, error_doc, fault_or_none, head, mode_fields
from tkcli.render.output import Out

CSV_HEADER = ("gain_set", "phase", "t_s", "theta_ref_rad", "position_rad", "velocity_rad_s",
              "torque_nm")


def _r(v: float | None, digits: int = 6) -> float | None:
    return None if v is None else round(v, digits)


def prediction_doc(p: Prediction) -> dict[str, Any]:
    return {"omega_n_rad_s": _r(p.omega_n, 4), "zeta": _r(p.zeta, 4),
            "rise_time_s": _r(p.rise_time_s), "overshoot": _r(p.overshoot, 5),
            "peak_time_s": _r(p.peak_time_s), "settling_time_s": _r(p.settling_time_s),
            "peak_torque_nm": _r(p.peak_torque_nm, 4), "approximate": p.approximate,
            "reasons": list(p.reasons)}


def metrics_doc(m: Metrics | None) -> dict[str, Any] | None:
    if m is None:
        return None
    return {"rise_time_s": _r(m.rise_time_s), "overshoot": _r(m.overshoot, 5),
            "peak_time_s": _r(m.peak_time_s), "settling_time_s": _r(m.settling_time_s),
            "final_rad": _r(m.final_rad), "steady_state_error_rad": _r(m.steady_state_error_rad),
            "peak_torque_nm": _r(m.peak_torque_nm, 4), "tau_sat_hit": m.tau_sat_hit,
            "omega_n_rad_s": _r(m.omega_n, 4), "zeta": _r(m.zeta, 4)}


def run_doc(result: TuneResult, run: TuneRun) -> dict[str, Any]:
    model = result.plan.model
    g = run.gains
    s = run.sampling
    return {
        "gain_set": {"name": g.name, "kp": g.kp, "kd": g.kd, "tau_sat": g.tau_sat},
        "ended": run.ended, "start_rad": _r(run.start), "target_rad": _r(run.target),
        "metrics": metrics_doc(run.metrics), "predicted": prediction_doc(run.prediction),
        "sampling": None if s is None else {
            "via": "sync" if result.plan.sync is not None else "sdo",
            "samples": s.samples, "rate_hz": round(s.rate_hz, 2),
            "interval_p50_s": _r(s.interval_p50_s), "interval_p99_s": _r(s.interval_p99_s),
            "interval_max_s": _r(s.interval_max_s), "late_cycles": s.late_cycles},
        "holding_torque_nm": round(run.holding_torque, 4),
        "enabled": run.enabled, "quick_stop": run.stopped, "disabled": run.disabled,
        "drive_state": run.drive_state,
        "drive_state_name": cia402.NAMES[run.drive_state] if run.drive_state else None,
        "fault": fault_or_none(model, run.fault_code),
        "error": error_doc(run.error),
    }


def document(result: TuneResult) -> dict[str, Any]:
    plan = result.plan
    b = plan.before
    d = head("tune", plan.bus, plan.simulated)
    d.update(node_id=plan.node_id, serial=plan.ident.serial, model=plan.ident.model_name,
             step_rad=plan.step, max_step_rad=plan.max_step, duration_s=plan.duration,
             rate_hz=plan.rate, keep=plan.keep,
             before={"position_rad": round(b.position, 6), "theta_ref_rad": b.theta_ref,
                     "kp": b.kp, "kd": b.kd, "tau_sat": b.tau_sat,
                     **mode_fields(plan.model, b.control_mode), "nmt_state": b.nmt_state},
             runs=[run_doc(result, r) for r in result.runs],
             restored=[{"param": x.param.name, "value": x.value,
                        "read_back": x.read_back, "ok": x.ok, "error": error_doc(x.error)}
                       for x in result.restores],
             nmt_sent=result.nmt_sent, interrupted=result.interrupted,
             error=error_doc(result.error))
    return d


# -- human -----------------------------------------------------------------------------------


def _ms(v: float | None) -> str:
    return "-" if v is None else f"{v * 1000:.1f} ms"


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{v * 100:.1f} %"


def _num(v: float | None, unit: str, spec: str = ".3g") -> str:
    return "-" if v is None else f"{format(v, spec)} {unit}"


def metric_rows(runs: list[TuneRun]) -> list[list[str]]:
    """One row per metric; per gain set a measured and a predicted column."""
    def pair(m: Metrics | None, p: Prediction, key: str) -> list[str]:
        mv: Any = None if m is None else getattr(m, key)
        pv: Any = getattr(p, key, None)
        fmt = {"rise_time_s": _ms, "settling_time_s": _ms, "peak_time_s": _ms,
               "overshoot": _pct}.get(key)
        if fmt is not None:
            return [fmt(mv), fmt(pv)]
        if key == "peak_torque_nm":
            return [_num(mv, "Nm"), _num(pv, "Nm")]
        if key == "omega_n":
            return [_num(mv, "rad/s"), _num(pv, "rad/s")]
        if key == "zeta":
            return ["-" if mv is None else f"{mv:.3f}", f"{pv:.3f}"]
        return ["-" if mv is None else str(mv), "-" if pv is None else str(pv)]

    names = [("rise time 10-90%", "rise_time_s"), ("overshoot", "overshoot"),
             ("peak time", "peak_time_s"), ("settling time 2%", "settling_time_s"),
             ("peak torque", "peak_torque_nm"), ("natural frequency ωn", "omega_n"),
             ("damping ratio ζ", "zeta")]
    rows = []
    for label, key in names:
        row = [label]
        for r in runs:
            row += pair(r.metrics, r.prediction, key)
        rows.append(row)
    sse = ["steady-state error"]
    hit = ["τ_sat reached"]
    for r in runs:
        m = r.metrics
        sse += [_num(None if m is None else m.steady_state_error_rad, "rad", "+.4f"), "0 rad"]
        hit += ["-" if m is None else ("yes" if m.tau_sat_hit else "no"),
                "yes" if r.prediction.peak_torque_nm > r.gains.tau_sat else "no"]
    return [*rows, sse, hit]


COMPARE_HEADERS = ("gain set", "kp", "kd", "rise 10-90%", "overshoot", "settling 2%",
                   "steady-state error", "peak torque", "τ_sat", "ωn rad/s", "ζ")


def compare_row(r: TuneRun) -> list[str]:
    """One gain set: each metric measured, the prediction in parentheses."""
    m, p = r.metrics, r.prediction

    def both(mv: str, pv: str) -> str:
        return f"{mv} ({pv})"

    def f3(v: float | None) -> str:
        return "-" if v is None else f"{v:.3g}"

    return [r.gains.name, f"{r.gains.kp:g}", f"{r.gains.kd:g}",
            both(_ms(m.rise_time_s if m else None), _ms(p.rise_time_s)),
            both(_pct(m.overshoot if m else None), _pct(p.overshoot)),
            both(_ms(m.settling_time_s if m else None), _ms(p.settling_time_s)),
            _num(None if m is None else m.steady_state_error_rad, "rad", "+.4f"),
            both(_num(m.peak_torque_nm if m else None, "Nm"), _num(p.peak_torque_nm, "Nm")),
            ("reached" if m and m.tau_sat_hit else "no") + f" ({r.gains.tau_sat:g} Nm)",
            both(f3(m.omega_n if m else None), f3(p.omega_n)),
            both(f3(m.zeta if m else None), f3(p.zeta))]


def headers(runs: list[TuneRun]) -> list[str]:
    out = ["metric"]
    for r in runs:
        tag = f" ({r.gains.name})" if len(runs) > 1 else ""
        out += [f"measured{tag}", f"predicted{tag}"]
    return out


def _ended_text(run: TuneRun) -> str:
    if run.ended == "completed":
        return "completed"
    if run.ended == "not_run":
        return "not run"
    return f"ended early: {run.ended.replace('_', ' ')}"


def human(result: TuneResult, out: Out) -> None:
    plan = result.plan
    ident = plan.ident
    out.line(f"node {plan.node_id} ({ident.model_name}, serial {ident.serial}): step "
             f"{plan.step:+g} rad, {plan.duration:g} s each way, sampled at {plan.rate:g} Hz")
    out.line(bus_line(plan.bus, plan.simulated))
    ran = [r for r in result.runs if r.ended != "not_run"]
    if len(ran) == 1:
        out.table(headers(ran), metric_rows(ran))
    elif ran:
        out.table(COMPARE_HEADERS, [compare_row(r) for r in ran],
                  title="measured (predicted), one row per gain set")
    for r in result.runs:
        g = r.gains
        line = f"gain set {g.name!r} (kp {g.kp:g} Nm/rad, kd {g.kd:g} Nm·s/rad, tau_sat " \
               f"{g.tau_sat:g} Nm): {_ended_text(r)}"
        s = r.sampling
        if s is not None:
            via = "SYNC + TPDO" if plan.sync is not None else "SDO"
            line += (f"; {s.samples} samples at {s.rate_hz:.0f} Hz ({via}), interval p99 "
                     f"{s.interval_p99_s * 1000:.2f} ms (max {s.interval_max_s * 1000:.2f} ms)")
        out.line(line)
        p = r.prediction
        if p.approximate:
            out.line("  prediction approximate: " + "; ".join(p.reasons))
        if r.enabled:
            state = cia402.NAMES.get(r.drive_state or "unknown", "?")
            out.line("  drive " + ("quick stop, then " if r.stopped else "")
                     + (f"disabled ({state})" if r.disabled else
                        "NOT confirmed disabled: its fieldbus timeout is the backstop"))
    back = [x for x in result.restores if x.ok]
    if back or result.nmt_sent:
        parts = [f"{x.param.name} {_value_text(plan, x.param.name, x.value)}" for x in back]
        if result.nmt_sent:
            parts.append(f"NMT {plan.before.nmt_state or 'pre-operational'}")
        out.line("put back: " + ", ".join(parts))
    if plan.keep and all(r.ended == "completed" for r in result.runs):
        out.line(f"kept the trial gains in RAM (not saved: `tkcli save {plan.node_id}` "
                 "stores them)")
    if _terminal(out) and any(r.samples for r in result.runs):
        from tkcli.render.chart import show

        out.line()
        show(chart_lines(result, markup=out.rich), out.stream, out.rich)


def _terminal(out: Out) -> bool:
    isatty = getattr(out.stream, "isatty", None)
    return bool(isatty and isatty())


def _value_text(plan: TunePlan, name: str, value: float) -> str:
    return value_text_model(plan.model, name, value)


def chart_lines(result: TuneResult, markup: bool = True) -> list[str]:
    """The step response on the terminal: θ_ref and θ of each gain set."""
    from tkcli.render.chart import Series, chart

    series: list[Series] = []
    for r in result.runs:
        if not r.samples:
            continue
        tag = f" {r.gains.name}" if len(result.runs) > 1 else ""
        if not series:
            series.append(Series("θ_ref", [(s.t, s.theta_ref) for s in r.samples]))
        series.append(Series(f"θ{tag}", [(s.t, s.position) for s in r.samples]))
    return chart(series, x_label="s", y_label="rad", markup=markup)


def csv_text(result: TuneResult) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_HEADER)
    for r in result.runs:
        for s in r.samples:
            w.writerow([r.gains.name, s.phase, f"{s.t:.6f}", f"{s.theta_ref:.6f}",
                        f"{s.position:.6f}", f"{s.velocity:.6f}", f"{s.torque:.4f}"])
    return buf.getvalue()


def question(plan: TunePlan) -> str:
    """What the confirmation shows: joint, amplitude, gains, τ_sat, what the gains predict."""
    ident = plan.ident
    lines = [f"tune MOVES node {plan.node_id} ({ident.model_name}, serial {ident.serial}) on "
             f"{plan.bus}{' (SIMULATED)' if plan.simulated else ''}:",
             f"  step {plan.step:+g} rad from {plan.before.position:+.4f} to "
             f"{plan.target:+.4f} rad and back, {plan.duration:g} s each way"]
    for g, p in zip(plan.sets, plan.predictions):
        lines.append(f"  gain set {g.name!r}: kp {g.kp:g} Nm/rad, kd {g.kd:g} Nm·s/rad, "
                     f"tau_sat {g.tau_sat:g} Nm; predicted ωn {p.omega_n:.3g} rad/s, "
                     f"ζ {p.zeta:.3g}, overshoot {p.overshoot:.1%}, peak torque "
                     f"{p.peak_torque_nm:.3g} Nm")
    lines.append(f"enable the drive of node {plan.node_id} and move the joint?")
    return "\n".join(lines)


def value_text_model(model: DeviceModel, name: str, value: float) -> str:
    if name == "control_mode":
        return str(model.mode_names.get(int(value), int(value)))
    return f"{value:g}"
