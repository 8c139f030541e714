"""tune --recover: what an unfinished tune's journal put back (``tkcli.tune-recover/1``)."""

from __future__ import annotations

from typing import Any

from tkcli.device import cia402
from tkcli.ops.tune_journal import RecoverResult
from tkcli.render.common import bus_line, error_doc, head
from tkcli.render.output import Out
from tkcli.render.tune import value_text_model as value_text


def document(result: RecoverResult) -> dict[str, Any]:
    plan = result.plan
    j = plan.journal
    d = head("tune-recover", plan.bus, plan.simulated)
    d.update(node_id=plan.node_id, serial=plan.ident.serial, model=plan.ident.model_name,
             journal=None if j is None else {
                 "started": j.started, "bus": j.bus, "node_id": j.node_id,
                 "values": j.values, "nmt_state": j.nmt_state},
             drive_state_before=plan.drive_state, quick_stop=result.stopped,
             drive_state=result.drive_state,
             restored=[{"param": x.param.name, "value": x.value,
                        "read_back": x.read_back, "ok": x.ok,
                        "error": error_doc(x.error)} for x in result.restores],
             nmt_sent=result.nmt_sent, journal_removed=result.removed,
             error=error_doc(result.error))
    return d


def human(result: RecoverResult, out: Out) -> None:
    plan = result.plan
    n = plan.node_id
    out.line(bus_line(plan.bus, plan.simulated))
    j = plan.journal
    if j is None:
        out.line(f"node {n} (serial {plan.ident.serial}): no unfinished tune, nothing "
                 "to recover")
        return
    out.line(f"node {n} (serial {plan.ident.serial}): the tune started {j.started} did "
             "not finish")
    if result.stopped:
        out.line("  the drive was still enabled: quick stop, then disabled")
    state = result.drive_state or plan.drive_state
    out.line(f"  drive: {cia402.NAMES.get(state, state)}")
    if state == "fault":
        out.line(f"  (clear the fault with `tkcli faults {n} --clear` once its cause is "
                 "gone)")
    done = [f"{x.param.name} {value_text(plan.model, x.param.name, x.value)}"
            for x in result.restores if x.ok]
    if result.nmt_sent:
        done.append(f"NMT {j.nmt_state or 'pre-operational'}")
    out.line("  put back: " + (", ".join(done) if done else "nothing differed"))
    if result.removed:
        out.line("  journal removed")
