"""Ctrl-C and a pulled cable in the middle of each commissioning stage, then --resume: the
robot ends commissioned, no joint lost or at a wrong ID, and the record says what happened.

The library runs the job here (as `tkcli commission` does) on the test's own sim session, so
the bench's cable can be pulled (``bench.unplug``, what `tkcli sim unplug` does) at an exact
point of a stage: when the stage tells that it enters one of its phases. Ctrl-C is the job's
stop event, set at the same point.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import Sim, check_schema

from tkcli.ops.job import Event

FRESH, PLACED = 24110005, 24110042  # at the factory ID 1 / already joint a at ID 2
TWO = """\
tkcli-robot: 1
name: two
bus: {interface: sim, bitrate: 500k}
factory: {node_id: 1, bitrate: 1M}
defaults: {mode: impedance, heartbeat: 200, kp: 30}
joints:
  a: {node_id: 2, model: TK-A80}
  b: {node_id: 3, model: TK-A80}
"""

Trigger = Callable[[dict[str, Any], Event], bool]
# per stage: where it is interrupted (the stage's own phase events) and whose cable is pulled
STAGES: dict[str, tuple[Trigger, int]] = {
    # between the probe at the robot's rate and the one at the factory rate
    "find": (lambda s, e: e.data.get("phase") == "find-1M", FRESH),
    # set-node-id of the fresh actuator: 0x2001 written and read back, before the save
    "assign": (lambda s, e: s["stage"] == 2 and e.data.get("phase") == "save", FRESH),
    # set-baud: 0x2002 written on both, before the saves
    "bitrate": (lambda s, e: s["stage"] == 3 and e.data.get("phase") == "save", PLACED),
    # apply: the backups are written, no value yet
    "configure": (lambda s, e: s["stage"] == 4 and e.kind == "backup", PLACED),
    # the resets are sent, the boot-ups awaited
    "verify": (lambda s, e: s["stage"] == 5 and e.data.get("phase") == "wait", PLACED),
    "health": (lambda s, e: e.data.get("phase") == "health", PLACED),
}


def attempt(sim: Sim, tmp_path: Path, trigger: Trigger | None = None,
            action: Callable[[threading.Event, Any], None] | None = None,
            resume: Path | None = None, lss_timeout: float | None = None) -> Any:
    """One `commission two.yaml [--resume RECORD]` through the library."""
    from tkcli.ops import commission as job
    from tkcli.ops.commission_record import load_record
    from tkcli.ops.job import JobContext
    from tkcli.ops.robot import load_robot

    with sim.session(timeout=0.05) as (link, bench):
        stop = threading.Event()
        state: dict[str, Any] = {"stage": None, "fired": False}

        def events(e: Event) -> None:
            if "stage" in e.data and not str(e.data.get("phase", "")).endswith("-end"):
                state["stage"] = e.data["stage"]
            if trigger is not None and action is not None and not state["fired"] \
                    and trigger(state, e):
                state["fired"] = True
                action(stop, bench)

        ctx = JobContext(events=events, backup_dir=tmp_path / "backups", stop=stop)
        # the sim boots at once: half a second is plenty, and a missing boot-up costs
        # only that
        options = job.Options(records_dir=tmp_path / "records", lss_timeout=lss_timeout,
                              boot_timeout=0.5)
        previous = load_record(resume) if resume is not None else None
        path = tmp_path / "robot.yaml"
        plan = job.plan(link, load_robot(path, link.model), options, resume=previous)
        result = job.run(link, plan, ctx)
        assert state["fired"] or trigger is None, "the trigger never fired"
        return result


@pytest.fixture(autouse=True)
def nothing_enabled(sim: Sim) -> Iterator[None]:
    """After every test here: no drive was ever enabled."""
    yield
    assert all(a["enable_count"] == 0 for a in sim.nodes())


def ctrl_c(stop: threading.Event, bench: Any) -> None:
    stop.set()


def pull(serial: int) -> Callable[[threading.Event, Any], None]:
    def action(stop: threading.Event, bench: Any) -> None:
        assert bench.unplug(serial)
    return action


def the_record(tmp_path: Path) -> tuple[Path, dict[str, Any]]:
    (path,) = sorted((tmp_path / "records").glob("*.json"))
    doc = json.loads(path.read_text(encoding="utf-8"))
    check_schema(doc)
    return path, doc


@pytest.mark.parametrize("stage", list(STAGES))
def test_ctrl_c_then_a_pulled_cable_then_resume_ends_commissioned(
        sim: Sim, tmp_path: Path, stage: str) -> None:
    (tmp_path / "robot.yaml").write_text(TWO, encoding="utf-8")
    assert sim.sim("init", "--nodes", "1,2").exit_code == 0
    trigger, serial = STAGES[stage]
    number = list(STAGES).index(stage) + 1

    first = attempt(sim, tmp_path, trigger, ctrl_c)
    assert first.failure() is not None and first.failure().exit_code == 130
    record, doc = the_record(tmp_path)
    assert doc["status"] == "interrupted"
    assert doc["stages"][number - 1]["status"] == "interrupted"

    second = attempt(sim, tmp_path, trigger, pull(serial), resume=record)
    err = second.failure()
    assert err is not None and err.exit_code not in (0, 130), err
    _, doc = the_record(tmp_path)
    assert doc["status"] == "failed"

    assert sim.sim("plug", str(serial)).exit_code == 0
    third = attempt(sim, tmp_path, resume=record)
    assert third.failure() is None, third.failure()
    _, doc = the_record(tmp_path)
    assert doc["status"] == "commissioned"
    assert [a["status"] for a in doc["attempts"]] == ["interrupted", "failed", "commissioned"]
    assert [a["resumed"] for a in doc["attempts"]] == [False, True, True]
    # every joint at its ID and the robot's bitrate, saved, with its configuration
    by_serial = {a["serial"]: a for a in sim.nodes()}
    assert (by_serial[PLACED]["node_id"], by_serial[FRESH]["node_id"]) == (2, 3)
    for a in by_serial.values():
        assert a["eeprom"]["node_id"] == a["node_id"] and a["eeprom"]["baud"] == 1
        assert a["eeprom"]["kp"] == 30 and a["eeprom"]["heartbeat"] == 200
        assert a["enable_count"] == 0
    assert {j["name"]: j["serial"] for j in doc["joints"]} == {"a": PLACED, "b": FRESH}


def test_lss_assignment_interrupted_and_a_cable_pulled_then_resumed(sim: Sim,
                                                                   tmp_path: Path) -> None:
    text = TWO.replace("node_id: 1, bitrate", "node_id: unconfigured, bitrate") + \
        "  c: {node_id: 4, model: TK-A80}\n"
    (tmp_path / "robot.yaml").write_text(text, encoding="utf-8")
    # the instant wire: a timeout counts once the sim handled every frame, so 1 ms per
    # LSS answer is safe (on the timed wire an answer takes its wire time)
    assert sim.sim("init", "--factory", "3", "--lss", "--wire", "instant").exit_code == 0
    fast = 0.001

    def nth_joint(n: int) -> Trigger:
        def trigger(s: dict[str, Any], e: Event) -> bool:
            s["joints"] = s.get("joints", 0) + (e.data.get("phase") == "assign-joint")
            return bool(s["joints"] == n and e.data.get("phase") == "assign-joint")
        return trigger

    # Ctrl-C as the second actuator is selected: it is finished, the third is not begun
    first = attempt(sim, tmp_path, nth_joint(2), ctrl_c, lss_timeout=fast)
    assert first.failure() is not None and first.failure().exit_code == 130
    record, doc = the_record(tmp_path)
    assert [j["status"] for j in doc["joints"]].count("at_id") == 2
    assert sorted(a["node_id"] or 0 for a in sim.nodes()) == [0, 2, 3]

    pulled: list[int] = []

    def pull_the_next(stop: threading.Event, bench: Any) -> None:
        waiting = [a for a in bench.state.actuators if a.node_id == 0xFF]
        pulled.append(waiting[0].serial)
        assert bench.unplug(waiting[0].serial)

    # the cable of the third is pulled just before it is selected
    second = attempt(sim, tmp_path, nth_joint(1), pull_the_next, resume=record,
                     lss_timeout=fast)
    assert second.failure() is not None and second.failure().exit_code == 4
    assert sim.sim("plug", str(pulled[0])).exit_code == 0
    third = attempt(sim, tmp_path, resume=record, lss_timeout=fast)
    assert third.failure() is None, third.failure()
    _, doc = the_record(tmp_path)
    assert doc["status"] == "commissioned"
    assert [a["status"] for a in doc["attempts"]] == ["interrupted", "failed", "commissioned"]
    assert sorted(a["node_id"] for a in sim.nodes()) == [2, 3, 4]
    assert all(a["enable_count"] == 0 and a["lss_stored"] == 1 for a in sim.nodes())
